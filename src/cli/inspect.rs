use std::io::Write;
use std::path::PathBuf;

use anyhow::{Result, bail};
use drive::runs::config::{DataConfig, load_data_config};
use drive::runs::dataset::find_runs;
use drive::runs::inspect::{FileReport, inspect};
use drive::topics::TopicMap;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// An MCAP file, a rosbag2 bag folder (metadata.yaml and its split files: one recording), or a folder searched for both.
    #[arg(value_name = "FILE_OR_DIR")]
    path: PathBuf,
    /// Topic map (TOML) naming the cameras and controls [default: configs/topics.toml, built in].
    #[arg(long, value_name = "TOML")]
    topics: Option<PathBuf>,
    /// Experiment config whose [data] table sets segment and window thresholds.
    #[arg(long, value_name = "TOML")]
    config: Option<PathBuf>,
    /// Print a JSON array of per-file reports.
    #[arg(long)]
    json: bool,
    /// Instead of the report, print a topic map proposed from what the recording holds (or
    /// all recordings of a folder: the ranges then cover every one of them) as commented
    /// TOML: `drive inspect bag --draft-topics > my.toml`, check it, then
    /// `drive train --data bag --topics my.toml`.
    #[arg(long, conflicts_with = "json")]
    draft_topics: bool,
}

pub fn execute(a: Args) -> Result<()> {
    if a.draft_topics {
        let recs = find_runs(&a.path)?;
        if recs.is_empty() {
            bail!("{}: no recordings to draft a topic map from", a.path.display());
        }
        print!("{}", drive::runs::draft::draft_topics(&a.path, &recs)?);
        return Ok(());
    }
    let map = match &a.topics {
        Some(p) => TopicMap::load(p)?,
        None => TopicMap::default(),
    };
    let cfg = match &a.config {
        Some(p) => load_data_config(p)?,
        None => DataConfig::default(),
    };
    let files = find_runs(&a.path)?;
    if files.is_empty() {
        bail!("{}: no .mcap files found", a.path.display());
    }
    let mut out = std::io::stdout().lock();
    let mut reports = Vec::new();
    let mut unreadable = 0;
    for f in &files {
        match inspect(f, &map, &cfg) {
            Ok(r) => {
                if !a.json {
                    print_report(&mut out, &r)?;
                }
                reports.push(serde_json::to_value(&r)?);
            }
            Err(e) => {
                unreadable += 1;
                if !a.json {
                    writeln!(out, "== {}\n  error: {e:#}\n", f.display())?;
                }
                reports.push(serde_json::json!({ "path": f.display().to_string(), "error": format!("{e:#}") }));
            }
        }
    }
    if a.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&reports)?)?;
    }
    if unreadable > 0 {
        bail!("{unreadable} of {} file(s) could not be read", files.len());
    }
    Ok(())
}

fn opt(v: Option<f64>, p: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.p$}"))
}

fn print_report(out: &mut impl Write, r: &FileReport) -> Result<()> {
    writeln!(out, "== {}", r.path)?;
    writeln!(
        out,
        "  {} bytes, profile '{}', written by '{}', {} messages on {} channels over {:.2} s{}",
        r.bytes,
        r.profile,
        r.library,
        r.messages,
        r.channels,
        r.duration_s,
        if r.complete { "" } else { " (INCOMPLETE)" }
    )?;
    if r.files.len() > 1 || r.files.first().is_some_and(|f| f.path != r.path) {
        writeln!(out, "  rosbag2 bag folder, one recording in {} file(s), in order:", r.files.len())?;
        for f in &r.files {
            let name = std::path::Path::new(&f.path).file_name().map_or(f.path.clone(), |n| n.to_string_lossy().to_string());
            writeln!(out, "    {name}: {} bytes, {} messages{}", f.bytes, f.messages, if f.complete { "" } else { " (INCOMPLETE)" })?;
        }
    }
    if !r.metadata.is_empty() {
        writeln!(out, "  metadata records: {}", r.metadata.join(", "))?;
    }
    print_topics(out, r)?;
    for c in &r.controls {
        writeln!(
            out,
            "  {} ({}): recorded {:.2}..{:.2}, scaled {:.3}..{:.3}",
            c.role, c.topic, c.raw_min, c.raw_max, c.scaled_min, c.scaled_max
        )?;
    }
    match &r.training {
        Ok(t) => print_training(out, t)?,
        Err(e) => writeln!(out, "  training: not usable: {e}")?,
    }
    for p in &r.problems {
        writeln!(out, "  problem: {p}")?;
    }
    writeln!(out)?;
    Ok(())
}

/// One line per channel: type, count, rate, largest gap, and what is known of its content.
fn print_topics(out: &mut impl Write, r: &FileReport) -> Result<()> {
    writeln!(out, "  {:<38} {:<40} {:>6} {:>8} {:>8}  notes", "topic", "type (encoding)", "count", "rate Hz", "max gap")?;
    for t in &r.topics {
        let mut notes = Vec::new();
        if let Some(i) = &t.image {
            match &i.error {
                None => notes.push(format!("{}x{} {} ({} bytes)", i.width, i.height, i.format, i.bytes)),
                Some(e) => notes.push(format!("image does not decode: {e}")),
            }
        }
        if let Some([lo, hi]) = t.range {
            notes.push(format!("range {lo:.2}..{hi:.2}"));
        }
        if let Some(u) = &t.unsupported {
            notes.push(format!("not decoded: {}", u.split(": ").last().unwrap_or(u)));
        }
        writeln!(
            out,
            "  {:<38} {:<40} {:>6} {:>8} {:>8}  {}",
            t.topic,
            format!("{} ({})", t.schema, t.encoding),
            t.count,
            opt(t.rate_hz, 1),
            opt(t.max_gap_s, 3),
            notes.join("; ")
        )?;
    }
    Ok(())
}

/// What training would get: frames, segments, windows, and why frames were dropped.
fn print_training(out: &mut impl Write, t: &drive::runs::inspect::TrainingReport) -> Result<()> {
    let d = &t.dropped;
    writeln!(
        out,
        "  training: {} stereo frames at {:.1} Hz, {} segment(s) {:?}, {} windows ({} with flips)",
        t.frames,
        1.0 / t.period_s,
        t.segments.len(),
        t.segments,
        t.windows,
        t.windows_with_flips
    )?;
    writeln!(out, "  windows: {}", t.windows_are)?;
    let drops = [
        ("no stereo partner", d.no_stereo_partner),
        ("no control yet", d.no_control_yet),
        ("bad control value", d.bad_control),
        ("not in a driving state", d.not_driving),
        ("not moving", d.not_moving),
        ("in segments too short", d.short_segment_frames),
        ("timestamps going backwards", d.backwards_timestamps),
        ("duplicate timestamps", d.duplicate_timestamps),
        ("time gaps", d.gaps),
    ];
    if d.windows_without_frames > 0 {
        writeln!(out, "  windows dropped: {} lacked a frame within half a frame period of one of their steps", d.windows_without_frames)?;
    }
    let listed: Vec<String> = drops.iter().filter(|(_, n)| *n > 0).map(|(w, n)| format!("{n} {w}")).collect();
    if !listed.is_empty() {
        writeln!(out, "  dropped frames: {}", listed.join(", "))?;
    }
    if let Some(i) = &t.interventions {
        writeln!(
            out,
            "  interventions: {} takeover(s), a person drove {} of {} frames ({:.1}%, {:.1} s)",
            i.takeovers,
            i.frames,
            i.of_frames,
            100.0 * i.frames as f64 / i.of_frames.max(1) as f64,
            i.seconds
        )?;
    }
    Ok(())
}
