//! One run, indexed: every left-camera frame with its stereo partner, the
//! controls at its time, and whether it may be part of a training window;
//! then the segments and windows of protocol.md, and a report of what was
//! dropped and why. Built from one pass over the file; pixels are not
//! decoded here (the loader does that on demand).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use serde::Serialize;

use super::config::DataConfig;
use super::decode::{self, Decoder};
use super::mcap_read::{self, Scan};
use super::recording::{self, FileLoc};
use crate::facts::{FRAMES, STEPS};
use crate::topics::TopicMap;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    pub t_ns: u64,
    pub left: FileLoc,
    pub right: FileLoc,
    /// Scaled to [0, 1] by the topic map.
    pub steering: f32,
    pub motor: f32,
    /// A person had taken over (the topic map's intervention signal; false without one).
    pub intervened: bool,
}

/// Why frames could not be used, in counts.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct DropReport {
    pub left_frames: usize,
    pub right_frames: usize,
    pub backwards_timestamps: usize,
    pub duplicate_timestamps: usize,
    pub no_stereo_partner: usize,
    pub no_control_yet: usize,
    pub bad_control: usize,
    pub not_driving: usize,
    pub not_moving: usize,
    pub gaps: usize,
    pub short_segment_frames: usize,
    /// Frames that could end a window but lack a frame within half a frame
    /// period of one of the window's 0.1 s steps (a dropped frame, a camera
    /// whose rate does not divide into 0.1 s steps evenly).
    pub windows_without_frames: usize,
    pub usable_frames: usize,
    pub segments: usize,
    pub windows: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Segment {
    /// First and last frame index, inclusive.
    pub start: usize,
    pub end: usize,
}

// A segment always holds its first and last frame: an `is_empty` would be dead code.
#[allow(clippy::len_without_is_empty)]
impl Segment {
    pub fn len(&self) -> usize {
        self.end + 1 - self.start
    }
}

pub struct RunIndex {
    /// The recording: an MCAP file or a rosbag2 bag folder.
    pub path: PathBuf,
    /// Its files in time order, and what one pass over each found.
    pub files: Vec<PathBuf>,
    pub scans: Vec<Scan>,
    /// All paired frames in time order (usable or not).
    pub frames: Vec<Frame>,
    pub segments: Vec<Segment>,
    /// Newest-frame index of every window.
    pub windows: Vec<u32>,
    pub report: DropReport,
    pub left_decoder: Decoder,
    pub right_decoder: Decoder,
    /// Median camera frame period.
    pub period_s: f64,
    /// The windows' step (`DataConfig::step_s`), and how far from a step's
    /// time its frame may lie: half the median frame period.
    pub step_ns: u64,
    pub tolerance_ns: u64,
    /// The controls as recorded (scaled to [0, 1]), at their own times:
    /// a window's targets are read from them at its steps' times.
    pub controls: Controls,
    /// The topic map's intervention topic, if it names one.
    pub intervention_topic: Option<String>,
    /// Decode problems of control/state messages (first few, with counts).
    pub warnings: Vec<String>,
}

/// Steering and motor as recorded, scaled by the topic map, times ascending.
#[derive(Clone, Debug, Default)]
pub struct Controls {
    pub steering: Vec<(u64, f32)>,
    pub motor: Vec<(u64, f32)>,
}

impl Controls {
    fn of(g: &Gathered, map: &TopicMap) -> Self {
        let scaled = |role: &str, c: &crate::topics::ControlTopic| -> Vec<(u64, f32)> {
            g.series.get(role).map_or_else(Vec::new, |s| s.points.iter().map(|&(t, v)| (t, c.scale(v) as f32)).collect())
        };
        Self { steering: scaled("steering", &map.steering), motor: scaled("motor", &map.motor) }
    }

    /// (steering, motor) in force at `t` (the last of each at or before
    /// it), clamped to [0, 1] as frames' are; `None` where either has no
    /// finite value yet.
    pub fn at(&self, t: u64) -> Option<[f32; 2]> {
        let last = |s: &[(u64, f32)]| {
            let i = s.partition_point(|p| p.0 <= t);
            i.checked_sub(1).map(|i| s[i].1).filter(|v| v.is_finite()).map(|v| v.clamp(0.0, 1.0))
        };
        Some([last(&self.steering)?, last(&self.motor)?])
    }
}

struct Series {
    /// Chosen once from the channel; an undecodable channel counts every message as an error.
    decoder: Result<Decoder, String>,
    field: String,
    points: Vec<(u64, f64)>,
    errors: usize,
    first_error: Option<String>,
}

impl Series {
    /// Last value at or before `t`, from index `*cursor` on (times ascending).
    fn at(&self, t: u64, cursor: &mut usize) -> Option<f64> {
        while *cursor + 1 < self.points.len() && self.points[*cursor + 1].0 <= t {
            *cursor += 1;
        }
        self.points.get(*cursor).filter(|p| p.0 <= t).map(|p| p.1)
    }
}

fn channel_decoder(path: &Path, scans: &[Scan], topic: &str, role: &str, want_image: bool) -> Result<Decoder> {
    let ch = scans.iter().flat_map(|s| s.channels.values()).find(|c| c.topic == topic);
    let Some(ch) = ch else {
        let mut topics: Vec<&str> = scans.iter().flat_map(|s| s.channels.values()).map(|c| c.topic.as_str()).collect();
        topics.sort();
        topics.dedup();
        bail!(
            "{}: no {role} topic '{topic}' (the recording has: {}); point the topic map at the right topic \
             (`drive inspect {} --draft-topics > my.toml` drafts one from the recording)",
            path.display(),
            if topics.is_empty() { "no channels".to_string() } else { topics.join(", ") },
            path.display()
        );
    };
    let d = decode::decoder_for(ch).map_err(|e| anyhow::anyhow!("{}: {role}: {e}", path.display()))?;
    if d.is_image() != want_image {
        bail!(
            "{}: {role} topic '{topic}' carries {}, not {}",
            path.display(),
            ch.schema_name(),
            if want_image { "images" } else { "numbers" }
        );
    }
    Ok(d)
}

/// What one pass over a recording's files collects: where each camera
/// message is, by log time, and the control and state series.
struct Gathered {
    left: Vec<(u64, FileLoc)>,
    right: Vec<(u64, FileLoc)>,
    series: HashMap<String, Series>,
    scans: Vec<Scan>,
    /// The files that could be read, in time order.
    files: Vec<PathBuf>,
    warnings: Vec<String>,
}

/// The control roles of a topic map, with their topics and fields.
fn control_roles(map: &TopicMap) -> Vec<(&'static str, &str, &str)> {
    [("steering", map.steering.topic.as_str(), map.steering.field.as_str()), ("motor", map.motor.topic.as_str(), map.motor.field.as_str())]
        .into_iter()
        .chain(map.state.as_ref().map(|s| ("state", s.topic.as_str(), "data")))
        .chain(map.intervention.as_ref().map(|i| ("intervention", i.topic.as_str(), i.field.as_str())))
        .collect()
}

/// One scan per file, dispatching messages as they come (channels are
/// declared before their messages).
fn gather(path: &Path, files: &[PathBuf], mut warnings: Vec<String>, map: &TopicMap) -> Result<Gathered> {
    let roles = control_roles(map);
    let mut g = Gathered { left: Vec::new(), right: Vec::new(), series: HashMap::new(), scans: Vec::new(), files: Vec::new(), warnings: Vec::new() };
    for file in files {
        let fi = g.scans.len() as u16;
        let (left, right, series) = (&mut g.left, &mut g.right, &mut g.series);
        let scanned = mcap_read::scan(file, |m| {
            let topic = m.channel.topic.as_str();
            let at = FileLoc { file: fi, loc: m.loc };
            // A mono car's one camera is both.
            if topic == map.left.topic {
                left.push((m.log_time, at));
            }
            if topic == map.right.topic {
                right.push((m.log_time, at));
            }
            for (role, t, field) in &roles {
                if topic == *t {
                    let s = series.entry(role.to_string()).or_insert_with(|| Series {
                        decoder: decode::decoder_for(m.channel),
                        field: field.to_string(),
                        points: Vec::new(),
                        errors: 0,
                        first_error: None,
                    });
                    s.push(m.log_time, m.data);
                }
            }
        });
        match scanned {
            Ok(scan) => {
                g.scans.push(scan);
                g.files.push(file.clone());
            }
            // A lone file that cannot be read is an error; one split file of a bag is a warning.
            Err(e) if files.len() == 1 => return Err(e),
            Err(e) => warnings.push(format!("{}: {e:#}; the bag's other files are read", file.display())),
        }
    }
    if g.scans.is_empty() {
        bail!("{}: none of its {} file(s) could be read: {}", path.display(), files.len(), warnings.join("; "));
    }
    for (role, s) in &mut g.series {
        if s.errors > 0 {
            warnings.push(format!("{role}: {} message(s) could not be decoded ({})", s.errors, s.first_error.as_deref().unwrap_or("")));
        }
        s.points.sort_by_key(|p| p.0);
    }
    g.warnings = warnings;
    Ok(g)
}

impl Series {
    fn push(&mut self, t: u64, data: &[u8]) {
        match self.decoder.clone().map_err(anyhow::Error::msg).and_then(|d| decode::scalar(d, &self.field, data)) {
            Ok(v) => self.points.push((t, v)),
            Err(e) => {
                self.errors += 1;
                self.first_error.get_or_insert_with(|| format!("{e:#}"));
            }
        }
    }
}

/// Sorts the camera timelines, counting backwards and duplicate left
/// timestamps, and returns the median left frame period.
fn order_cameras(g: &mut Gathered, report: &mut DropReport) -> u64 {
    report.left_frames = g.left.len();
    report.right_frames = g.right.len();
    report.backwards_timestamps = g.left.windows(2).filter(|w| w[1].0 < w[0].0).count();
    g.left.sort_by_key(|p| p.0);
    g.right.sort_by_key(|p| p.0);
    let before = g.left.len();
    g.left.dedup_by_key(|p| p.0);
    report.duplicate_timestamps = before - g.left.len();
    let mut dts: Vec<u64> = g.left.windows(2).map(|w| w[1].0 - w[0].0).collect();
    dts.sort_unstable();
    dts.get(dts.len() / 2).copied().unwrap_or(33_333_333).max(1)
}

/// Every left frame with its nearest right frame and the controls at its
/// time, and whether it may be trained on (the drop reasons counted).
fn pair_frames(g: &Gathered, map: &TopicMap, cfg: &DataConfig, period_ns: u64, report: &mut DropReport) -> (Vec<Frame>, Vec<bool>) {
    let max_pair = (period_ns as f64 * cfg.max_stereo_offset) as u64;
    let get = |role: &str| g.series.get(role);
    let (steer_s, motor_s, state_s, iv_s) = (get("steering"), get("motor"), get("state"), get("intervention"));
    let active: &[f64] = map.intervention.as_ref().map_or(&[], |i| i.active.as_slice());
    let mut iv_at = 0usize;
    let driving: Vec<f64> = map.state.as_ref().map(|s| s.driving.iter().map(|&v| v as f64).collect()).unwrap_or_default();
    let tol = cfg.control_tolerance;
    let min_motor = map.motor.moving_above.map_or(cfg.min_motor, |v| map.motor.scale(v));
    // Cursors into the time-sorted series: every lookup goes forward.
    let (mut steer_at, mut motor_at, mut state_at, mut right_at) = (0usize, 0usize, 0usize, 0usize);
    let right = &g.right;
    let mut frames = Vec::with_capacity(g.left.len());
    let mut usable = Vec::with_capacity(g.left.len());
    for &(t, loc) in &g.left {
        while right_at + 1 < right.len() && right[right_at + 1].0 <= t {
            right_at += 1;
        }
        let cand = [right_at, right_at + 1].into_iter().filter(|&j| j < right.len()).min_by_key(|&j| right[j].0.abs_diff(t));
        let Some(j) = cand.filter(|&j| right[j].0.abs_diff(t) <= max_pair) else {
            report.no_stereo_partner += 1;
            continue;
        };
        let st = steer_s.and_then(|s| s.at(t, &mut steer_at));
        let mo = motor_s.and_then(|s| s.at(t, &mut motor_at));
        let (Some(st), Some(mo)) = (st, mo) else {
            report.no_control_yet += 1;
            continue;
        };
        let (st, mo) = (map.steering.scale(st), map.motor.scale(mo));
        let in_range = |v: f64| v.is_finite() && v >= -tol && v <= 1.0 + tol;
        let mut ok = true;
        if !in_range(st) || !in_range(mo) {
            report.bad_control += 1;
            ok = false;
        } else if let Some(s) = state_s
            && !s.at(t, &mut state_at).is_some_and(|v| driving.contains(&v))
        {
            report.not_driving += 1;
            ok = false;
        }
        if ok && mo <= min_motor {
            report.not_moving += 1;
            ok = false;
        }
        frames.push(Frame {
            t_ns: t,
            left: loc,
            right: right[j].1,
            // Unusable frames keep finite placeholders; `usable` says they are not to be trained on.
            steering: if st.is_finite() { st.clamp(0.0, 1.0) as f32 } else { 0.5 },
            motor: if mo.is_finite() { mo.clamp(0.0, 1.0) as f32 } else { 0.0 },
            intervened: iv_s.and_then(|s| s.at(t, &mut iv_at)).is_some_and(|v| active.contains(&v)),
        });
        usable.push(ok);
    }
    (frames, usable)
}

/// Segments (runs of usable frames with no gap, longer than the minimum)
/// and the newest frame of every window that fits inside one.
fn segments_and_windows(frames: &[Frame], usable: &[bool], cfg: &DataConfig, period_ns: u64, report: &mut DropReport) -> (Vec<Segment>, Vec<u32>) {
    let max_gap = (cfg.max_gap_s * 1e9) as u64;
    let mut segments = Vec::new();
    let mut start: Option<usize> = None;
    for i in 0..=frames.len() {
        let gap = i > 0 && i < frames.len() && frames[i].t_ns - frames[i - 1].t_ns > max_gap;
        if gap {
            report.gaps += 1;
        }
        let keep = i < frames.len() && usable[i];
        if let Some(s) = start
            && (!keep || gap)
        {
            let seg = Segment { start: s, end: i - 1 };
            if seg.len() > cfg.min_segment_frames_at(period_ns) {
                segments.push(seg);
            } else {
                report.short_segment_frames += seg.len();
            }
            start = None;
        }
        if keep && start.is_none() {
            start = Some(i);
        }
    }
    let grid = Grid { step_ns: cfg.step_ns(), tolerance_ns: period_ns / 2 };
    let mut windows = Vec::new();
    for s in &segments {
        for end in s.start..=s.end {
            if grid.window(frames, s, end).is_some() {
                windows.push(end as u32);
            } else if frames[end].t_ns >= frames[s.start].t_ns + grid.back_ns().saturating_sub(grid.tolerance_ns)
                && frames[end].t_ns + grid.ahead_ns() <= frames[s.end].t_ns + grid.tolerance_ns
            {
                // The window's span fits in the segment, yet a step has no frame.
                report.windows_without_frames += 1;
            }
        }
    }
    report.usable_frames = segments.iter().map(Segment::len).sum();
    report.segments = segments.len();
    report.windows = windows.len();
    (segments, windows)
}

/// A window's frames: the inputs `FRAMES - 1 .. 0` steps before its
/// newest frame and the targets `0 .. STEPS - 1` steps after it, each the
/// frame nearest its step's time, within half a frame period, inside the
/// segment. At 30 Hz with a 0.1 s step these are every third frame, as
/// windows counted in frames were.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    /// Oldest first; the last is the window's newest frame.
    pub inputs: [u32; FRAMES],
    /// Step 0 (the newest frame) first.
    pub targets: [u32; STEPS],
}

/// The windows' time grid.
#[derive(Clone, Copy, Debug)]
struct Grid {
    step_ns: u64,
    tolerance_ns: u64,
}

impl Grid {
    fn back_ns(&self) -> u64 {
        (FRAMES as u64 - 1) * self.step_ns
    }

    fn ahead_ns(&self) -> u64 {
        (STEPS as u64 - 1) * self.step_ns
    }

    /// The frame of `seg` nearest `t` (the earlier of two equally near),
    /// if it lies within the tolerance.
    fn nearest(&self, frames: &[Frame], seg: &Segment, t: i128) -> Option<u32> {
        let span = &frames[seg.start..=seg.end];
        let i = span.partition_point(|f| (f.t_ns as i128) < t);
        let dist = |j: usize| (span[j].t_ns as i128 - t).unsigned_abs();
        let best = match (i.checked_sub(1), (i < span.len()).then_some(i)) {
            (Some(a), Some(b)) => if dist(b) < dist(a) { b } else { a },
            (Some(a), None) => a,
            (None, Some(b)) => b,
            (None, None) => return None,
        };
        (dist(best) <= self.tolerance_ns as u128).then_some((seg.start + best) as u32)
    }

    fn inputs(&self, frames: &[Frame], seg: &Segment, end: usize) -> Option<[u32; FRAMES]> {
        let t = frames[end].t_ns as i128;
        let mut inputs = [0; FRAMES];
        for (k, slot) in inputs.iter_mut().enumerate() {
            *slot = self.nearest(frames, seg, t - (FRAMES - 1 - k) as i128 * self.step_ns as i128)?;
        }
        Some(inputs)
    }

    fn window(&self, frames: &[Frame], seg: &Segment, end: usize) -> Option<Window> {
        let t = frames[end].t_ns as i128;
        let step = self.step_ns as i128;
        let mut w = Window { inputs: self.inputs(frames, seg, end)?, targets: [0; STEPS] };
        for (k, slot) in w.targets.iter_mut().enumerate() {
            *slot = self.nearest(frames, seg, t + k as i128 * step)?;
        }
        Some(w)
    }
}

/// A filter that drops more than this share of a recording's frames is
/// worth a warning: it may be dropping driving, not noise.
const HEAVY_DROP: f64 = 0.10;

/// One warning per filter that dropped more than [`HEAVY_DROP`] of the
/// frames, naming the rule, the count and what to change.
fn heavy_drops(r: &DropReport, map: &TopicMap, cfg: &DataConfig) -> Vec<String> {
    let total = r.left_frames.max(1);
    let moving = match map.motor.moving_above {
        Some(v) => format!("the topic map's [motor] moving_above = {v}"),
        None => format!("min_motor = {} on the 0..1 scale ({} in recorded units)", cfg.min_motor, map.motor.unscale(cfg.min_motor)),
    };
    let rules = [
        ("not moving", r.not_moving, format!("frames with {} at or below {moving} count as standing still; if the car was driving then, lower it", map.motor.topic)),
        ("not in a driving state", r.not_driving, "only frames whose [state] value is in `driving` train; check that list".to_string()),
        ("bad control value", r.bad_control, "controls outside the topic map's min..max; widen the range".to_string()),
        ("no stereo partner", r.no_stereo_partner, "no right frame within half a frame period of the left one".to_string()),
        ("in segments too short", r.short_segment_frames, format!("segments shorter than {:.1} s (min_segment_frames = {} at 30 Hz) are dropped", cfg.min_segment_frames as f64 / crate::facts::BUILTIN_HZ, cfg.min_segment_frames)),
    ];
    rules
        .into_iter()
        .filter(|(_, n, _)| *n as f64 > HEAVY_DROP * total as f64)
        .map(|(rule, n, why)| format!("the '{rule}' rule drops {n} of {total} frames ({:.0}%): {why}", 100.0 * n as f64 / total as f64))
        .collect()
}

impl RunIndex {
    /// Indexes a recording: one MCAP file, or a bag folder's files in
    /// order as one timeline (a segment runs on across a file boundary when
    /// the gap allows). In a bag folder a split file that is missing or
    /// cannot be read is a warning naming it, and the others still count.
    pub fn build(path: &Path, map: &TopicMap, cfg: &DataConfig) -> Result<Self> {
        let (files, file_warnings) = recording::files(path)?;
        let mut g = gather(path, &files, file_warnings, map)?;
        let left_decoder = channel_decoder(path, &g.scans, &map.left.topic, "left camera", true)?;
        let right_decoder = channel_decoder(path, &g.scans, &map.right.topic, "right camera", true)?;
        for (role, topic, _) in control_roles(map) {
            channel_decoder(path, &g.scans, topic, role, false)?;
        }
        let mut report = DropReport::default();
        let period_ns = order_cameras(&mut g, &mut report);
        let (frames, usable) = pair_frames(&g, map, cfg, period_ns, &mut report);
        let (segments, windows) = segments_and_windows(&frames, &usable, cfg, period_ns, &mut report);
        let controls = Controls::of(&g, map);
        let mut warnings = std::mem::take(&mut g.warnings);
        warnings.extend(heavy_drops(&report, map, cfg));
        for scan in &g.scans {
            let name = if g.scans.len() > 1 { format!("{}: ", scan.path.display()) } else { String::new() };
            for p in &scan.problems {
                warnings.push(format!("{name}{p}"));
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            files: g.files,
            scans: g.scans,
            frames,
            segments,
            windows,
            report,
            left_decoder,
            right_decoder,
            period_s: period_ns as f64 / 1e9,
            step_ns: cfg.step_ns(),
            tolerance_ns: period_ns / 2,
            warnings,
            controls,
            intervention_topic: map.intervention.as_ref().map(|i| i.topic.clone()),
        })
    }

    /// The frames of the window whose newest frame is `end` (one of
    /// [`RunIndex::windows`]); `None` for a frame that ends no window.
    pub fn window(&self, end: u32) -> Option<Window> {
        let e = end as usize;
        let si = self.segments.partition_point(|s| s.end < e);
        let seg = self.segments.get(si).filter(|s| s.start <= e)?;
        Grid { step_ns: self.step_ns, tolerance_ns: self.tolerance_ns }.window(&self.frames, seg, e)
    }

    /// A window's targets, (steering, motor) per step: the commands in
    /// force at each step's time (the newest frame's time plus k steps),
    /// read from the control topics, so that a camera whose frames fall
    /// between the steps still learns the commands 0.1 s apart. At 30 Hz
    /// the steps fall on frames and these are the target frames' commands.
    pub fn targets_of(&self, w: &Window) -> [[f32; 2]; STEPS] {
        let t0 = self.frames[w.inputs[FRAMES - 1] as usize].t_ns;
        std::array::from_fn(|k| {
            let f = &self.frames[w.targets[k] as usize];
            self.controls.at(t0 + k as u64 * self.step_ns).unwrap_or([f.steering, f.motor])
        })
    }

    /// The input frames of a window ending at frame `end`, picked among
    /// frames `first..=end` whether or not training could use them: what
    /// `drive predict` answers a frame from.
    pub fn inputs_among(&self, first: usize, end: usize) -> Option<[u32; FRAMES]> {
        Grid { step_ns: self.step_ns, tolerance_ns: self.tolerance_ns }.inputs(&self.frames, &Segment { start: first, end }, end)
    }

    /// Recorded frames in one window step, rounded (3 at 30 Hz): how far
    /// apart windows must start to share no frame, and the phases of a
    /// recording's frames at the windows' rate.
    pub fn frames_per_step(&self) -> usize {
        ((self.step_ns as f64 / (self.period_s * 1e9)).round() as usize).max(1)
    }

    /// Frames a window reaches back and ahead of its newest frame, at this
    /// recording's rate (15 and 33 at 30 Hz).
    pub fn reach(&self) -> (usize, usize) {
        let k = self.frames_per_step();
        ((FRAMES - 1) * k, (STEPS - 1) * k)
    }

    /// How much of the recording a person drove, where the topic map names
    /// an intervention signal: takeovers (frames where it turns on), and
    /// intervened frames among the frames in a driving state.
    pub fn interventions(&self) -> Option<Interventions> {
        self.intervention_topic.as_ref()?;
        let takeovers = self.frames.windows(2).filter(|w| w[1].intervened && !w[0].intervened).count()
            + usize::from(self.frames.first().is_some_and(|f| f.intervened));
        let frames = self.frames.iter().filter(|f| f.intervened).count();
        Some(Interventions { takeovers, frames, seconds: frames as f64 * self.period_s, of_frames: self.frames.len() })
    }

    /// Whether a window ending at frame `end` lies in an intervention or
    /// within `span_s` after one: the person's correction and its end (the
    /// frames before a takeover carry the commands that erred, so they are
    /// not weighted up).
    pub fn near_intervention(&self, end: usize, span_s: f64) -> bool {
        let Some(f) = self.frames.get(end) else { return false };
        let from = f.t_ns.saturating_sub((span_s * 1e9) as u64);
        self.frames[..=end].iter().rev().take_while(|g| g.t_ns >= from).any(|g| g.intervened)
    }
}

/// Interventions in one recording ([`RunIndex::interventions`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Interventions {
    pub takeovers: usize,
    /// Frames a person drove, and their time.
    pub frames: usize,
    pub seconds: f64,
    /// All paired frames of the recording.
    pub of_frames: usize,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runs::mcap_read::MsgLoc;

    /// `n` usable frames stamped `period_ns` apart, less the frames in `missing`.
    fn frames(n: usize, period_ns: u64, missing: &[usize]) -> (Vec<Frame>, Vec<bool>) {
        let loc = FileLoc { file: 0, loc: MsgLoc::File { offset: 0, len: 0 } };
        let f: Vec<Frame> = (0..n)
            .filter(|i| !missing.contains(i))
            .map(|i| Frame { t_ns: 1_000_000_000 + i as u64 * period_ns, left: loc, right: loc, steering: 0.5, motor: 0.8, intervened: false })
            .collect();
        let usable = vec![true; f.len()];
        (f, usable)
    }

    fn index_of(f: Vec<Frame>, usable: &[bool], period_ns: u64) -> (Vec<Segment>, Vec<u32>, DropReport, Grid) {
        let cfg = DataConfig { min_segment_frames: 10, ..DataConfig::default() };
        let mut report = DropReport::default();
        let (segs, wins) = segments_and_windows(&f, usable, &cfg, period_ns, &mut report);
        (segs, wins, report, Grid { step_ns: cfg.step_ns(), tolerance_ns: period_ns / 2 })
    }

    #[test]
    fn at_30_hz_a_window_is_every_third_frame() {
        // Stamps as the synthesizer writes them: k * 1e9 / 30, rounded down.
        let loc = FileLoc { file: 0, loc: MsgLoc::File { offset: 0, len: 0 } };
        let f: Vec<Frame> =
            (0..300u64).map(|k| Frame { t_ns: k * 1_000_000_000 / 30, left: loc, right: loc, steering: 0.5, motor: 0.8, intervened: false }).collect();
        let usable = vec![true; f.len()];
        let (segs, wins, report, grid) = index_of(f.clone(), &usable, 33_333_333);
        assert_eq!(wins, (15..=299 - 33).collect::<Vec<u32>>(), "the windows counted in frames");
        assert_eq!(report.windows_without_frames, 0);
        for &e in &wins {
            let w = grid.window(&f, &segs[0], e as usize).unwrap();
            assert_eq!(w.inputs, std::array::from_fn(|k| e - 15 + 3 * k as u32));
            assert_eq!(w.targets, std::array::from_fn(|k| e + 3 * k as u32));
        }
    }

    #[test]
    fn at_25_and_60_hz_each_step_takes_the_frame_nearest_its_time() {
        for (hz, period) in [(25, 40_000_000u64), (60, 16_666_667), (15, 66_666_667), (10, 100_000_000)] {
            let (f, usable) = frames(40 * hz, period, &[]);
            let (segs, wins, report, grid) = index_of(f.clone(), &usable, period);
            assert!(!wins.is_empty() && report.windows_without_frames == 0, "{hz} Hz: {report:?}");
            for &e in &wins {
                let w = grid.window(&f, &segs[0], e as usize).unwrap();
                let t0 = f[e as usize].t_ns as i64;
                for (k, &i) in w.inputs.iter().enumerate() {
                    let want = t0 - (5 - k as i64) * 100_000_000;
                    assert!((f[i as usize].t_ns as i64 - want).abs() <= period as i64 / 2, "{hz} Hz, window {e}, input {k}");
                }
                for (k, &i) in w.targets.iter().enumerate() {
                    let want = t0 + k as i64 * 100_000_000;
                    assert!((f[i as usize].t_ns as i64 - want).abs() <= period as i64 / 2, "{hz} Hz, window {e}, target {k}");
                }
                // The window spans 1.6 s whatever the rate.
                let span = f[w.targets[11] as usize].t_ns - f[w.inputs[0] as usize].t_ns;
                assert!(span.abs_diff(1_600_000_000) <= period, "{hz} Hz: span {span} ns");
            }
        }
    }

    #[test]
    fn a_dropped_frame_drops_the_windows_that_need_it_and_counts_them() {
        // 30 Hz with frame 150 missing: windows whose steps land on it have no frame within 16.7 ms.
        let (f, usable) = frames(300, 33_333_333, &[150]);
        let (_, wins, report, _) = index_of(f, &usable, 33_333_333);
        assert!(report.windows_without_frames > 0);
        assert_eq!(wins.len() + report.windows_without_frames, 300 - 1 - 15 - 33, "every frame whose span fits is a window or counted");
    }
}
