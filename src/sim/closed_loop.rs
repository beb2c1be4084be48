//! Closed-loop driving on the built-in track (shared/spec/sim.md, the
//! paper's Table 3): a policy steers the car, a failure is both front wheels
//! off the path, the car is put back on the centre line at the nearest point
//! and the clock runs on. Autonomy charges 6 s per intervention, as the
//! paper does: (t - 6 n) / t.
//!
//! Policies see what a car's computer would: JPEG frames from the stereo
//! rig, encoded and decoded exactly as in a recorded run. Frames are only
//! rendered on the ticks a policy looks at them, so baselines that do not
//! look (the expert, straight ahead) cost nothing to render.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;

use super::car::{Car, DT, HZ, MOTOR_STOP, STEER_CENTRE};
use super::expert::Expert;
use super::record::{MODE_AUTONOMOUS, MODE_HUMAN, MODE_IDLE, RunWriter, TickMessages};
use super::render::{Condition, Look, Rig, Scene};
use super::stereo::StereoRenderer;
use crate::facts::splitmix;
use super::track::{Shape, Track};
use crate::ros::msgs::{Header, Imu, Time};
use crate::topics::TopicMap;

/// Seconds a person needs to put the car back, charged per failure.
pub const INTERVENTION_S: f64 = 6.0;
/// The straight-ahead baseline's motor command: about 1.2 m/s, the middle of the expert's speeds.
pub const STRAIGHT_MOTOR: f32 = 64.0;
pub(crate) const JPEG_QUALITY: u8 = 85;
/// 2026-06-01T00:00:00Z: recorded drives start here (synth runs are in January).
const EPOCH_NS: u64 = 1_780_272_000 * 1_000_000_000;

/// What a policy is shown on a tick it looks: both cameras, RGB8 at the
/// rig's size, after a JPEG round trip (what a recorded run holds).
pub struct Frames {
    pub left: Vec<u8>,
    pub right: Vec<u8>,
    pub width: usize,
    pub height: usize,
    /// With a camera off the tick rate (`drive sim --fps`): the frame's
    /// stamp after the last (re)start; None on the 30 Hz ticks.
    pub stamp_ns: Option<u64>,
    /// The JPEGs the frames were decoded from (left, right): what a car's
    /// cameras would publish (`drive sim --ros`).
    pub jpeg: [Vec<u8>; 2],
}

/// Something that drives: the expert, a constant command, or a trained net.
pub trait Policy {
    fn name(&self) -> String;
    /// Whether it looks at the cameras on tick `k` (30 Hz ticks since the
    /// last (re)start); frames are rendered only then.
    fn looks(&self, k: u64) -> bool;
    /// The command (steering, motor on the 0..99 scale) from tick `k` on,
    /// or None to keep the previous one (the car starts stopped).
    fn act(&mut self, k: u64, car: &Car, track: &Track, frames: Option<&Frames>) -> Result<Option<(f32, f32)>>;
    /// For a camera that is not at the tick rate (`drive sim --fps`):
    /// whether it looks at the frame stamped `t_ns` after the last
    /// (re)start. Frames are rendered only then. Policies that never look
    /// keep the default.
    fn looks_at(&mut self, _t_ns: u64) -> bool {
        false
    }
    /// The car was put back on the track: forget the past.
    fn reset(&mut self);
    /// What a teacher would have commanded on the tick just acted on, for a
    /// recording to carry instead of the command sent (DAgger's labels:
    /// `crate::dagger`). None: record the command sent.
    fn label(&self) -> Option<(f32, f32)> {
        None
    }
    /// Whether its drives are recorded with [`Policy::label`]s.
    fn labels(&self) -> bool {
        false
    }
    /// For a recorded drive with overlays (`drive sim --record --overlay`):
    /// the saliency behind the command just given. None: no overlay.
    fn saliency(&self) -> Option<crate::plan::saliency::Saliency> {
        None
    }
}

/// The driver who recorded the training data (pure pursuit, with its noise and drift episodes).
pub struct ExpertPolicy {
    expert: Expert,
}

impl ExpertPolicy {
    /// The expert of `seed`, driving in the light of trial `t` (its speed follows the light).
    pub fn new(seed: u64, t: &Trial) -> Self {
        Self { expert: Expert::new(seed, &t.look()) }
    }
}

impl Policy for ExpertPolicy {
    fn name(&self) -> String {
        "expert".into()
    }
    fn looks(&self, _: u64) -> bool {
        false
    }
    fn act(&mut self, _: u64, car: &Car, track: &Track, _: Option<&Frames>) -> Result<Option<(f32, f32)>> {
        let c = self.expert.command(car, track);
        Ok(Some((c.steering, c.motor)))
    }
    fn reset(&mut self) {
        self.expert.progress = None;
    }
}

/// The trivial policy: wheels straight, constant motor. Its figures are the floor a net must beat.
pub struct StraightPolicy {
    pub motor: f32,
}

impl Policy for StraightPolicy {
    fn name(&self) -> String {
        "straight".into()
    }
    fn looks(&self, _: u64) -> bool {
        false
    }
    fn act(&mut self, _: u64, _: &Car, _: &Track, _: Option<&Frames>) -> Result<Option<(f32, f32)>> {
        Ok(Some((STEER_CENTRE, self.motor)))
    }
    fn reset(&mut self) {}
}

/// One trial: a track, a direction, a condition, a duration.
#[derive(Clone, Debug, Serialize)]
pub struct Trial {
    pub index: usize,
    pub seed: u64,
    pub reverse: bool,
    pub condition: Condition,
    pub shape: Shape,
    pub seconds: f32,
    /// The cameras' rate; the car ticks at 30 Hz whatever it is.
    #[serde(skip_serializing_if = "super::synth::is_tick_rate")]
    pub fps: u32,
}

impl Trial {
    /// The trial's light and surfaces (what `drive` renders it with).
    pub fn look(&self) -> Look {
        Look::random(self.seed, self.condition)
    }

    pub fn direction(&self) -> &'static str {
        if self.reverse { "cw" } else { "ccw" }
    }
}

/// The trials of a protocol: `per_direction` tracks, each driven in the
/// chosen directions; conditions cycle; every fourth track is an oval (as
/// in the training data, but from other seeds, so no track is one the nets
/// were trained on).
pub fn trials(per_direction: usize, directions: &[bool], conditions: &[Condition], seconds: f32, seed: u64) -> Vec<Trial> {
    let mut out = Vec::new();
    for &reverse in directions {
        for k in 0..per_direction {
            let i = out.len();
            out.push(Trial {
                index: i,
                seed: splitmix(splitmix(seed ^ 0x5349_4d5f_7472_6b00) ^ k as u64),
                reverse,
                condition: conditions[k % conditions.len().max(1)],
                shape: if k % 4 == 3 { Shape::Oval } else { Shape::Random },
                seconds,
                fps: HZ as u32,
            });
        }
    }
    out
}

#[derive(Clone, Debug, Serialize)]
pub struct TrialResult {
    pub trial: usize,
    pub direction: &'static str,
    pub condition: Condition,
    pub track_length_m: f32,
    pub time_s: f64,
    pub distance_m: f64,
    pub failures: usize,
    /// Seconds of driving per failure; None without a failure (it is then more than `time_s`).
    pub time_to_failure_s: Option<f64>,
    pub distance_to_failure_m: Option<f64>,
    pub autonomy: f64,
    /// Mean absolute distance of the car from the centre line.
    pub mean_offset_m: f64,
}

/// Totals over trials, as Table 3 reports them.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Totals {
    pub policy: String,
    pub trials: usize,
    pub time_s: f64,
    pub distance_m: f64,
    pub failures: usize,
    pub time_to_failure_s: Option<f64>,
    pub distance_to_failure_m: Option<f64>,
    pub autonomy: f64,
    pub mean_offset_m: f64,
    pub mean_speed_mps: f64,
}

pub fn autonomy(time_s: f64, failures: usize) -> f64 {
    if time_s > 0.0 { (time_s - INTERVENTION_S * failures as f64) / time_s } else { f64::NAN }
}

fn per_failure(x: f64, n: usize) -> Option<f64> {
    (n > 0).then(|| x / n as f64)
}

pub fn totals(policy: &str, results: &[TrialResult]) -> Totals {
    let time_s: f64 = results.iter().map(|r| r.time_s).sum();
    let distance_m: f64 = results.iter().map(|r| r.distance_m).sum();
    let failures: usize = results.iter().map(|r| r.failures).sum();
    let offset: f64 = results.iter().map(|r| r.mean_offset_m * r.time_s).sum::<f64>() / time_s.max(1e-9);
    Totals {
        policy: policy.to_string(),
        trials: results.len(),
        time_s,
        distance_m,
        failures,
        time_to_failure_s: per_failure(time_s, failures),
        distance_to_failure_m: per_failure(distance_m, failures),
        autonomy: autonomy(time_s, failures),
        mean_offset_m: offset,
        mean_speed_mps: distance_m / time_s.max(1e-9),
    }
}

/// The car at rest on the centre line at point `i`, facing the driving direction.
pub(crate) fn placed(track: &Track, i: usize) -> Car {
    let p = track.pts[i];
    let t = track.tangent[i];
    Car { x: p[0], y: p[1], yaw: t[1].atan2(t[0]), ..Car::default() }
}

pub(crate) fn decode_jpeg(bytes: &[u8]) -> Result<Vec<u8>> {
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg).context("decoding a rendered frame")?;
    Ok(img.to_rgb8().into_raw())
}

/// The recorder of a trial's drive, in the synth layout.
fn trial_writer(p: &Path, trial: &Trial, policy: &dyn Policy, track: &Track) -> Result<RunWriter> {
    let meta = BTreeMap::from([
        ("drive_version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        ("policy".to_string(), policy.name()),
        ("trial".to_string(), serde_json::to_string(trial)?),
        ("track_length_m".to_string(), format!("{:.2}", track.length)),
        ("mode_values".to_string(), "0 idle (waiting for frames), 1 the teacher's label (a labelled drive), 2 autonomous".to_string()),
        ("commands".to_string(), if policy.labels() { "the teacher's command in each state (DAgger labels), not the one sent" } else { "the command sent" }.to_string()),
    ]);
    RunWriter::create(p, &TopicMap::default(), meta)
}

/// One recorded tick: both frames, the command sent, the mode and the IMU.
fn record_tick(w: &mut RunWriter, trial: &Trial, tick: u64, car: &Car, [l, r]: &[Vec<u8>; 2], (steering, motor): (f32, f32), mode: u8) -> Result<()> {
    let stamp_ns = tick_stamp(trial, tick);
    let (s, c) = (car.yaw / 2.0).sin_cos();
    let imu = Imu {
        header: Header { stamp: Time::from_nanos(stamp_ns), frame_id: "imu_link".into() },
        orientation: [0.0, 0.0, s as f64, c as f64],
        angular_velocity: [0.0, 0.0, car.yaw_rate() as f64],
        linear_acceleration: [car.accel as f64, (car.v * car.yaw_rate()) as f64, 9.81],
        ..Imu::default()
    };
    w.write_tick(&TickMessages { stamp_ns, left_jpeg: l, right_jpeg: r, steering, motor, mode, imu, wheel_speed: car.v, intervened: false })
}

fn tick_stamp(trial: &Trial, tick: u64) -> u64 {
    EPOCH_NS + trial.index as u64 * 3_600_000_000_000 + tick * 1_000_000_000 / HZ as u64
}

/// A frame the policy acted on, to draw.
struct Drawn<'a> {
    tick: u64,
    frames: &'a Frames,
    saliency: &'a crate::plan::saliency::Saliency,
    /// The expert's intent and the net's command, on the 0..99 scale.
    expert: (f32, f32),
    net: (f32, f32),
}

fn steer_of(s: f32) -> f64 {
    ((s - STEER_CENTRE) / 50.0) as f64
}

/// A tick's overlay: the left camera with the net's saliency, the paths
/// of the expert's intent and of the net's command.
fn overlay_of(trial: &Trial, d: &Drawn) -> crate::viz::Overlay {
    let text = format!("expert steering {:.1} motor {:.1} | net steering {:.1} motor {:.1}", d.expert.0, d.expert.1, d.net.0, d.net.1);
    let size = (d.frames.width, d.frames.height);
    let shown = crate::viz::shown(&d.frames.left, size, d.saliency);
    crate::viz::frame_overlay(tick_stamp(trial, d.tick), &shown, size, (steer_of(d.expert.0), steer_of(d.net.0)), &text)
}

/// A drawn frame into the drive's overlays and video, where asked for.
fn draw_outputs(out: &Outputs, trial: &Trial, d: &Drawn, (writer, video): (Option<&mut RunWriter>, &mut Option<crate::viz::video::Video>), speed: f32, failures: usize) -> Result<()> {
    if let (Some(w), true) = (writer, out.overlay) {
        w.write_overlay(&overlay_of(trial, d))?;
    }
    match out.video {
        Some(path) => video_frame(video, path, trial, d, speed, failures),
        None => Ok(()),
    }
}

/// One panel of a drive's video (the file opened on the first).
fn video_frame(video: &mut Option<crate::viz::video::Video>, path: &Path, trial: &Trial, d: &Drawn, speed: f32, failures: usize) -> Result<()> {
    use crate::viz::video::{Panel, Video, draw, panel_size};
    let size = (d.frames.width, d.frames.height);
    if video.is_none() {
        let (w, h, _) = panel_size(size);
        *video = Some(Video::create(path, (w, h))?);
    }
    let shown = crate::viz::shown(&d.frames.left, size, d.saliency);
    let text = format!("{speed:.2} m/s   failures {failures}   steering expert {:.1} net {:.1}", d.expert.0, d.net.0);
    let panel = Panel { camera: &d.frames.left, overlay: &shown, size, steer: (Some(steer_of(d.expert.0)), steer_of(d.net.0)), time_s: d.tick as f64 / HZ as f64, text };
    video.as_mut().expect("opened").push(tick_stamp(trial, d.tick), &draw(&panel)?)
}

/// A command clamped to the range a car takes.
fn clamped(c: (f32, f32)) -> (f32, f32) {
    (c.0.clamp(0.0, crate::facts::COMMAND_MAX), c.1.clamp(0.0, crate::facts::COMMAND_MAX))
}

/// A camera at its own rate: the frames of this 1/30 s tick, each showing
/// the car where it is then on the way to the next tick under the command
/// in force. Returns the last command the policy gave on them, if any.
fn camera_frames(
    (scene, renderer, rig): (&Scene, &StereoRenderer, Rig),
    car: &Car,
    cmd: Option<(f32, f32)>,
    (since_start, tick): (u64, u64),
    fps: u64,
    policy: &mut dyn Policy,
) -> Result<Option<(f32, f32)>> {
    let t = tick as f32 * DT;
    let mut next = *car;
    let (st, mo) = cmd.unwrap_or((STEER_CENTRE, MOTOR_STOP));
    next.step(st, mo);
    let tick_ns = |k: u64| k * 1_000_000_000 / HZ as u64;
    let (from, to) = (tick_ns(since_start), tick_ns(since_start + 1));
    let first = (from * fps).div_ceil(1_000_000_000);
    let mut given = None;
    for j in first.. {
        let stamp = j * 1_000_000_000 / fps;
        if stamp >= to {
            break;
        }
        if !policy.looks_at(stamp) {
            continue;
        }
        let a = (stamp - from) as f32 / (to - from) as f32;
        let seen = car.towards(&next, a);
        let [l, r] = renderer.render_jpeg(scene, &seen, t + a * DT, tick * 2 + j, JPEG_QUALITY);
        let frames = Frames { left: decode_jpeg(&l)?, right: decode_jpeg(&r)?, width: rig.width, height: rig.height, stamp_ns: Some(stamp), jpeg: [l, r] };
        if let Some(c) = policy.act(since_start, car, &scene.track, Some(&frames))? {
            given = Some(clamped(c));
        }
    }
    Ok(given)
}

/// Drives one trial. With `record`, every 30 Hz tick is rendered and
/// written as a run in the synth layout (mode 2 while the policy drives,
/// 0 while it waits for its first frames).
pub fn drive(trial: &Trial, rig: Rig, policy: &mut dyn Policy, record: Option<&Path>) -> Result<TrialResult> {
    drive_to(trial, rig, policy, &Outputs { record, overlay: true, video: None })
}

/// What a drive writes besides its result.
#[derive(Clone, Copy, Default)]
pub struct Outputs<'a> {
    /// The drive as a run ([`drive`]'s `record`).
    pub record: Option<&'a Path>,
    /// With `record`: the saliency overlays of a policy that gives them ([`Policy::saliency`]).
    pub overlay: bool,
    /// An MP4 of the frames the policy acted on, with its saliency, a
    /// steering gauge (the expert's intent and the net's command), the
    /// speed and the failures so far.
    pub video: Option<&'a Path>,
}

/// [`drive`] with its outputs.
pub fn drive_to(trial: &Trial, rig: Rig, policy: &mut dyn Policy, out: &Outputs) -> Result<TrialResult> {
    let record = out.record;
    anyhow::ensure!(
        trial.fps == HZ as u32 || (record.is_none() && out.video.is_none()),
        "recording a drive writes the 30 Hz ticks' frames; it takes no --fps (here {})",
        trial.fps
    );
    let track = Track::generate(trial.seed, trial.shape, trial.reverse);
    let scene = Scene::new(track, trial.look(), trial.seed);
    let track = &scene.track;
    let renderer = StereoRenderer::new(rig);
    let mut writer = record.map(|p| trial_writer(p, trial, policy, track)).transpose()?;
    let n = (trial.seconds * HZ).round() as u64;
    let mut car = placed(track, 0);
    let mut cmd: Option<(f32, f32)> = None;
    let mut since_start = 0u64;
    let mut hint = Some(0);
    let (mut failures, mut distance, mut offset_sum) = (0usize, 0f64, 0f64);
    // The expert's intent beside the net's command on the overlays.
    let mut labeller: Option<Expert> = None;
    let mut video: Option<crate::viz::video::Video> = None;
    policy.reset();
    let camera = (trial.fps != HZ as u32).then_some(trial.fps as u64);
    for tick in 0..n {
        let t = tick as f32 * DT;
        if let Some(fps) = camera {
            cmd = camera_frames((&scene, &renderer, rig), &car, cmd, (since_start, tick), fps, policy)?.or(cmd);
        }
        let looks = camera.is_none() && policy.looks(since_start);
        let jpegs = (looks || writer.is_some()).then(|| renderer.render_jpeg(&scene, &car, t, tick, JPEG_QUALITY));
        let frames = match (&jpegs, looks) {
            (Some([l, r]), true) => Some(Frames { left: decode_jpeg(l)?, right: decode_jpeg(r)?, width: rig.width, height: rig.height, stamp_ns: None, jpeg: [l.clone(), r.clone()] }),
            _ => None,
        };
        if let Some(c) = policy.act(since_start, &car, track, frames.as_ref())? {
            cmd = Some(clamped(c));
            let wants = (writer.is_some() && out.overlay) || out.video.is_some();
            if let (true, Some(f), Some(sal)) = (wants, &frames, policy.saliency()) {
                let teacher = labeller.get_or_insert_with(|| Expert::new(trial.seed, &scene.look)).command(&car, track);
                let drawn = Drawn { tick, frames: f, saliency: &sal, expert: (teacher.intent_steering, teacher.intent_motor), net: clamped(c) };
                draw_outputs(out, trial, &drawn, (writer.as_mut(), &mut video), car.v, failures)?;
            }
        }
        let (steering, motor) = cmd.unwrap_or((STEER_CENTRE, MOTOR_STOP));
        if let (Some(w), Some(jpegs)) = (writer.as_mut(), &jpegs) {
            // A labelled drive records the teacher's command as a human's
            // (training reads it as any recording), else the command sent.
            let (sent, mode) = match policy.label() {
                Some(l) => (l, if cmd.is_some() { MODE_HUMAN } else { MODE_IDLE }),
                None => ((steering, motor), if cmd.is_some() { MODE_AUTONOMOUS } else { MODE_IDLE }),
            };
            record_tick(w, trial, tick, &car, jpegs, sent, mode)?;
        }
        car.step(steering, motor);
        since_start += 1;
        distance += (car.v * DT) as f64;
        let j = track.nearest(car.x, car.y, hint, 40);
        hint = Some(j);
        offset_sum += track.lateral(j, car.x, car.y).abs() as f64;
        if car.front_wheels().iter().all(|w| !track.on_path(w[0], w[1])) {
            failures += 1;
            let j = track.nearest(car.x, car.y, None, 0);
            hint = Some(j);
            car = placed(track, j);
            cmd = None;
            since_start = 0;
            policy.reset();
        }
    }
    if let Some(w) = writer {
        w.finish()?;
    }
    if let Some(v) = video {
        v.finish(100_000_000)?;
    }
    Ok(result_of(trial, track, n, distance, failures, offset_sum))
}

/// A trial's figures from its `n` ticks.
fn result_of(trial: &Trial, track: &Track, n: u64, distance: f64, failures: usize, offset_sum: f64) -> TrialResult {
    let time_s = n as f64 / HZ as f64;
    TrialResult {
        trial: trial.index,
        direction: trial.direction(),
        condition: trial.condition,
        track_length_m: track.length,
        time_s,
        distance_m: distance,
        failures,
        time_to_failure_s: per_failure(time_s, failures),
        distance_to_failure_m: per_failure(distance, failures),
        autonomy: autonomy(time_s, failures),
        mean_offset_m: offset_sum / n.max(1) as f64,
    }
}

/// The file a trial's drive is recorded to: `base` itself for one trial, else STEM-NN-DIR.mcap.
fn record_path(base: &Path, trial: &Trial, total: usize) -> PathBuf {
    if total == 1 {
        return base.to_path_buf();
    }
    let stem = base.file_stem().map_or("drive".into(), |s| s.to_string_lossy().to_string());
    base.with_file_name(format!("{stem}-{:02}-{}.mcap", trial.index, trial.direction()))
}

/// Drives every trial with a fresh policy from `make`, trials in parallel
/// (each is independent and deterministic, so the order does not matter).
pub fn drive_all<P: Policy>(make: &(dyn Fn(&Trial) -> P + Sync), name: &str, trials: &[Trial], record: Option<&Path>, progress: bool) -> Result<Vec<TrialResult>> {
    drive_all_to(make, name, trials, &Outputs { record, overlay: true, video: None }, progress)
}

/// [`drive_all`] with its outputs (one file of each per trial, named as [`record_path`] names them).
pub fn drive_all_to<P: Policy>(make: &(dyn Fn(&Trial) -> P + Sync), name: &str, trials: &[Trial], out: &Outputs, progress: bool) -> Result<Vec<TrialResult>> {
    let rig = Rig::new(crate::facts::WIDTH, crate::facts::HEIGHT);
    let pb = if progress { ProgressBar::new(trials.len() as u64) } else { ProgressBar::hidden() };
    pb.set_style(
        ProgressStyle::with_template("{msg} [{bar:25}] {pos}/{len} trials eta {eta}").expect("valid template").progress_chars("=> "),
    );
    pb.set_message(format!("driving {name}"));
    let out = trials
        .par_iter()
        .map(|t| {
            let rec = out.record.map(|p| record_path(p, t, trials.len()));
            let vid = out.video.map(|p| record_path(p, t, trials.len()).with_extension("mp4"));
            let mut policy = make(t);
            let r = drive_to(t, rig, &mut policy, &Outputs { record: rec.as_deref(), overlay: out.overlay, video: vid.as_deref() });
            pb.inc(1);
            r
        })
        .collect::<Result<Vec<_>>>();
    pb.finish_and_clear();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn autonomy_is_the_papers_formula() {
        // Hand-computed: 3 failures in 120 s -> (120 - 18) / 120 = 0.85.
        assert!((autonomy(120.0, 3) - 0.85).abs() < 1e-12);
        assert_eq!(autonomy(60.0, 0), 1.0);
        assert!(autonomy(30.0, 10) < 0.0, "more intervention time than driving time is negative autonomy");
    }

    #[test]
    fn expert_never_fails_and_straight_fails_on_every_curvy_track() {
        let rig = Rig::new(crate::facts::WIDTH, crate::facts::HEIGHT);
        let ts = trials(2, &[false, true], &[Condition::Day], 30.0, 1);
        let mut straight = StraightPolicy { motor: STRAIGHT_MOTOR };
        for t in &ts {
            let mut expert = ExpertPolicy::new(5, t);
            let e = drive(t, rig, &mut expert, None).unwrap();
            assert_eq!(e.failures, 0, "trial {}: the expert failed", t.index);
            assert!(e.distance_m > 20.0, "trial {}: expert drove only {:.1} m", t.index, e.distance_m);
            assert!((e.time_s - 30.0).abs() < 1e-3);
            let s = drive(t, rig, &mut straight, None).unwrap();
            assert!(s.failures >= 2, "trial {}: straight ahead failed only {} times", t.index, s.failures);
            assert!(s.autonomy < e.autonomy);
        }
        let tot = totals("x", &[
            TrialResult { trial: 0, direction: "ccw", condition: Condition::Day, track_length_m: 1.0, time_s: 100.0, distance_m: 50.0, failures: 2, time_to_failure_s: None, distance_to_failure_m: None, autonomy: 0.0, mean_offset_m: 0.1 },
            TrialResult { trial: 1, direction: "cw", condition: Condition::Day, track_length_m: 1.0, time_s: 100.0, distance_m: 70.0, failures: 2, time_to_failure_s: None, distance_to_failure_m: None, autonomy: 0.0, mean_offset_m: 0.3 },
        ]);
        assert_eq!(tot.failures, 4);
        assert!((tot.time_to_failure_s.unwrap() - 50.0).abs() < 1e-12);
        assert!((tot.distance_to_failure_m.unwrap() - 30.0).abs() < 1e-12);
        assert!((tot.autonomy - (200.0 - 24.0) / 200.0).abs() < 1e-12);
        assert!((tot.mean_offset_m - 0.2).abs() < 1e-12);
    }
}
