//! `drive inspect`: what a recording holds and what drive can make of it.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use anyhow::Result;
use serde::Serialize;

use super::config::DataConfig;
use super::decode::{self, Decoder};
use super::index::{DropReport, RunIndex};
use super::mcap_read::{self, ChannelInfo};
use super::recording;
use crate::topics::TopicMap;

#[derive(Clone, Debug, Serialize)]
pub struct TopicReport {
    pub topic: String,
    pub schema: String,
    pub encoding: String,
    pub count: usize,
    pub rate_hz: Option<f64>,
    pub first_s: Option<f64>,
    pub last_s: Option<f64>,
    pub max_gap_s: Option<f64>,
    /// Why drive cannot decode this topic, if it cannot.
    pub unsupported: Option<String>,
    /// Image topics: size and format of the first frame.
    pub image: Option<ImageReport>,
    /// Number topics: range of the decoded `data` field.
    pub range: Option<[f64; 2]>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ImageReport {
    pub width: u32,
    pub height: u32,
    pub format: String,
    pub bytes: usize,
    pub error: Option<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ControlReport {
    pub role: String,
    pub topic: String,
    pub raw_min: f64,
    pub raw_max: f64,
    pub scaled_min: f64,
    pub scaled_max: f64,
}

/// One file of a recording (a bag folder has several).
#[derive(Clone, Debug, Serialize)]
pub struct PartReport {
    pub path: String,
    pub bytes: u64,
    pub messages: usize,
    pub complete: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct FileReport {
    /// The recording: an MCAP file or a rosbag2 bag folder.
    pub path: String,
    /// Its files in time order, each with its size and messages.
    pub files: Vec<PartReport>,
    pub bytes: u64,
    pub profile: String,
    pub library: String,
    pub complete: bool,
    pub messages: usize,
    pub duration_s: f64,
    pub channels: usize,
    pub topics: Vec<TopicReport>,
    pub metadata: Vec<String>,
    pub controls: Vec<ControlReport>,
    /// Segments and windows under the topic map and config, or why there are none.
    pub training: Result<TrainingReport, String>,
    pub problems: Vec<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct TrainingReport {
    pub frames: usize,
    pub period_s: f64,
    /// The windows at this camera rate, in words: frames `step_s` apart,
    /// which frames those are, and how far ahead the targets reach.
    pub windows_are: String,
    pub segments: Vec<[usize; 2]>,
    pub windows: usize,
    pub windows_with_flips: usize,
    pub dropped: DropReport,
    /// Where the topic map names an intervention signal: how much a person drove.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interventions: Option<crate::runs::index::Interventions>,
}

/// One topic's messages so far, merged over a bag's files.
#[derive(Default)]
struct TopicStats {
    count: usize,
    first: Option<u64>,
    last: Option<u64>,
    max_gap: u64,
    first_payload: Option<Vec<u8>>,
    range: Option<[f64; 2]>,
}

impl TopicStats {
    fn add(&mut self, log_time: u64, data: &[u8], decoder: Result<Decoder, String>) {
        self.count += 1;
        if let Some(l) = self.last {
            self.max_gap = self.max_gap.max(log_time.saturating_sub(l));
        }
        self.first = Some(self.first.map_or(log_time, |f| f.min(log_time)));
        self.last = Some(log_time);
        match decoder {
            // An image's bytes are never a scalar: this arm takes every image
            // message, and keeps only the first one's payload.
            #[allow(clippy::collapsible_match)]
            Ok(d) if d.is_image() => {
                if self.first_payload.is_none() {
                    self.first_payload = Some(data.to_vec());
                }
            }
            Ok(d) if d != Decoder::Json => {
                if let Ok(v) = decode::scalar(d, "data", data)
                    && v.is_finite()
                {
                    let r = self.range.get_or_insert([v, v]);
                    r[0] = r[0].min(v);
                    r[1] = r[1].max(v);
                }
            }
            _ => {}
        }
    }
}

/// What the statistics pass over a recording's files found.
struct Survey {
    stats: BTreeMap<String, TopicStats>,
    channels: BTreeMap<String, Arc<ChannelInfo>>,
    scans: Vec<mcap_read::Scan>,
    parts: Vec<PartReport>,
    problems: Vec<String>,
}

fn survey(path: &Path) -> Result<Survey> {
    let (files, file_warnings) = recording::files(path)?;
    let mut s = Survey { stats: BTreeMap::new(), channels: BTreeMap::new(), scans: Vec::new(), parts: Vec::new(), problems: file_warnings };
    let mut decoders: BTreeMap<String, Result<Decoder, String>> = BTreeMap::new();
    for file in &files {
        let mut messages = 0usize;
        let (stats, channels) = (&mut s.stats, &mut s.channels);
        let scanned = mcap_read::scan(file, |m| {
            messages += 1;
            let topic = &m.channel.topic;
            channels.entry(topic.clone()).or_insert_with(|| m.channel.clone());
            let d = decoders.entry(topic.clone()).or_insert_with(|| decode::decoder_for(m.channel)).clone();
            stats.entry(topic.clone()).or_default().add(m.log_time, m.data, d);
        });
        match scanned {
            Ok(scan) => {
                for ch in scan.channels.values() {
                    s.channels.entry(ch.topic.clone()).or_insert_with(|| ch.clone());
                }
                let name = if files.len() > 1 { format!("{}: ", file.display()) } else { String::new() };
                s.problems.extend(scan.problems.iter().map(|p| format!("{name}{p}")));
                s.parts.push(PartReport { path: file.display().to_string(), bytes: scan.file_len, messages, complete: scan.complete });
                s.scans.push(scan);
            }
            Err(e) if files.len() == 1 => return Err(e),
            Err(e) => s.problems.push(format!("{}: {e:#}; the bag's other files are read", file.display())),
        }
    }
    if s.scans.is_empty() {
        anyhow::bail!("{}: none of its {} file(s) could be read", path.display(), files.len());
    }
    Ok(s)
}

/// One report per channel, times relative to `t0` (the first message).
fn topic_reports(s: &mut Survey, t0: Option<u64>) -> Vec<TopicReport> {
    let secs = |t: u64| (t - t0.unwrap_or(0)) as f64 / 1e9;
    let mut topics = Vec::new();
    for (topic, ch) in &s.channels {
        let a = s.stats.remove(topic).unwrap_or_default();
        let dec = decode::decoder_for(ch);
        let image = match (&dec, &a.first_payload) {
            (Ok(d), Some(p)) if d.is_image() => Some(match decode::image(*d, p) {
                Ok((img, info)) => ImageReport { width: img.width(), height: img.height(), format: info.format, bytes: info.bytes, error: None },
                Err(e) => ImageReport { width: 0, height: 0, format: String::new(), bytes: p.len(), error: Some(format!("{e:#}")) },
            }),
            _ => None,
        };
        let span = match (a.first, a.last) {
            (Some(f), Some(l)) if l > f => Some((l - f) as f64 / 1e9),
            _ => None,
        };
        topics.push(TopicReport {
            topic: topic.clone(),
            schema: ch.schema_name().to_string(),
            encoding: ch.message_encoding.clone(),
            count: a.count,
            // Messages written in one burst (the span under 10 ms) have no meaningful rate.
            rate_hz: span.filter(|&s| a.count > 1 && s >= 0.01).map(|s| (a.count - 1) as f64 / s),
            first_s: a.first.map(secs),
            last_s: a.last.map(secs),
            max_gap_s: (a.count > 1).then(|| a.max_gap as f64 / 1e9),
            unsupported: dec.err(),
            image,
            range: a.range,
        });
    }
    topics
}

/// The steering and motor ranges seen, before and after the map's scaling
/// (plain `data` fields only: the statistics pass reads no other field).
fn control_reports(map: &TopicMap, topics: &[TopicReport]) -> Vec<ControlReport> {
    let mut controls = Vec::new();
    for (role, c) in [("steering", &map.steering), ("motor", &map.motor)] {
        if c.field != "data" {
            continue;
        }
        if let Some([lo, hi]) = topics.iter().find(|t| t.topic == c.topic).and_then(|t| t.range) {
            controls.push(ControlReport {
                role: role.into(),
                topic: c.topic.clone(),
                raw_min: lo,
                raw_max: hi,
                scaled_min: c.scale(lo),
                scaled_max: c.scale(hi),
            });
        }
    }
    controls
}

/// What training would get, by [`RunIndex::build`]; its warnings join `problems`.
fn training_report(path: &Path, map: &TopicMap, cfg: &DataConfig, problems: &mut Vec<String>) -> Result<TrainingReport, String> {
    let run = RunIndex::build(path, map, cfg).map_err(|e| format!("{e:#}"))?;
    for w in &run.warnings {
        if !problems.contains(w) {
            problems.push(w.clone());
        }
    }
    Ok(TrainingReport {
        frames: run.frames.len(),
        period_s: run.period_s,
        windows_are: {
            let timing = crate::checkpoint::Timing { step_s: cfg.step_s, camera_hz: 1.0 / run.period_s };
            format!(
                "{} input frames {}; targets 0 to {:.1} s ahead",
                crate::facts::FRAMES,
                timing.describe(),
                timing.horizon_s(crate::facts::STEPS)
            )
        },
        segments: run.segments.iter().map(|s| [s.start, s.end]).collect(),
        windows: run.windows.len(),
        windows_with_flips: run.windows.len() * if cfg.flip { 2 } else { 1 },
        dropped: run.report.clone(),
        interventions: run.interventions(),
    })
}

/// Two passes over the recording: one for the per-topic statistics, one by
/// [`RunIndex::build`] for what training would see. inspect is a diagnosis
/// command, so it keeps the index code unchanged rather than threading
/// report hooks through it. Topics are merged by name across the files of a
/// bag folder (each file declares its own channels).
pub fn inspect(path: &Path, map: &TopicMap, cfg: &DataConfig) -> Result<FileReport> {
    let mut s = survey(path)?;
    let t0 = s.stats.values().filter_map(|a| a.first).min();
    let t1 = s.stats.values().filter_map(|a| a.last).max();
    let topics = topic_reports(&mut s, t0);
    let controls = control_reports(map, &topics);
    let mut problems = std::mem::take(&mut s.problems);
    for t in &topics {
        if let Some(ImageReport { error: Some(e), .. }) = &t.image {
            problems.push(format!("topic {}: first image does not decode: {e}", t.topic));
        }
    }
    let training = training_report(path, map, cfg, &mut problems);
    let first = &s.scans[0];
    Ok(FileReport {
        path: path.display().to_string(),
        bytes: s.parts.iter().map(|p| p.bytes).sum(),
        files: s.parts,
        profile: first.profile.clone(),
        library: first.library.clone(),
        complete: s.scans.iter().all(|s| s.complete),
        messages: topics.iter().map(|t| t.count).sum(),
        duration_s: match (t0, t1) {
            (Some(a), Some(b)) => (b - a) as f64 / 1e9,
            _ => 0.0,
        },
        channels: topics.len(),
        topics,
        metadata: s.scans.iter().flat_map(|s| s.metadata.iter().map(|(n, _)| n.clone())).collect(),
        controls,
        training,
        problems,
    })
}
