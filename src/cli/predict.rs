use std::io::Write;
use std::path::PathBuf;

use anyhow::{Result, bail};
use drive::device::DeviceKind;
use drive::predict;

#[derive(clap::Args, Debug)]
#[command(after_help = "Every stereo frame that has the five frames a window needs before it (0.1 s apart, no \
gap) gets the step-0 command the net would have sent then, in the recording's units through the topic map. \
The MCAP holds the recording's camera and control topics and /drive/predicted/steering and \
/drive/predicted/motor (std_msgs/msg/Float32) at the frames' log times: open it in Foxglove and plot both \
against the recorded commands. --json prints the same predictions (frame indices, log times, all 12 steps).")]
pub struct Args {
    /// The trained checkpoint.
    #[arg(long, value_name = "DIR")]
    checkpoint: PathBuf,
    /// The recording (one MCAP file).
    #[arg(long, value_name = "RUN.mcap")]
    data: PathBuf,
    /// Write the recording's topics plus the predictions here.
    #[arg(long, value_name = "PRED.mcap")]
    out: Option<PathBuf>,
    /// Topic map of the recording [default: the one the checkpoint was trained with].
    #[arg(long, value_name = "TOML")]
    topics: Option<PathBuf>,
    /// Print the predictions as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// With --out: also draw every predicted frame for Foxglove's Image panel: the left camera with
    /// the net's saliency (VisualBackProp) blended in on /drive/overlay/left (CompressedImage), and
    /// foxglove_msgs/ImageAnnotations on /drive/annotations: the paths the recorded and the
    /// predicted steering would drive (green, orange) and both commands as text.
    #[arg(long, requires = "out")]
    overlay: bool,
    /// Also write an H.264 MP4 of the predicted frames: the left camera, its saliency overlay, a
    /// steering gauge (recorded green above, predicted orange below), the time and both commands.
    #[arg(long, value_name = "OUT.mp4")]
    video: Option<PathBuf>,
}

pub fn execute(a: Args, device: DeviceKind, threads: usize) -> Result<()> {
    if a.out.is_none() && !a.json && a.video.is_none() {
        bail!("nothing to write: give --out PRED.mcap, --video OUT.mp4 and/or --json");
    }
    if let Some(out) = &a.out {
        let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
        if !parent.is_dir() {
            bail!("cannot write {}: the folder {} does not exist", out.display(), parent.display());
        }
    }
    let engine = drive::pilot::Engine::for_device(device, threads);
    let o = predict::Options { checkpoint: a.checkpoint, data: a.data, topics: a.topics, progress: !a.json, engine, overlay: a.overlay, video: a.video.clone() };
    let report = predict::predict(&o)?;
    for s in &report.skipped {
        eprintln!("drive: warning: skipped {s}");
    }
    if let Some(out) = &a.out {
        predict::write_mcap(&report, out)?;
    }
    let n = report.predictions.len() as f64;
    let mae = |f: &dyn Fn(&predict::Prediction) -> f64| report.predictions.iter().map(f).sum::<f64>() / n;
    let (ms, mm) = (mae(&|p| (p.steering - p.recorded_steering).abs()), mae(&|p| (p.motor - p.recorded_motor).abs()));
    let summary = format!(
        "{}: {} of {} stereo frames predicted by {} ({}); mean |predicted - recorded|: steering {ms:.2}, motor {mm:.2} ({} / {} units){}",
        report.recording.display(),
        report.predicted_frames,
        report.stereo_frames,
        report.net,
        if report.streaming { "streaming" } else { "windowed" },
        report.topics.steering.topic,
        report.topics.motor.topic,
        [a.out.as_ref(), a.video.as_ref()].into_iter().flatten().map(|p| format!("; wrote {}", p.display())).collect::<String>(),
    );
    if a.json {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
        eprintln!("{summary}");
    } else {
        println!("{summary}");
    }
    Ok(())
}
