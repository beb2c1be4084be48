//! `drive replay`: a recording's ROS 2 topics published into DDS at their
//! recorded timing, as `ros2 bag play` does, so that `drive pilot` (or any
//! node) can be tried on a bench with no car. Payloads go out byte for
//! byte as recorded (CDR); header stamps are the recorded ones.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use ros2_client::Publisher;

use super::msgs::RawCdr;
use super::{Graph, command_qos, topic};
use crate::runs::{mcap_read, recording};

pub struct Options {
    pub graph: Graph,
    /// Playback speed: 2 plays twice as fast.
    pub rate: f64,
    pub repeat: bool,
    /// Only these topics (empty: all that are ROS 2 CDR).
    pub only: Vec<String>,
    /// Seconds to wait after the first publisher appears, for discovery
    /// (DDS matches peers in a few hundred ms; messages before that are lost).
    pub delay: f64,
    pub progress: bool,
}

#[derive(Debug, Default)]
pub struct Report {
    pub messages: usize,
    pub passes: usize,
    /// Topics not published, with why.
    pub skipped: Vec<String>,
}

/// Publishes `path` (an MCAP file or a bag folder) until it ends (or, with
/// `repeat`, until `stop`).
pub fn run(path: &Path, o: &Options, stop: &AtomicBool) -> Result<Report> {
    if !(o.rate.is_finite() && o.rate > 0.0) {
        bail!("--rate must be a positive number, got {}", o.rate);
    }
    if !(o.delay.is_finite() && o.delay >= 0.0) {
        bail!("--delay must be a number of seconds, got {}", o.delay);
    }
    let (files, warnings) = recording::files(path)?;
    for w in &warnings {
        eprintln!("drive replay: warning: {w}");
    }
    let mut node = o.graph.node("drive_replay")?;
    let mut publishers: HashMap<String, Option<Publisher<RawCdr>>> = HashMap::new();
    let mut report = Report::default();
    if o.progress {
        eprintln!("drive replay: {} on domain {} at {}x{}", path.display(), o.graph.domain, o.rate, if o.repeat { ", looping" } else { "" });
    }
    let mut waited = false;
    loop {
        let (mut first, mut start) = (None::<u64>, Instant::now());
        for file in &files {
            let mut failed: Option<anyhow::Error> = None;
            mcap_read::scan(file, |m| {
                if failed.is_some() || stop.load(Ordering::SeqCst) {
                    return;
                }
                let ch = m.channel;
                if !o.only.is_empty() && !o.only.contains(&ch.topic) {
                    return;
                }
                let p = publishers.entry(ch.topic.clone()).or_insert_with(|| match publisher_for(&mut node, ch) {
                    Ok(p) => Some(p),
                    Err(why) => {
                        report.skipped.push(format!("{}: {why:#}", ch.topic));
                        None
                    }
                });
                let Some(p) = p else { return };
                if !waited {
                    waited = true;
                    std::thread::sleep(Duration::from_secs_f64(o.delay));
                    start = Instant::now();
                }
                let t0 = *first.get_or_insert(m.log_time);
                let due = start + Duration::from_secs_f64(m.log_time.saturating_sub(t0) as f64 / 1e9 / o.rate);
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
                // The CDR body after its encapsulation header (checked little-endian when the channel was opened).
                if m.data.len() < 4 || m.data[..2] != [0, 1] {
                    failed = Some(anyhow::anyhow!("{}: a message at {} ns is not little-endian CDR", ch.topic, m.log_time));
                    return;
                }
                if let Err(e) = p.publish(RawCdr(m.data[4..].to_vec())) {
                    eprintln!("drive replay: {}: publishing failed: {e:?}", ch.topic);
                }
                report.messages += 1;
            })?;
            if let Some(e) = failed {
                return Err(e);
            }
        }
        report.passes += 1;
        if !o.repeat || stop.load(Ordering::SeqCst) {
            break;
        }
    }
    Ok(report)
}

/// A publisher for a channel drive can send as recorded: ROS 2 messages in CDR.
fn publisher_for(node: &mut ros2_client::Node, ch: &mcap_read::ChannelInfo) -> Result<Publisher<RawCdr>> {
    let schema_enc = ch.schema.as_ref().map_or("", |s| s.encoding.as_str());
    if ch.message_encoding != "cdr" || !schema_enc.starts_with("ros2") {
        bail!("encoded as {} ({}), not ROS 2 CDR: only ROS 2 messages go onto a ROS 2 graph", ch.message_encoding, if schema_enc.is_empty() { "no schema" } else { schema_enc });
    }
    let t = topic(node, &ch.topic, ch.schema_name(), &command_qos())?;
    node.create_publisher(&t, None).map_err(|e| anyhow::anyhow!("publisher on {}: {e:?}", ch.topic))
}
