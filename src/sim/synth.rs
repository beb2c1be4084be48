//! `drive synth`: runs of the expert on random tracks, rendered, JPEG-encoded
//! and written as MCAP. Deterministic: the same options give the same bytes
//! (no wall-clock time, fixed stamps, seeded everything).

use crate::facts::splitmix;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;

use super::car::{Car, DT, HZ, MOTOR_STOP, STEER_CENTRE};
use super::expert::Expert;
use super::record::{MODE_AUTONOMOUS, MODE_HUMAN, MODE_IDLE, RunWriter};
use rand::{Rng, SeedableRng};
use super::render::{Condition, Look, Rig, Scene};
pub use super::stereo::StereoRenderer;
use super::track::{Shape, Track};
use crate::ros::msgs::{Header, Imu, Time};
use crate::topics::TopicMap;

/// 2026-01-01T00:00:00Z: recordings start here (plus one hour per run index).
const EPOCH_NS: u64 = 1_767_225_600 * 1_000_000_000;
/// The car waits this long, idle, before the driver sets off.
const IDLE_S: f32 = 1.0;

#[derive(Clone, Debug, Serialize)]
pub struct RunSpec {
    pub index: usize,
    pub seed: u64,
    pub seconds: f32,
    pub condition: Condition,
    pub shape: Shape,
    pub reverse: bool,
    pub rig: Rig,
    pub jpeg_quality: u8,
    /// Camera frames per second; the car and its controls tick at 30 Hz.
    /// Written into the file's metadata only when it is not 30, so the
    /// built-in sets' bytes stay as they were.
    #[serde(skip_serializing_if = "is_tick_rate")]
    pub fps: u32,
}

/// Whether a camera runs at the tick rate (what serialised specs and trials leave out).
pub(crate) fn is_tick_rate(fps: &u32) -> bool {
    *fps == HZ as u32
}

impl RunSpec {
    pub fn file_name(&self) -> String {
        let dir = if self.reverse { "cw" } else { "ccw" };
        format!("run-{:03}-{}-{dir}.mcap", self.index, self.condition.name())
    }

    pub fn scene(&self) -> Scene {
        let track = Track::generate(self.seed, self.shape, self.reverse);
        Scene::new(track, Look::random(self.seed, self.condition), self.seed)
    }

    fn start_ns(&self) -> u64 {
        EPOCH_NS + self.index as u64 * 3_600_000_000_000
    }
}

#[derive(Clone, Debug)]
pub struct SynthOptions {
    pub runs: usize,
    pub seconds: f32,
    pub seed: u64,
    pub conditions: Vec<Condition>,
    pub width: usize,
    pub height: usize,
    pub jpeg_quality: u8,
    /// Write each run as a rosbag2 bag folder split into files of this many
    /// seconds (`NAME/metadata.yaml`, `NAME/NAME_0.mcap`, ...), as rosbag2's
    /// `--max-bag-duration` does.
    pub split_every_s: Option<f32>,
    /// The cameras' rate (10..60 Hz). The car, the expert and the controls
    /// tick at 30 Hz whatever it is; a frame between two ticks shows the
    /// car where it is then (its pose interpolated), so at 30 Hz every
    /// frame is a tick's, as the built-in sets are.
    pub fps: u32,
    /// The topics and units to record in (default: configs/topics.toml). A
    /// map whose controls are `drive.*` fields of one topic records them as
    /// `ackermann_msgs/msg/AckermannDriveStamped`.
    pub topics: TopicMap,
    /// A weak autopilot drives (mode 2) and the expert takes over whenever
    /// it nears the edge (mode 1, the map's intervention topic true), as
    /// in a recording with a safety driver. Needs a map with an
    /// `[intervention]` table (configs/topics-interventions.toml).
    pub interventions: bool,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            runs: 4,
            seconds: 60.0,
            seed: 1,
            conditions: vec![Condition::Day, Condition::Dusk, Condition::Night],
            width: crate::facts::WIDTH,
            height: crate::facts::HEIGHT,
            jpeg_quality: 85,
            split_every_s: None,
            fps: HZ as u32,
            topics: TopicMap::default(),
            interventions: false,
        }
    }
}

impl SynthOptions {
    /// Run `i`: conditions cycle, direction alternates, every fourth track is an oval.
    pub fn run(&self, i: usize) -> RunSpec {
        RunSpec {
            index: i,
            seed: splitmix(self.seed.wrapping_add(i as u64)),
            seconds: self.seconds,
            condition: self.conditions[i % self.conditions.len()],
            shape: if i % 4 == 3 { Shape::Oval } else { Shape::Random },
            reverse: i % 2 == 1,
            rig: Rig::new(self.width, self.height),
            jpeg_quality: self.jpeg_quality,
            fps: self.fps,
        }
    }

    /// Camera frames in one run: every tick's at 30 Hz.
    pub fn frames_per_run(&self) -> u64 {
        ((self.seconds * HZ).round() as u64).saturating_sub(1) * self.fps as u64 / HZ as u64 + 1
    }

    fn check(&self) -> Result<()> {
        if self.conditions.is_empty() {
            bail!("--conditions names no condition");
        }
        if self.width < 16 || self.height < 16 || self.width > 4096 || self.height > 4096 {
            bail!("camera size {}x{} is outside 16..4096", self.width, self.height);
        }
        if self.seconds.is_nan() || self.seconds <= 0.0 {
            bail!("--seconds must be positive");
        }
        if !(MIN_FPS..=MAX_FPS).contains(&self.fps) {
            bail!("--fps {}: cameras from {MIN_FPS} to {MAX_FPS} frames per second are supported", self.fps);
        }
        if self.split_every_s.is_some_and(|s| s.is_nan() || s <= 0.0) {
            bail!("--split-every must be positive");
        }
        if self.interventions && self.topics.intervention.is_none() {
            bail!("recording interventions needs a topic map with an [intervention] table (configs/topics-interventions.toml)");
        }
        Ok(())
    }
}

/// One 30 Hz tick: the car as the cameras see it, and the expert's command for it.
#[derive(Clone, Copy, Debug)]
pub struct Tick {
    pub t: f32,
    pub car: Car,
    /// The recorded command (the expert's intent; the autopilot's command in
    /// an intervention recording while it drives).
    pub steering: f32,
    pub motor: f32,
    pub mode: u8,
    pub on_path: bool,
    /// The expert has taken over from the autopilot (interventions only).
    pub intervened: bool,
}

/// Drives the expert through the run (no rendering): cheap, sequential.
pub fn simulate(spec: &RunSpec, scene: &Scene) -> Vec<Tick> {
    drive_expert(Expert::new(spec.seed, &scene.look), spec.seconds, &scene.track)
}

/// Takeover when the car is this share of the half-width off centre.
const TAKEOVER_AT: f32 = 0.55;
/// The expert hands back once within this distance (m) of the centre line, after at least `HOLD_S`.
const HAND_BACK_M: f32 = 0.08;
const HOLD_S: f32 = 1.0;

/// A weak autopilot (the expert's command plus a slow steering bias of
/// about 9 command units, so it wanders towards an edge every few seconds)
/// drives; the expert as a teacher takes over whenever the car is more
/// than `TAKEOVER_AT` of the half-width off centre and hands back once it
/// is near the centre line again.
pub fn simulate_interventions(spec: &RunSpec, scene: &Scene) -> Vec<Tick> {
    let track = &scene.track;
    let n = (spec.seconds * HZ).round() as usize;
    let mut autopilot = Expert::new(spec.seed, &scene.look);
    let mut teacher = Expert::new(spec.seed ^ 0x7465_6163, &scene.look);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(splitmix(spec.seed ^ 0x6269_6173));
    let mut bias = 0f32;
    let p = track.pts[0];
    let tan = track.tangent[0];
    let mut car = Car { x: p[0] - tan[0] * 0.2, y: p[1] - tan[1] * 0.2, yaw: tan[1].atan2(tan[0]), ..Car::default() };
    let (mut took_over_at, mut hint): (Option<f32>, Option<usize>) = (None, None);
    let mut ticks = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f32 * DT;
        let j = track.nearest(car.x, car.y, hint, 40);
        hint = Some(j);
        let off = track.lateral(j, car.x, car.y).abs();
        took_over_at = match took_over_at {
            None if t >= IDLE_S && off > TAKEOVER_AT * track.width / 2.0 => Some(t),
            Some(s) if t - s >= HOLD_S && off < HAND_BACK_M => None,
            other => other,
        };
        let weak = autopilot.command(&car, track);
        let good = teacher.command(&car, track);
        let g = rng.random_range(-1.0f32..1.0) + rng.random_range(-1.0f32..1.0);
        bias += -bias * DT / 2.0 + g * 9.0 * (1.5 * DT).sqrt();
        let (steering, motor, mode) = if t < IDLE_S {
            (STEER_CENTRE, MOTOR_STOP, MODE_IDLE)
        } else if took_over_at.is_some() {
            (good.intent_steering, good.intent_motor, MODE_HUMAN)
        } else {
            ((weak.steering + bias).clamp(0.0, crate::facts::COMMAND_MAX), weak.motor, MODE_AUTONOMOUS)
        };
        let on_path = car.front_wheels().iter().any(|w| track.on_path(w[0], w[1]));
        ticks.push(Tick { t, car, steering, motor, mode, on_path, intervened: took_over_at.is_some() });
        car.step(steering, motor);
    }
    ticks
}

/// `expert` drives `track` for `seconds` from the start line, after the idle second.
fn drive_expert(mut expert: Expert, seconds: f32, track: &Track) -> Vec<Tick> {
    let n = (seconds * HZ).round() as usize;
    let p = track.pts[0];
    let tan = track.tangent[0];
    let mut car = Car { x: p[0] - tan[0] * 0.2, y: p[1] - tan[1] * 0.2, yaw: tan[1].atan2(tan[0]), ..Car::default() };
    let mut ticks = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f32 * DT;
        let cmd = expert.command(&car, track);
        // Recorded: the intent; sent: the intent with the drift and the wobble (see `sim::expert`).
        let ((steering, motor), sent, mode) = if t < IDLE_S {
            ((STEER_CENTRE, MOTOR_STOP), (STEER_CENTRE, MOTOR_STOP), MODE_IDLE)
        } else {
            ((cmd.intent_steering, cmd.intent_motor), (cmd.steering, cmd.motor), MODE_HUMAN)
        };
        let on_path = car.front_wheels().iter().any(|w| track.on_path(w[0], w[1]));
        ticks.push(Tick { t, car, steering, motor, mode, on_path, intervened: false });
        car.step(sent.0, sent.1);
    }
    ticks
}

fn imu_for(tick: &Tick, stamp: Time) -> Imu {
    let car = &tick.car;
    let (s, c) = (car.yaw / 2.0).sin_cos();
    let lateral = car.v * car.yaw_rate();
    Imu {
        header: Header { stamp, frame_id: "imu_link".into() },
        orientation: [0.0, 0.0, s as f64, c as f64],
        angular_velocity: [0.0, 0.0, car.yaw_rate() as f64],
        linear_acceleration: [car.accel as f64, lateral as f64, 9.81],
        ..Imu::default()
    }
}

/// Metadata stored in the MCAP file, so a run says how it was made.
fn metadata(spec: &RunSpec, scene: &Scene, top_speed: f32) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("drive_version".into(), env!("CARGO_PKG_VERSION").into()),
        ("spec".into(), serde_json::to_string(spec).expect("spec serialises")),
        ("track_length_m".into(), format!("{:.2}", scene.track.length)),
        ("track_width_m".into(), format!("{:.3}", scene.track.width)),
        ("look".into(), serde_json::to_string(&scene.look).expect("look serialises")),
        ("expert_top_speed_mps".into(), format!("{top_speed:.3}")),
        ("expert_visibility".into(), format!("{:.3}", scene.look.visibility())),
        ("steering_scale".into(), "BDD 0..99, 49 straight, above 49 turns left".into()),
        ("motor_scale".into(), "BDD 0..99, 49 stop, above 49 forward".into()),
        ("mode_values".into(), "0 idle, 1 human, 2 autonomous".into()),
    ])
}

/// The camera rates `--fps` takes.
pub const MIN_FPS: u32 = 10;
pub const MAX_FPS: u32 = 60;

/// The car as a camera frame at `pos` ticks (fractional) sees it: between
/// two ticks, position, heading and speed interpolated; on a tick, that
/// tick's car exactly.
fn car_at(ticks: &[Tick], k: usize, a: f32) -> Car {
    match ticks.get(k + 1).filter(|_| a > 0.0) {
        Some(next) => ticks[k].car.towards(&next.car, a),
        None => ticks[k].car,
    }
}

/// One camera frame of a run: its stamp, the tick at or before it and how
/// far towards the next tick it lies.
#[derive(Clone, Copy)]
struct CameraFrame {
    index: u64,
    stamp_ns: u64,
    tick: usize,
    frac: f32,
}

/// What a run records at one stamp: a tick's controls, or a frame's images.
enum Msg<'a> {
    Tick(&'a Tick),
    Frame(&'a [u8], &'a [u8]),
}

/// The tick at or before `ns` after the run's start.
fn at_tick(ns: u64) -> usize {
    // Tick k is at floor(k * 1e9 / 30) ns: the largest such k.
    let mut k = (ns as u128 * HZ as u128 / 1_000_000_000) as u64;
    while (k + 1) * 1_000_000_000 / HZ as u64 <= ns {
        k += 1;
    }
    while k > 0 && k * 1_000_000_000 / HZ as u64 > ns {
        k -= 1;
    }
    k as usize
}

/// The frames of a run of `ticks` 30 Hz ticks at `fps`, up to its last tick.
fn camera_frames(ticks: usize, fps: u32, start: u64) -> Vec<CameraFrame> {
    let hz = HZ as u64;
    let last = ticks.saturating_sub(1) as u64;
    // Frame j is at j / fps s, tick j * 30 / fps: exact rationals, so at 30 Hz frame j is tick j.
    (0..=last * fps as u64 / hz)
        .map(|j| {
            let num = j * hz;
            let (k, rem) = (num / fps as u64, num % fps as u64);
            CameraFrame { index: j, stamp_ns: start + j * 1_000_000_000 / fps as u64, tick: k as usize, frac: rem as f32 / fps as f32 }
        })
        .collect()
}

/// Records one run to `dir` (one MCAP file, or a bag folder split every
/// `split_every_s` seconds). `progress` advances by one per frame.
fn synth_run(spec: &RunSpec, dir: &Path, topics: &TopicMap, split_every_s: Option<f32>, interventions: bool, progress: &ProgressBar) -> Result<PathBuf> {
    let scene = spec.scene();
    let ticks = if interventions { simulate_interventions(spec, &scene) } else { simulate(spec, &scene) };
    let renderer = StereoRenderer::new(spec.rig);
    let meta = metadata(spec, &scene, Expert::new(spec.seed, &scene.look).top_speed());
    let name = spec.file_name();
    let stem = name.trim_end_matches(".mcap").to_string();
    let per_file = split_every_s.map(|s| ((s * HZ).round() as usize).max(1));
    // A bag folder is written under a temporary name and renamed when whole.
    let (target, folder) = match per_file {
        None => (dir.join(&name), None),
        Some(_) => {
            let tmp = dir.join(format!(".{stem}.tmp-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&tmp);
            std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
            (tmp.join(format!("{stem}_0.mcap")), Some(tmp))
        }
    };
    let mut w = RunWriter::create(&target, topics, meta.clone())?;
    let mut parts: Vec<String> = Vec::new();
    let mut counts: BTreeMap<String, (String, usize)> = BTreeMap::new();
    let mut finish = |w: RunWriter, parts: &mut Vec<String>| -> Result<()> {
        for (t, (ty, n)) in &w.counts {
            counts.entry(t.clone()).or_insert_with(|| (ty.clone(), 0)).1 += n;
        }
        let p = w.finish()?;
        parts.push(p.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default());
        Ok(())
    };
    let start = spec.start_ns();
    let tick_stamp = |k: usize| start + k as u64 * 1_000_000_000 / HZ as u64;
    // A new file before the messages of tick k, k a multiple of per_file:
    // every message stamped at or after that tick goes into it.
    let mut next_split = per_file.map(|n| (n, tick_stamp(n)));
    let mut emit = |w: &mut RunWriter, parts: &mut Vec<String>, stamp: u64, msg: Msg| -> Result<()> {
        if let (Some((n, at)), Some(f)) = (next_split, &folder)
            && stamp >= at
        {
            let file = at_tick(stamp - start) / n;
            let next = RunWriter::create(&f.join(format!("{stem}_{file}.mcap")), topics, meta.clone())?;
            finish(std::mem::replace(w, next), parts)?;
            next_split = Some((n, tick_stamp((file + 1) * n)));
        }
        match msg {
            Msg::Tick(tick) => w.write_tick_controls(stamp, tick.steering, tick.motor, tick.mode, &imu_for(tick, Time::from_nanos(stamp)), tick.car.v, tick.intervened),
            Msg::Frame(l, r) => {
                w.write_image(0, stamp, l)?;
                w.write_image(1, stamp, r)
            }
        }
    };
    let mut ticks_written = 0usize;
    // Render in parallel a batch at a time, write in time order (a frame's
    // images before its tick's controls): memory stays bounded for long runs.
    for batch in camera_frames(ticks.len(), spec.fps, start).chunks(64) {
        let frames: Vec<[Vec<u8>; 2]> = batch
            .par_iter()
            .map(|f| {
                let (car, t) = if f.frac == 0.0 { (ticks[f.tick].car, ticks[f.tick].t) } else { (car_at(&ticks, f.tick, f.frac), f.index as f32 / spec.fps as f32) };
                renderer.render_jpeg(&scene, &car, t, f.index, spec.jpeg_quality)
            })
            .collect();
        for (f, [l, r]) in batch.iter().zip(&frames) {
            while ticks_written < ticks.len() && tick_stamp(ticks_written) < f.stamp_ns {
                emit(&mut w, &mut parts, tick_stamp(ticks_written), Msg::Tick(&ticks[ticks_written]))?;
                ticks_written += 1;
            }
            emit(&mut w, &mut parts, f.stamp_ns, Msg::Frame(l, r))?;
        }
        progress.inc(batch.len() as u64);
    }
    for (k, tick) in ticks.iter().enumerate().skip(ticks_written) {
        emit(&mut w, &mut parts, tick_stamp(k), Msg::Tick(tick))?;
    }
    finish(w, &mut parts)?;
    let Some(tmp) = folder else { return Ok(target) };
    let duration = ticks.len().saturating_sub(1) as u64 * 1_000_000_000 / HZ as u64;
    seal_bag(&tmp, &dir.join(&stem), &parts, &counts, start, duration)
}

/// Writes a finished bag folder's metadata.yaml and renames the folder to
/// `bag`, replacing an older one.
fn seal_bag(tmp: &Path, bag: &Path, parts: &[String], counts: &BTreeMap<String, (String, usize)>, start: u64, duration: u64) -> Result<PathBuf> {
    let topic_counts: Vec<(String, String, usize)> = counts.iter().map(|(t, (ty, n))| (t.clone(), ty.clone(), *n)).collect();
    let total = topic_counts.iter().map(|c| c.2).sum();
    let yaml = crate::runs::recording::metadata_yaml(parts, start, duration, &topic_counts, total);
    crate::fsutil::write_atomic(&tmp.join(crate::runs::recording::BAG_METADATA), yaml.as_bytes())?;
    if bag.exists() {
        std::fs::remove_dir_all(bag).with_context(|| format!("replacing {}", bag.display()))?;
    }
    std::fs::rename(tmp, bag).with_context(|| format!("renaming {} to {}", tmp.display(), bag.display()))?;
    Ok(bag.to_path_buf())
}

/// Records `opts.runs` runs into `dir` (created if missing), one MCAP file each.
pub fn synth(opts: &SynthOptions, dir: &Path, show_progress: bool) -> Result<Vec<PathBuf>> {
    opts.check()?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let frames_per_run = opts.frames_per_run();
    let pb = if show_progress { ProgressBar::new(frames_per_run * opts.runs as u64) } else { ProgressBar::hidden() };
    pb.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} frames {per_sec} eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let mut out = Vec::new();
    for i in 0..opts.runs {
        let spec = opts.run(i);
        pb.set_message(format!("run {}/{} ({})", i + 1, opts.runs, spec.condition.name()));
        out.push(synth_run(&spec, dir, &opts.topics, opts.split_every_s, opts.interventions, &pb)?);
    }
    pb.finish_and_clear();
    Ok(out)
}

/// Records, of the runs `opts` describes, those whose file names are in
/// `names`, into `dir`; a run already there (whole: runs are written under
/// a temporary name and renamed) is reused. Returns their paths in `names`' order.
pub fn synth_named(opts: &SynthOptions, names: &[String], dir: &Path, show_progress: bool) -> Result<Vec<PathBuf>> {
    opts.check()?;
    anyhow::ensure!(opts.split_every_s.is_none(), "synthesizing runs by name needs single-file runs");
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let specs: Vec<RunSpec> = (0..opts.runs).map(|i| opts.run(i)).collect();
    let mut wanted = Vec::new();
    for n in names {
        let Some(spec) = specs.iter().find(|s| &s.file_name() == n) else {
            bail!("no run named {n} among the {} runs of this data set", opts.runs);
        };
        wanted.push(spec);
    }
    let missing: Vec<&RunSpec> = wanted.iter().copied().filter(|s| !dir.join(s.file_name()).is_file()).collect();
    let frames_per_run = opts.frames_per_run();
    let pb = if show_progress && !missing.is_empty() { ProgressBar::new(frames_per_run * missing.len() as u64) } else { ProgressBar::hidden() };
    pb.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} frames {per_sec} eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    for (k, spec) in missing.iter().enumerate() {
        pb.set_message(format!("run {}/{} ({})", k + 1, missing.len(), spec.file_name()));
        synth_run(spec, dir, &opts.topics, None, opts.interventions, &pb)?;
    }
    pb.finish_and_clear();
    Ok(wanted.iter().map(|s| dir.join(s.file_name())).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expert_stays_on_the_path_and_covers_off_centre_states() {
        let opts = SynthOptions { runs: 8, seconds: 60.0, ..SynthOptions::default() };
        for i in 0..opts.runs {
            let spec = opts.run(i);
            let scene = spec.scene();
            let ticks = simulate(&spec, &scene);
            let off = ticks.iter().filter(|t| !t.on_path).count();
            assert_eq!(off, 0, "run {i}: the expert left the path on {off} ticks");
            let mut hint = None;
            let mut max_lat = 0f32;
            for t in &ticks {
                let j = scene.track.nearest(t.car.x, t.car.y, hint, 40);
                hint = Some(j);
                max_lat = max_lat.max(scene.track.lateral(j, t.car.x, t.car.y).abs());
            }
            assert!(max_lat > 0.15, "run {i}: never drifted off centre (max {max_lat:.2} m)");
            let moving: Vec<&Tick> = ticks.iter().filter(|t| t.mode == MODE_HUMAN).collect();
            let (lo, hi) = moving.iter().fold((99f32, 0f32), |(lo, hi), t| (lo.min(t.steering), hi.max(t.steering)));
            assert!(hi - lo > 15.0, "run {i}: steering spans only {lo:.0}..{hi:.0}");
            let dist: f32 = ticks.iter().map(|t| t.car.v * DT).sum();
            assert!(dist > 30.0, "run {i}: drove only {dist:.1} m in a minute");
        }
    }

    /// Mean motor per metre of the centre line, over the driving ticks.
    fn motor_by_metre(ticks: &[Tick], track: &Track) -> Vec<Option<f32>> {
        let per_m = track.points_per_metre() as usize;
        let mut sums = vec![(0f32, 0usize); track.pts.len() / per_m + 1];
        let mut hint = None;
        for t in ticks.iter().filter(|t| t.mode == MODE_HUMAN) {
            let j = track.nearest(t.car.x, t.car.y, hint, 40);
            hint = Some(j);
            let b = &mut sums[j / per_m];
            b.0 += t.motor;
            b.1 += 1;
        }
        sums.into_iter().map(|(s, n)| (n > 0).then(|| s / n as f32)).collect()
    }

    #[test]
    fn the_same_track_and_light_give_the_same_speed_profile_whatever_the_expert_seed() {
        // Two experts (different drift episodes, noise and run spread) on one day track:
        // where the road curves they slow alike, so the profiles agree up to the noise.
        let spec = SynthOptions { conditions: vec![Condition::Day], ..SynthOptions::default() }.run(0);
        let scene = spec.scene();
        let a = motor_by_metre(&drive_expert(Expert::new(11, &scene.look), 120.0, &scene.track), &scene.track);
        let b = motor_by_metre(&drive_expert(Expert::new(12, &scene.look), 120.0, &scene.track), &scene.track);
        let pairs: Vec<(f32, f32)> = a.iter().zip(&b).filter_map(|(x, y)| Some(((*x)?, (*y)?))).collect();
        assert!(pairs.len() > 30, "only {} metres driven by both", pairs.len());
        let n = pairs.len() as f32;
        let (ma, mb) = (pairs.iter().map(|p| p.0).sum::<f32>() / n, pairs.iter().map(|p| p.1).sum::<f32>() / n);
        let cov: f32 = pairs.iter().map(|p| (p.0 - ma) * (p.1 - mb)).sum();
        let (va, vb): (f32, f32) = (pairs.iter().map(|p| (p.0 - ma).powi(2)).sum(), pairs.iter().map(|p| (p.1 - mb).powi(2)).sum());
        let corr = cov / (va * vb).sqrt();
        let mad = pairs.iter().map(|p| (p.0 - p.1).abs()).sum::<f32>() / n;
        assert!(corr > 0.8, "speed profiles of two experts on one track correlate only {corr:.2}");
        assert!(mad < 1.5, "speed profiles differ by {mad:.2} motor units per metre on average");
        // And the profile is the track's: it spans several motor units.
        let (lo, hi) = a.iter().flatten().fold((99f32, 0f32), |(l, h), &m| (l.min(m), h.max(m)));
        assert!(hi - lo > 4.0, "the speed barely follows the road ({lo:.1}..{hi:.1})");
    }

    #[test]
    fn night_and_dusk_are_slower_than_day_on_the_same_track() {
        let spec = SynthOptions::default().run(0);
        let track = Track::generate(spec.seed, spec.shape, spec.reverse);
        let mean_motor = |c: Condition| {
            let look = Look::random(spec.seed, c);
            let ticks = drive_expert(Expert::new(spec.seed, &look), 60.0, &track);
            let driving: Vec<f32> = ticks.iter().filter(|t| t.mode == MODE_HUMAN).map(|t| t.motor).collect();
            assert_eq!(ticks.iter().filter(|t| !t.on_path).count(), 0, "the expert left the path at {}", c.name());
            driving.iter().sum::<f32>() / driving.len() as f32
        };
        let (day, dusk, night) = (mean_motor(Condition::Day), mean_motor(Condition::Dusk), mean_motor(Condition::Night));
        // Motor 49 is standstill: compare the speeds above it.
        let speed = |m: f32| m - MOTOR_STOP;
        assert!(speed(night) < 0.8 * speed(day), "night {night:.1} is not clearly slower than day {day:.1}");
        assert!(speed(dusk) < 0.95 * speed(day) && speed(dusk) > speed(night), "dusk {dusk:.1} is not between night {night:.1} and day {day:.1}");
        // Still above what training counts as moving (scaled motor 0.53).
        assert!(night > 0.53 * 99.0 + 2.0, "night's mean motor {night:.1} is close to standing still");
    }

    #[test]
    fn runs_of_one_light_differ_in_speed_by_a_few_percent_only() {
        // No hidden per-run cruise speed: on one track and light, the run's
        // top speed spreads by at most 3%.
        let look = Look::random(7, Condition::Day);
        let tops: Vec<f32> = (0..40).map(|s| Expert::new(s, &look).top_speed()).collect();
        let (lo, hi) = tops.iter().fold((f32::MAX, 0f32), |(l, h), &v| (l.min(v), h.max(v)));
        assert!(hi / lo < 1.065 && hi / lo > 1.02, "top speeds span {lo:.3}..{hi:.3} m/s");
    }

    #[test]
    fn runs_synthesized_by_name_are_those_of_the_whole_set() {
        let dir = tempfile::tempdir().unwrap();
        let opts = SynthOptions { runs: 3, seconds: 1.5, ..SynthOptions::default() };
        let all = synth(&opts, &dir.path().join("all"), false).unwrap();
        let name = opts.run(2).file_name();
        let some = synth_named(&opts, std::slice::from_ref(&name), &dir.path().join("some"), false).unwrap();
        assert_eq!(some, vec![dir.path().join("some").join(&name)]);
        assert_eq!(std::fs::read(&some[0]).unwrap(), std::fs::read(&all[2]).unwrap(), "not the same bytes as in the whole set");
        // Found again, not rewritten; an unknown name is an error naming it.
        let t = std::fs::metadata(&some[0]).unwrap().modified().unwrap();
        synth_named(&opts, std::slice::from_ref(&name), &dir.path().join("some"), false).unwrap();
        assert_eq!(std::fs::metadata(&some[0]).unwrap().modified().unwrap(), t);
        let err = synth_named(&opts, &["run-009-day-ccw.mcap".to_string()], &dir.path().join("x"), false).unwrap_err();
        assert!(format!("{err:#}").contains("run-009-day-ccw.mcap"), "{err:#}");
    }

    #[test]
    fn idle_start_then_human_driving() {
        let spec = SynthOptions::default().run(0);
        let ticks = simulate(&spec, &spec.scene());
        assert!(ticks[..30].iter().all(|t| t.mode == MODE_IDLE && t.motor == MOTOR_STOP));
        assert!(ticks[30..].iter().all(|t| t.mode == MODE_HUMAN && t.motor > MOTOR_STOP));
    }
}
