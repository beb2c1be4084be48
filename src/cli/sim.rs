use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use drive::checkpoint;
use drive::device::DeviceKind;
use drive::sim::closed_loop::{self, ExpertPolicy, STRAIGHT_MOTOR, StraightPolicy, Totals, Trial, TrialResult, drive_all};
use drive::sim::pilot::{NetPilot, Pilots, drive_pilots_to};
use drive::sim::Condition;
use serde_json::json;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Directions {
    Both,
    Ccw,
    Cw,
}

#[derive(clap::Args, Debug)]
#[command(after_help = "The protocol of the paper's Table 3 (docs/sim.md): the net sends its step-0 \
prediction at 10 Hz, built from the last 6 frames at 10 FPS; a failure is both front wheels off the path; \
the car is then put back at rest on the centre line at the nearest point and the clock runs on. \
autonomy = (t - 6 n) / t for n failures in t seconds. The tracks come from their own seeds, not the \
training data's. The expert (the driver who recorded the training data) and a trivial policy (wheels \
straight, motor 64, about 1.2 m/s) drive the same trials, so the net's figures have a scale.")]
pub struct Args {
    /// Trained checkpoint to drive (a folder with model.json and weights.bpk, e.g. models/frfcn).
    /// Without it only the expert and the straight-ahead baseline drive.
    #[arg(long, value_name = "DIR")]
    checkpoint: Option<PathBuf>,
    /// Trials (tracks) per direction.
    #[arg(long, default_value_t = 10)]
    trials: usize,
    /// Directions to drive every track in.
    #[arg(long, value_enum, default_value_t = Directions::Both)]
    direction: Directions,
    /// Same as --direction both (the default, the paper's protocol).
    #[arg(long, conflicts_with = "direction")]
    both_directions: bool,
    /// Lighting conditions, cycled over the tracks.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "day")]
    conditions: Vec<Condition>,
    /// Length of each trial in seconds.
    #[arg(long, default_value_t = 60.0)]
    seconds: f32,
    /// Seed for the trials' tracks and looks.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The cameras' frames per second (10-60). The car ticks at 30 Hz whatever the camera
    /// does; at another rate each frame shows the car where it is then, and the net takes the
    /// frames its pilot's 0.1 s spacing keeps, as on a car with that camera.
    #[arg(long, default_value_t = 30)]
    fps: u32,
    /// Record the net's drive as MCAP (synth layout, viewable in Foxglove); with several
    /// trials, one file per trial named STEM-NN-DIR.mcap.
    #[arg(long, value_name = "OUT.mcap")]
    record: Option<PathBuf>,
    /// With --record: also the net's saliency over the left camera on every frame it acts on
    /// (/drive/overlay/left) and foxglove_msgs/ImageAnnotations (/drive/annotations: the paths
    /// of the expert's intent and of the net's command, both commands as text), as
    /// `drive predict --overlay` writes them.
    #[arg(long, requires = "record")]
    overlay: bool,
    /// Write an H.264 MP4 of the net's drive: every frame it acts on, with its saliency, a
    /// steering gauge (the expert's intent green above, the net's command orange below), the
    /// speed and the failures so far; with several trials, one file per trial (STEM-NN-DIR.mp4).
    #[arg(long, value_name = "OUT.mp4")]
    video: Option<PathBuf>,
    /// The topic map the car records and obeys in: the one the checkpoint's training recordings
    /// were synthesized with (`drive synth --topics`), so that a net trained on a drafted map
    /// of other units (radians, m/s) drives in them [default: configs/topics.toml, the
    /// simulator's 0..99 commands].
    #[arg(long, value_name = "TOML")]
    topics: Option<PathBuf>,
    /// Be a ROS 2 car instead of running a net: publish the cameras (CompressedImage, 30 Hz in
    /// real time) on the topic map's camera topics and steer with what arrives on its command
    /// topics, so that `drive pilot` in another process drives across DDS. The totals are the
    /// pilot's over DDS, latency included.
    #[arg(long, conflicts_with_all = ["checkpoint", "record"])]
    ros: bool,
    #[command(flatten)]
    graph: super::pilot::GraphFlags,
    /// Skip the expert and straight-ahead baselines.
    #[arg(long)]
    no_baselines: bool,
    /// Print JSON (the net's totals at the top level, trials and baselines inside) instead of tables.
    #[arg(long)]
    json: bool,
}

fn fmt_opt(v: Option<f64>, prec: usize, none: &str) -> String {
    v.map_or(none.to_string(), |x| format!("{x:.prec$}"))
}

fn totals_json(t: &Totals, trials: &[TrialResult]) -> serde_json::Value {
    let mut v = serde_json::to_value(t).expect("totals serialise");
    v["trials"] = serde_json::to_value(trials).expect("trials serialise");
    v
}

/// Each policy's totals and trials: the net's first when there is one.
type Rows = Vec<(Totals, Vec<TrialResult>)>;

pub fn execute(a: Args, device: DeviceKind) -> Result<()> {
    if a.trials == 0 {
        bail!("--trials must be at least 1");
    }
    if a.seconds.is_nan() || a.seconds < 1.0 {
        bail!("--seconds must be at least 1");
    }
    if a.record.is_some() && a.checkpoint.is_none() {
        bail!("--record records the net's drive: give --checkpoint");
    }
    let dirs: Vec<bool> = match (a.both_directions, a.direction) {
        (true, _) | (_, Directions::Both) => vec![false, true],
        (_, Directions::Ccw) => vec![false],
        (_, Directions::Cw) => vec![true],
    };
    if !(drive::sim::synth::MIN_FPS..=drive::sim::synth::MAX_FPS).contains(&a.fps) {
        bail!("--fps {}: cameras from {} to {} frames per second are supported", a.fps, drive::sim::synth::MIN_FPS, drive::sim::synth::MAX_FPS);
    }
    if a.fps != 30 && (a.record.is_some() || a.video.is_some()) {
        bail!("--record and --video show the 30 Hz ticks' frames; drop --fps {} to record a drive", a.fps);
    }
    if a.video.is_some() && a.checkpoint.is_none() {
        bail!("--video shows the net's drive: give --checkpoint");
    }
    let mut trials = closed_loop::trials(a.trials, &dirs, &a.conditions, a.seconds, a.seed);
    for t in &mut trials {
        t.fps = a.fps;
    }
    let progress = !a.json || std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut rows: Rows = Vec::new();
    let mut net_desc = None;
    if let Some(ck) = &a.checkpoint {
        let (desc, totals, res) = drive_checkpoint(&a, ck, &dirs, &trials, device, progress)?;
        net_desc = Some(desc);
        rows.push((totals, res));
    }
    if a.ros {
        if a.fps != 30 {
            bail!("--ros publishes the 30 Hz ticks' frames; drop --fps {}", a.fps);
        }
        let map = match &a.topics {
            Some(p) => drive::topics::TopicMap::load(p)?,
            None => NetPilot::units(),
        };
        let mut car = drive::sim::ros_car::RosCar::new(&a.graph.graph()?, map.clone(), drive::runs::config::DataConfig::default().max_gap_s)?;
        eprintln!(
            "drive sim --ros: the car publishes {} and {} and obeys {} / {}; start `drive pilot` beside it. {} trials of {} s in real time",
            map.left.topic, map.right.topic, map.steering.topic, map.motor.topic, trials.len(), a.seconds
        );
        let rig = drive::sim::render::Rig::new(drive::facts::WIDTH, drive::facts::HEIGHT);
        let mut res = Vec::new();
        for (i, t) in trials.iter().enumerate() {
            let r = closed_loop::drive(t, rig, &mut car, None)?;
            eprintln!("drive sim --ros: trial {}/{}: {} failure(s), {:.0} m, {} frames sent, {} commands received so far", i + 1, trials.len(), r.failures, r.distance_m, car.frames_sent, car.commands_received);
            res.push(r);
        }
        net_desc = Some(json!({ "ros": true, "frames_sent": car.frames_sent, "commands_received": car.commands_received }));
        rows.push((closed_loop::totals("drive pilot over DDS", &res), res));
    }
    if !a.no_baselines {
        let res = drive_all(&|t: &Trial| ExpertPolicy::new(t.seed, t), "expert", &trials, None, progress)?;
        rows.push((closed_loop::totals("expert", &res), res));
        let res = drive_all(&|_: &Trial| StraightPolicy { motor: STRAIGHT_MOTOR }, "straight", &trials, None, progress)?;
        rows.push((closed_loop::totals("straight", &res), res));
    }
    if rows.is_empty() {
        bail!("nothing to drive: give --checkpoint, or drop --no-baselines");
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&json_report(&a, &dirs, &rows, net_desc.as_ref()))?);
    } else {
        print_report(&a, &dirs, trials.len(), &rows, net_desc.is_some());
    }
    Ok(())
}

/// The checkpoint's net over every trial: its description, totals and trials.
fn drive_checkpoint(
    a: &Args,
    ck: &std::path::Path,
    dirs: &[bool],
    trials: &[Trial],
    device: DeviceKind,
    progress: bool,
) -> Result<(serde_json::Value, Totals, Vec<TrialResult>)> {
    let (net, meta) = checkpoint::load(ck, &device.device())?;
    let name = meta.model.kind.name().to_string();
    let desc = json!({ "checkpoint": ck.display().to_string(), "model": name, "params": meta.params });
    if !a.json {
        eprintln!(
            "drive: {} ({}, {} params) drives {} trials ({} tracks x {}), {}, {} s each, seed {}{}",
            ck.display(),
            name,
            meta.params,
            trials.len(),
            a.trials,
            if dirs.len() == 2 { "ccw and cw" } else if dirs[0] { "cw" } else { "ccw" },
            a.conditions.iter().map(|c| c.name()).collect::<Vec<_>>().join(","),
            a.seconds,
            a.seed,
            if a.fps == 30 { String::new() } else { format!(", camera at {} Hz", a.fps) }
        );
    }
    let car = match &a.topics {
        Some(p) => drive::topics::TopicMap::load(p)?,
        None => NetPilot::units(),
    };
    let commands = NetPilot::commands_for(&checkpoint::topics(ck, &meta)?, &car)?;
    let started = Instant::now();
    let drawn = a.overlay || a.video.is_some();
    if drawn && device != DeviceKind::Flex {
        bail!("--overlay and --video draw the saliency of drive's inference plan: use --device flex");
    }
    let pilots = Pilots::commanding(&net, device, commands)?.with_overlay(drawn);
    let outputs = closed_loop::Outputs { record: a.record.as_deref(), overlay: a.overlay, video: a.video.as_deref() };
    let res = drive_pilots_to(&pilots, &name, trials, &outputs, progress)?;
    if !a.json {
        eprintln!("drive: {:.0} simulated seconds in {:.1} s", res.iter().map(|r| r.time_s).sum::<f64>(), started.elapsed().as_secs_f64());
    }
    Ok((desc, closed_loop::totals(&name, &res), res))
}

/// The net's totals at the top level (when there is a net), the protocol,
/// and the baselines by name.
fn json_report(a: &Args, dirs: &[bool], rows: &Rows, net_desc: Option<&serde_json::Value>) -> serde_json::Value {
    let mut top = if net_desc.is_some() { totals_json(&rows[0].0, &rows[0].1) } else { json!({}) };
    if let Some(d) = net_desc {
        for (k, v) in d.as_object().expect("object") {
            top[k] = v.clone();
        }
    }
    top["protocol"] = json!({
        "trials_per_direction": a.trials,
        "directions": dirs.iter().map(|&r| if r { "cw" } else { "ccw" }).collect::<Vec<_>>(),
        "conditions": a.conditions.iter().map(|c| c.name()).collect::<Vec<_>>(),
        "seconds": a.seconds,
        "seed": a.seed,
        "intervention_s": closed_loop::INTERVENTION_S,
        "command_hz": 10,
    });
    let first_baseline = usize::from(net_desc.is_some());
    let mut b = serde_json::Map::new();
    for (t, r) in &rows[first_baseline..] {
        b.insert(t.policy.clone(), totals_json(t, r));
    }
    top["baselines"] = serde_json::Value::Object(b);
    top
}

/// The net's trials one per line (when there is a net), then every policy's totals.
fn print_report(a: &Args, dirs: &[bool], n_trials: usize, rows: &Rows, has_net: bool) {
    if has_net {
        println!("\n{} per trial:", rows[0].0.policy);
        println!("  {:>5} {:>4} {:<10} {:>8} {:>8} {:>10} {:>9} {:>12} {:>9}", "trial", "dir", "condition", "track m", "time s", "distance m", "failures", "s/failure", "autonomy");
        for r in &rows[0].1 {
            println!(
                "  {:>5} {:>4} {:<10} {:>8.1} {:>8.1} {:>10.1} {:>9} {:>12} {:>8.1}%",
                r.trial,
                r.direction,
                r.condition.name(),
                r.track_length_m,
                r.time_s,
                r.distance_m,
                r.failures,
                fmt_opt(r.time_to_failure_s, 1, "none"),
                r.autonomy * 100.0
            );
        }
    }
    println!("\nTotals over {} trials of {} s ({} direction(s)):", n_trials, a.seconds, dirs.len());
    println!(
        "  {:<10} {:>8} {:>11} {:>9} {:>16} {:>19} {:>9} {:>10} {:>9}",
        "policy", "time s", "distance m", "failures", "time/failure s", "distance/failure m", "autonomy", "offset m", "speed m/s"
    );
    for (t, _) in rows {
        println!(
            "  {:<10} {:>8.1} {:>11.1} {:>9} {:>16} {:>19} {:>8.1}% {:>10.3} {:>9.2}",
            t.policy,
            t.time_s,
            t.distance_m,
            t.failures,
            fmt_opt(t.time_to_failure_s, 1, "no failure"),
            fmt_opt(t.distance_to_failure_m, 1, "no failure"),
            t.autonomy * 100.0,
            t.mean_offset_m,
            t.mean_speed_mps
        );
    }
    println!("  autonomy = (t - 6 n) / t; the paper's Table 3 (real car): F-RFCN 85%, Nvidia* 82%.");
    if let Some(p) = &a.record {
        println!("  recorded the net's drive to {}", if n_trials == 1 { p.display().to_string() } else { format!("{}-NN-DIR.mcap", p.with_extension("").display()) });
    }
}
