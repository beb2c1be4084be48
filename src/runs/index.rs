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
            "{}: no {role} topic '{topic}' (the recording has: {}); point the topic map at the right topic",
            path.display(),
            if topics.is_empty() { "no channels".to_string() } else { topics.join(", ") }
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

impl RunIndex {
    /// Indexes a recording: one MCAP file, or a bag folder's files in
    /// order as one timeline (a segment runs on across a file boundary when
    /// the gap allows). In a bag folder a split file that is missing or
    /// cannot be read is a warning naming it, and the others still count.
    pub fn build(path: &Path, map: &TopicMap, cfg: &DataConfig) -> Result<Self> {
        let (files, mut file_warnings) = recording::files(path)?;
        // Channels are declared before their messages, so the scans dispatch as they go.
        let mut left: Vec<(u64, FileLoc)> = Vec::new();
        let mut right: Vec<(u64, FileLoc)> = Vec::new();
        let mut series: HashMap<String, Series> = HashMap::new();
        let roles: Vec<(&str, &str)> = [
            ("steering", map.steering.topic.as_str()),
            ("motor", map.motor.topic.as_str()),
        ]
        .into_iter()
        .chain(map.state.as_ref().map(|s| ("state", s.topic.as_str())))
        .collect();
        let fields: HashMap<&str, &str> =
            [("steering", map.steering.field.as_str()), ("motor", map.motor.field.as_str()), ("state", "data")].into();
        let mut scans = Vec::new();
        let mut kept_files = Vec::new();
        for file in &files {
            let fi = scans.len() as u16;
            let scanned = mcap_read::scan(file, |m| {
                let topic = m.channel.topic.as_str();
                let at = FileLoc { file: fi, loc: m.loc };
                if topic == map.left.topic {
                    left.push((m.log_time, at));
                } else if topic == map.right.topic {
                    right.push((m.log_time, at));
                }
                for (role, t) in &roles {
                    if topic == *t {
                        let s = series.entry(role.to_string()).or_insert_with(|| Series {
                            decoder: decode::decoder_for(m.channel),
                            field: fields[role].to_string(),
                            points: Vec::new(),
                            errors: 0,
                            first_error: None,
                        });
                        match s.decoder.clone().map_err(anyhow::Error::msg).and_then(|d| decode::scalar(d, &s.field, m.data)) {
                            Ok(v) => s.points.push((m.log_time, v)),
                            Err(e) => {
                                s.errors += 1;
                                s.first_error.get_or_insert_with(|| format!("{e:#}"));
                            }
                        }
                    }
                }
            });
            match scanned {
                Ok(scan) => {
                    scans.push(scan);
                    kept_files.push(file.clone());
                }
                // A lone file that cannot be read is an error; one split file of a bag is a warning.
                Err(e) if files.len() == 1 => return Err(e),
                Err(e) => file_warnings.push(format!("{}: {e:#}; the bag's other files are read", file.display())),
            }
        }
        if scans.is_empty() {
            bail!("{}: none of its {} file(s) could be read: {}", path.display(), files.len(), file_warnings.join("; "));
        }
        let left_decoder = channel_decoder(path, &scans, &map.left.topic, "left camera", true)?;
        let right_decoder = channel_decoder(path, &scans, &map.right.topic, "right camera", true)?;
        for (role, topic) in &roles {
            channel_decoder(path, &scans, topic, role, false)?;
        }
        let mut warnings = file_warnings;
        for (role, s) in &mut series {
            if s.errors > 0 {
                warnings.push(format!(
                    "{role}: {} message(s) could not be decoded ({})",
                    s.errors,
                    s.first_error.as_deref().unwrap_or("")
                ));
            }
            s.points.sort_by_key(|p| p.0);
        }
        let mut report = DropReport { left_frames: left.len(), right_frames: right.len(), ..DropReport::default() };
        report.backwards_timestamps = left.windows(2).filter(|w| w[1].0 < w[0].0).count();
        left.sort_by_key(|p| p.0);
        right.sort_by_key(|p| p.0);
        let before = left.len();
        left.dedup_by_key(|p| p.0);
        report.duplicate_timestamps = before - left.len();

        let mut dts: Vec<u64> = left.windows(2).map(|w| w[1].0 - w[0].0).collect();
        dts.sort_unstable();
        let period_ns = dts.get(dts.len() / 2).copied().unwrap_or(33_333_333).max(1);
        let max_pair = (period_ns as f64 * cfg.max_stereo_offset) as u64;
        let max_gap = (cfg.max_gap_s * 1e9) as u64;

        let get = |role: &str| series.get(role);
        let (steer_s, motor_s, state_s) = (get("steering"), get("motor"), get("state"));
        let driving: Vec<f64> = map.state.as_ref().map(|s| s.driving.iter().map(|&v| v as f64).collect()).unwrap_or_default();
        let tol = cfg.control_tolerance;
        let min_motor = map.motor.moving_above.map_or(cfg.min_motor, |v| map.motor.scale(v));
        let (mut cs, mut cm, mut cst, mut rj) = (0usize, 0usize, 0usize, 0usize);

        let mut frames = Vec::with_capacity(left.len());
        let mut usable = Vec::with_capacity(left.len());
        for &(t, loc) in &left {
            // Nearest right frame in time.
            while rj + 1 < right.len() && right[rj + 1].0 <= t {
                rj += 1;
            }
            let cand = [rj, rj + 1].into_iter().filter(|&j| j < right.len()).min_by_key(|&j| right[j].0.abs_diff(t));
            let Some(j) = cand.filter(|&j| right[j].0.abs_diff(t) <= max_pair) else {
                report.no_stereo_partner += 1;
                continue;
            };
            let st = steer_s.and_then(|s| s.at(t, &mut cs));
            let mo = motor_s.and_then(|s| s.at(t, &mut cm));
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
            } else if let Some(s) = state_s {
                if !s.at(t, &mut cst).is_some_and(|v| driving.contains(&v)) {
                    report.not_driving += 1;
                    ok = false;
                }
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
            });
            usable.push(ok);
        }

        // Segments: runs of usable frames with no gap, longer than the minimum.
        let mut segments = Vec::new();
        let mut start: Option<usize> = None;
        for i in 0..=frames.len() {
            let gap = i > 0 && i < frames.len() && frames[i].t_ns - frames[i - 1].t_ns > max_gap;
            if gap {
                report.gaps += 1;
            }
            let keep = i < frames.len() && usable[i];
            if let Some(s) = start {
                if !keep || gap {
                    let seg = Segment { start: s, end: i - 1 };
                    if seg.len() > cfg.min_segment_frames {
                        segments.push(seg);
                    } else {
                        report.short_segment_frames += seg.len();
                    }
                    start = None;
                }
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
        for scan in &scans {
            let name = if scans.len() > 1 { format!("{}: ", scan.path.display()) } else { String::new() };
            for p in &scan.problems {
                warnings.push(format!("{name}{p}"));
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            files: kept_files,
            scans,
            frames,
            segments,
            windows,
            report,
            left_decoder,
            right_decoder,
            period_s: period_ns as f64 / 1e9,
            warnings,
        })
    }
}
