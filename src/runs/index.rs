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
    /// The topic map's intervention topic, if it names one.
    pub intervention_topic: Option<String>,
    /// Decode problems of control/state messages (first few, with counts).
    pub warnings: Vec<String>,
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
            if topic == map.left.topic {
                left.push((m.log_time, at));
            } else if topic == map.right.topic {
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
fn segments_and_windows(frames: &[Frame], usable: &[bool], cfg: &DataConfig, report: &mut DropReport) -> (Vec<Segment>, Vec<u32>) {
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
            if seg.len() > cfg.min_segment_frames {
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
    let (back, ahead) = cfg.reach();
    let mut windows = Vec::new();
    for s in &segments {
        if s.len() > back + ahead {
            windows.extend((s.start + back..=s.end - ahead).map(|t| t as u32));
        }
    }
    report.usable_frames = segments.iter().map(Segment::len).sum();
    report.segments = segments.len();
    report.windows = windows.len();
    (segments, windows)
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
        let (segments, windows) = segments_and_windows(&frames, &usable, cfg, &mut report);
        let mut warnings = std::mem::take(&mut g.warnings);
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
            warnings,
            intervention_topic: map.intervention.as_ref().map(|i| i.topic.clone()),
        })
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
