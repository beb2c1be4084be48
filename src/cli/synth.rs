use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use drive::sim::{self, Condition, SynthOptions};

#[derive(clap::Args, Debug)]
#[command(after_help = "Each run is one MCAP file (ROS 2 profile, CDR): stereo JPEG cameras on \
/camera/{left,right}/image_raw/compressed, steering and motor (0..99) on /car/steering and \
/car/motor, driving mode on /car/mode, IMU on /imu/data, wheel speed on /car/wheel_speed. \
See configs/topics.toml. Same options, same bytes.")]
pub struct Args {
    /// Folder to write the runs into (created if missing).
    #[arg(long, value_name = "DIR", required_unless_present_any = ["preview", "builtin"])]
    out: Option<PathBuf>,
    /// Number of runs (tracks); directions alternate, conditions cycle.
    #[arg(long, default_value_t = 4)]
    runs: usize,
    /// Length of each run in seconds.
    #[arg(long, default_value_t = 60.0)]
    seconds: f32,
    /// Camera frames per second (10-60). The car and its controls tick at 30 Hz whatever the
    /// camera does; a frame between two ticks shows the car where it is then.
    #[arg(long, default_value_t = 30)]
    fps: u32,
    /// Seed for tracks, looks and the driver.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Lighting conditions to cycle through [default: day,dusk,night; with --preview also flashlight].
    #[arg(long, value_enum, value_delimiter = ',')]
    conditions: Vec<Condition>,
    /// Camera width in pixels (the nets use 168).
    #[arg(long, default_value_t = drive::facts::WIDTH)]
    width: usize,
    /// Camera height in pixels (the nets use 94).
    #[arg(long, default_value_t = drive::facts::HEIGHT)]
    height: usize,
    /// JPEG quality, 1-100.
    #[arg(long, default_value_t = 85)]
    quality: u8,
    /// Write each run as a rosbag2 bag folder (metadata.yaml and NAME_0.mcap, NAME_1.mcap, ...)
    /// split every this many seconds, as `ros2 bag record --max-bag-duration` does.
    #[arg(long, value_name = "SECONDS")]
    split_every: Option<f32>,
    /// Record the topics and units of this topic map [default: configs/topics.toml]; controls
    /// that are `drive.*` fields of one topic are written as AckermannDriveStamped, and a map
    /// without a [state] gets no mode topic.
    #[arg(long, value_name = "TOML")]
    topics: Option<PathBuf>,
    /// A weak autopilot drives (mode 2) and the expert takes over near the edge (mode 1,
    /// /car/intervention true), as with a safety driver; the topic map defaults to
    /// configs/topics-interventions.toml.
    #[arg(long)]
    interventions: bool,
    /// Instead of recording, write a PNG contact sheet of left/right frames, one row per condition.
    #[arg(long, value_name = "PNG")]
    preview: Option<PathBuf>,
    /// Instead, build a built-in data set in the cache, as `drive train` and `drive eval` would
    /// on first use (once; a finished set is kept), and print its path: the first step before a
    /// job array, so that its tasks do not wait on one another's synthesis.
    #[arg(long, value_enum, value_name = "SET", conflicts_with_all = ["out", "preview"])]
    builtin: Option<drive::runs::config::Builtin>,
}

pub fn execute(a: Args) -> Result<()> {
    if let Some(set) = a.builtin {
        println!("{}", drive::sim::cache::builtin_dataset(set, true)?.display());
        return Ok(());
    }
    if !(1..=100).contains(&a.quality) {
        bail!("--quality must be in 1..100, got {}", a.quality);
    }
    if let Some(png) = &a.preview {
        let conditions = if a.conditions.is_empty() {
            vec![Condition::Day, Condition::Dusk, Condition::Night, Condition::Flashlight]
        } else {
            a.conditions.clone()
        };
        let sheet = sim::preview(&conditions, a.seed, a.width, a.height, 3);
        let mut bytes = Vec::new();
        sheet.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)?;
        drive::fsutil::write_atomic(png, &bytes)?;
        eprintln!("wrote {} ({} rows: {})", png.display(), conditions.len(), conditions.iter().map(|c| c.name()).collect::<Vec<_>>().join(", "));
        return Ok(());
    }
    let out = a.out.expect("clap requires --out without --preview");
    let opts = SynthOptions {
        runs: a.runs,
        seconds: a.seconds,
        seed: a.seed,
        conditions: if a.conditions.is_empty() { SynthOptions::default().conditions } else { a.conditions },
        width: a.width,
        height: a.height,
        jpeg_quality: a.quality,
        split_every_s: a.split_every,
        fps: a.fps,
        topics: match (&a.topics, a.interventions) {
            (Some(p), _) => drive::topics::TopicMap::load(p)?,
            (None, true) => drive::topics::TopicMap::parse(drive::topics::INTERVENTIONS_TOML, "configs/topics-interventions.toml (built in)")?,
            (None, false) => drive::topics::TopicMap::default(),
        },
        interventions: a.interventions,
    };
    let t = Instant::now();
    let files = sim::synth(&opts, &out, true)?;
    let secs = t.elapsed().as_secs_f64();
    let size = |p: &PathBuf| -> u64 {
        match std::fs::read_dir(p) {
            Ok(d) => d.filter_map(|e| e.ok()?.metadata().ok()).map(|m| m.len()).sum(),
            Err(_) => std::fs::metadata(p).map_or(0, |m| m.len()),
        }
    };
    let bytes: u64 = files.iter().map(size).sum();
    let frames = opts.frames_per_run() as f64 * files.len() as f64;
    for f in &files {
        println!("{}", f.display());
    }
    eprintln!(
        "{} runs, {:.0} stereo frames in {:.1} s ({:.0} frames/s), {:.1} MB ({:.1} MB per minute of recording)",
        files.len(),
        frames,
        secs,
        frames / secs,
        bytes as f64 / 1e6,
        bytes as f64 / 1e6 / (frames / opts.fps as f64 / 60.0)
    );
    Ok(())
}
