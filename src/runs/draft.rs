//! `drive inspect RECORDING --draft-topics`: a topic map proposed from what
//! a recording holds, as commented TOML for the user to check. Cameras are
//! paired by name (left/right, compressed before raw, rectified before
//! not), controls come from AckermannDriveStamped or from numeric topics
//! and JSON fields with steering- and speed-like names, ranges from what
//! the recording shows. Every choice says why, and what else was there.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

use super::decode::{self, Decoder};
use super::{mcap_read, recording};

/// What the scan learns about one topic.
#[derive(Default)]
struct Seen {
    schema: String,
    decoder: Option<Decoder>,
    count: usize,
    /// Numeric fields (`data`, `drive.speed`, JSON paths) and their ranges.
    fields: BTreeMap<String, [f64; 2]>,
    /// The values of the non-JSON numeric fields by recording and log
    /// time: whether the car stood still is read from a wheel speed and the
    /// motor together, within each recording.
    series: BTreeMap<String, Vec<Point>>,
}

/// One value of a numeric field: (recording, log time, value).
type Point = (usize, u64, f64);

fn widen(r: &mut [f64; 2], v: f64) {
    r[0] = r[0].min(v);
    r[1] = r[1].max(v);
}

/// Numeric leaves of a JSON value, as dotted paths (arrays are skipped).
fn json_leaves(v: &serde_json::Value, prefix: &str, out: &mut Vec<(String, f64)>) {
    match v {
        serde_json::Value::Number(n) => {
            if let Some(x) = n.as_f64() {
                out.push((prefix.to_string(), x));
            }
        }
        serde_json::Value::Object(m) => {
            for (k, v) in m {
                let p = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                json_leaves(v, &p, out);
            }
        }
        _ => {}
    }
}

/// What every recording of `paths` holds, merged by topic (a map drafted
/// from all of a car's runs covers the ranges all of them show).
fn scan(paths: &[PathBuf]) -> Result<BTreeMap<String, Seen>> {
    let mut seen: BTreeMap<String, Seen> = BTreeMap::new();
    for (rec, path) in paths.iter().enumerate() {
        scan_one(path, rec, &mut seen)?;
    }
    Ok(seen)
}

fn scan_one(path: &Path, rec: usize, seen: &mut BTreeMap<String, Seen>) -> Result<()> {
    let (files, _) = recording::files(path)?;
    for f in &files {
        mcap_read::scan(f, |m| {
            let s = seen.entry(m.channel.topic.clone()).or_default();
            if s.count == 0 {
                s.schema = m.channel.schema_name().to_string();
                s.decoder = decode::decoder_for(m.channel).ok();
            }
            s.count += 1;
            match s.decoder {
                Some(Decoder::Ackermann) => {
                    for field in ["drive.steering_angle", "drive.speed"] {
                        if let Ok(v) = decode::scalar(Decoder::Ackermann, field, m.data) {
                            widen(s.fields.entry(field.into()).or_insert([v, v]), v);
                            s.series.entry(field.into()).or_default().push((rec, m.log_time, v));
                        }
                    }
                }
                Some(d @ (Decoder::Float32 | Decoder::Float64 | Decoder::UInt8 | Decoder::Int32)) => {
                    if let Ok(v) = decode::scalar(d, "data", m.data)
                        && v.is_finite()
                    {
                        widen(s.fields.entry("data".into()).or_insert([v, v]), v);
                        s.series.entry("data".into()).or_default().push((rec, m.log_time, v));
                    }
                }
                // JSON: the first 500 messages are enough to see the fields and their ranges.
                Some(Decoder::Json) if s.count <= 500 => {
                    if let Ok(v) = serde_json::from_slice::<serde_json::Value>(m.data) {
                        let mut leaves = Vec::new();
                        json_leaves(&v, "", &mut leaves);
                        for (p, x) in leaves {
                            widen(s.fields.entry(p).or_insert([x, x]), x);
                        }
                    }
                }
                _ => {}
            }
        })?;
    }
    Ok(())
}

/// `topic` with its left/right word swapped for the other side, if it has one.
fn partner(topic: &str) -> Option<String> {
    let lower = topic.to_ascii_lowercase();
    for (a, b) in [("left", "right"), ("/l/", "/r/"), ("_l/", "_r/"), ("cam0", "cam1"), ("camera0", "camera1")] {
        if let Some(i) = lower.find(a) {
            let mut t = topic.to_string();
            t.replace_range(i..i + a.len(), b);
            return Some(t);
        }
    }
    None
}

/// Preference among camera pairs: more frames, then compressed, then rectified.
fn camera_rank(topic: &str, count: usize) -> (usize, bool, bool) {
    (count, topic.contains("compressed"), topic.contains("rect"))
}

fn matches_any(name: &str, words: &[&str]) -> bool {
    let n = name.to_ascii_lowercase();
    words.iter().any(|w| n.contains(w))
}

const STEERING: &[&str] = &["steer", "angle"];
const SPEED: &[&str] = &["speed", "throttle", "motor", "velocity", "vel"];
const STATE: &[&str] = &["mode", "state", "autonom", "enable"];

/// A control: topic, field and observed range.
struct Control {
    topic: String,
    field: String,
    range: [f64; 2],
    why: String,
}

fn pick_control(seen: &BTreeMap<String, Seen>, words: &[&str], ackermann_field: &str) -> (Option<Control>, Vec<String>) {
    let mut cands: Vec<(usize, Control)> = Vec::new();
    for (topic, s) in seen {
        for (field, range) in &s.fields {
            let (score, why) = if s.decoder == Some(Decoder::Ackermann) {
                if field != ackermann_field {
                    continue;
                }
                (3, format!("{} of the AckermannDriveStamped on {topic}", field))
            } else if matches_any(field, words) || (field == "data" && matches_any(topic, words)) {
                let what = if field == "data" { format!("{} on {topic}", s.schema) } else { format!("JSON field {field} on {topic}") };
                (if field == "data" { 2 } else { 1 }, format!("{what}, named like it"))
            } else {
                continue;
            };
            cands.push((score * 1_000_000 + s.count.min(999_999), Control { topic: topic.clone(), field: field.clone(), range: *range, why }));
        }
    }
    cands.sort_by_key(|c| std::cmp::Reverse(c.0));
    let others = cands.iter().skip(1).map(|(_, c)| format!("{} {}", c.topic, c.field)).collect();
    (cands.into_iter().next().map(|c| c.1), others)
}

/// The left/right image pairs found by topic name, the best first, with
/// their frame counts; without a pair, the one best image topic as both
/// (a mono car: its camera feeds both of the net's inputs).
fn camera_pairs<'a>(path: &Path, seen: &'a BTreeMap<String, Seen>) -> Result<Vec<(&'a String, String, usize)>> {
    let images: Vec<(&String, &Seen)> = seen.iter().filter(|(_, s)| s.decoder.is_some_and(Decoder::is_image)).collect();
    let mut pairs: Vec<(&String, String, usize)> = images
        .iter()
        .filter_map(|(t, s)| {
            let other = partner(t)?;
            let o = seen.get(&other).filter(|o| o.decoder.is_some_and(Decoder::is_image))?;
            Some((*t, other, s.count.min(o.count)))
        })
        .collect();
    pairs.sort_by_key(|p| std::cmp::Reverse(camera_rank(p.0, p.2)));
    if pairs.is_empty()
        && let Some((t, s)) = images.iter().max_by_key(|(t, s)| camera_rank(t, s.count))
    {
        return Ok(vec![(*t, (*t).clone(), s.count)]);
    }
    if pairs.is_empty() {
        let names: Vec<&str> = images.iter().map(|(t, _)| t.as_str()).collect();
        bail!(
            "{}: no left/right pair of image topics to draft a topic map from (image topics: {})",
            path.display(),
            if names.is_empty() { "none".to_string() } else { names.join(", ") }
        );
    }
    Ok(pairs)
}

fn round4(v: f64) -> f64 {
    (v * 1e4).round() / 1e4
}

/// Below this share of the largest recorded magnitude a speed counts as
/// "near zero": evidence that the car stood still in the recording.
const NEAR_ZERO: f64 = 0.05;

/// What a wheel-speed topic says of the motor: the motor's values while
/// the wheels stood (wheel speed near zero) and while they turned.
#[derive(Clone, Debug, PartialEq)]
struct WheelEvidence {
    topic: String,
    /// Wheel samples near zero, and the median motor value at those times
    /// (a start from rest has the motor up for a sample or two before the
    /// wheels turn: the median is the value the car stands at).
    standing: usize,
    stood: f64,
    /// The smallest motor value while the wheels turned.
    driving_min: f64,
}

/// Reads the motor's value at every wheel-speed sample (the last motor
/// message of the same recording before it) and sorts them into standing
/// and driving.
fn wheel_evidence(topic: &str, wheel: &[Point], motor: &[Point]) -> Option<WheelEvidence> {
    let (mut wheel, mut motor) = (wheel.to_vec(), motor.to_vec());
    wheel.sort_by_key(|p| (p.0, p.1));
    motor.sort_by_key(|p| (p.0, p.1));
    let wmax = wheel.iter().map(|p| p.2.abs()).fold(0.0, f64::max);
    if wmax <= 0.0 || motor.is_empty() {
        return None;
    }
    let (mut at, mut stood, mut driving_min) = (0usize, Vec::new(), f64::INFINITY);
    for &(rec, t, w) in &wheel {
        while at + 1 < motor.len() && (motor[at + 1].0, motor[at + 1].1) <= (rec, t) {
            at += 1;
        }
        if (motor[at].0, motor[at].1) > (rec, t) || motor[at].0 != rec {
            continue;
        }
        let m = motor[at].2;
        if w.abs() <= NEAR_ZERO * wmax {
            stood.push(m);
        } else {
            driving_min = driving_min.min(m);
        }
    }
    stood.sort_by(f64::total_cmp);
    let median = stood.get(stood.len() / 2).copied().unwrap_or(f64::NAN);
    Some(WheelEvidence { topic: topic.to_string(), standing: stood.len(), stood: median, driving_min })
}

/// The motor's `min` and `moving_above`, with why, from the evidence of
/// standstill: a wheel-speed topic where there is one (the motor values
/// while the wheels stood), else speeds near zero in the motor topic
/// itself; without either nothing stood still and the threshold goes
/// below every recorded frame (a target-speed topic with a floor, as many
/// simulators and autopilots publish, never shows a stop; cutting at its
/// floor drops the slow driving in curves).
fn motor_threshold(range: [f64; 2], min: f64, max: f64, wheel: Option<&WheelEvidence>) -> (f64, f64, Vec<String>) {
    let [lo, hi] = range;
    let scale = lo.abs().max(hi.abs()).max(f64::MIN_POSITIVE);
    if let Some(w) = wheel.filter(|w| w.standing > 0 && w.stood < w.driving_min) {
        let why = vec![format!(
            "The wheel speed on {} is near zero in {} samples, with the motor at {} then (median), and the motor is at least {} \
             while the wheels turn: moving_above = {}, so the frames at the standing value count as standing still.",
            w.topic,
            w.standing,
            round4(w.stood),
            round4(w.driving_min),
            round4(w.stood)
        )];
        return (min, round4(w.stood), why);
    }
    if wheel.is_none() && (lo <= NEAR_ZERO * scale || hi <= lo) {
        let why = vec![format!(
            "Frames at or below moving_above count as standing still: the slowest recorded value ({}) is near zero, so the \
             car stood at times; the threshold is 5% of the range above its minimum.",
            round4(lo)
        )];
        return (min, round4(min + 0.05 * (max - min)), why);
    }
    let mut why = vec![format!(
        "The slowest recorded value ({}) is {:.0}% of the fastest: clearly driving, no sample near zero (a target speed with a floor?).",
        round4(lo),
        100.0 * lo / scale
    )];
    match wheel {
        Some(w) if w.standing > 0 => why.push(format!(
            "The wheel speed on {} is near zero in {} samples, but the motor then ({}, median) lies among its values \
             while driving (from {}): standing frames cannot be told apart by the motor; check them.",
            w.topic,
            w.standing,
            round4(w.stood),
            round4(w.driving_min)
        )),
        Some(w) => why.push(format!("The wheel speed on {} never nears zero: the car did not stand still.", w.topic)),
        None => {}
    }
    why.push(format!(
        "So min = 0 (a stop maps to 0, not to the slowest driving) and moving_above = {}, half the slowest recorded value: \
         no recorded frame counts as standing still.",
        round4(lo / 2.0)
    ));
    (0.0, round4(lo / 2.0), why)
}

/// A `[steering]` or `[motor]` table with comments on where its range came
/// from; `wheel` (motor only): a wheel-speed topic and its range.
fn write_control(t: &mut String, name: &str, c: &Control, others: &[String], motor: bool, wheel: Option<&WheelEvidence>) {
    let [lo, hi] = c.range;
    let (mut min, mut max) = if hi > lo { (lo, hi) } else { (lo - 1.0, lo + 1.0) };
    let _ = writeln!(t, "# {name}: {}.", c.why);
    let _ = writeln!(t, "# min and max come from the range this recording shows ({} .. {}); [0, 1] is what the nets learn.", round4(lo), round4(hi));
    if hi <= lo {
        let _ = writeln!(t, "# The value never changes here, so the range is widened by 1 each way: set the real one.");
    }
    if !motor && lo < 0.0 && hi > 0.0 {
        // Mirrored training windows take steering s to 1 - s: straight ahead must be 0.5.
        let m = lo.abs().max(hi.abs());
        (min, max) = (-m, m);
        let _ = writeln!(t, "# Signed values: made symmetric (+-{}) so 0 (straight ahead) maps to 0.5, as mirrored windows need.", round4(m));
    } else if !motor {
        let _ = writeln!(t, "# Mirrored windows take s to 1 - s: the middle of min..max must be straight ahead; adjust if it is not.");
    }
    let (mut min, max) = (round4(min), round4(max));
    let moving = motor.then(|| {
        let (m, above, why) = motor_threshold(c.range, min, max, wheel);
        min = m;
        (above, why)
    });
    for o in others.iter().take(4) {
        let _ = writeln!(t, "# Also seen: {o}");
    }
    let _ = writeln!(t, "[{name}]\ntopic = {:?}\nfield = {:?}\nmin = {min}\nmax = {max}", c.topic, c.field);
    if let Some((above, why)) = moving {
        for w in why {
            let _ = writeln!(t, "# {w}");
        }
        let _ = writeln!(t, "moving_above = {above}");
    }
    let _ = writeln!(t);
}

/// The driving-state, IMU and wheel-speed tables, where the recording has such topics.
fn write_extras(t: &mut String, seen: &BTreeMap<String, Seen>) {
    let state = seen.iter().find(|(topic, s)| {
        matches!(s.decoder, Some(Decoder::UInt8 | Decoder::Int32)) && matches_any(topic, STATE) && !matches_any(topic, SPEED)
    });
    match state {
        Some((topic, s)) => {
            let hi = s.fields.get("data").map_or(1, |r| r[1] as i64);
            let _ = writeln!(t, "# Driving state: {topic} ({}), values up to {hi}. Which value means a person is driving is", s.schema);
            let _ = writeln!(t, "# a guess (the largest seen): only frames in these states train.");
            let _ = writeln!(t, "[state]\ntopic = {topic:?}\ndriving = [{hi}]\n");
        }
        None => {
            let _ = writeln!(t, "# No driving-state topic found: every moving frame counts as driving.\n");
        }
    }
    if let Some((topic, _)) = seen.iter().find(|(_, s)| s.decoder == Some(Decoder::Imu)) {
        let _ = writeln!(t, "[imu]\ntopic = {topic:?}\n");
    }
    if let Some((topic, _)) = wheel_topic(seen) {
        let _ = writeln!(t, "[wheel_speed]\ntopic = {topic:?}\n");
    }
}

/// A wheel-speed topic: a number named like one.
fn wheel_topic(seen: &BTreeMap<String, Seen>) -> Option<(&String, &Seen)> {
    seen.iter().find(|(topic, s)| matches!(s.decoder, Some(Decoder::Float32 | Decoder::Float64)) && matches_any(topic, &["wheel"]))
}

/// The proposed topic map for the recordings at `paths` (one, or all of a
/// folder's), as TOML; `path` names them in messages.
pub fn draft_topics(path: &Path, paths: &[PathBuf]) -> Result<String> {
    let seen = scan(paths)?;
    let pairs = camera_pairs(path, &seen)?;
    let (left, right, frames) = pairs[0].clone();
    let (steer, steer_others) = pick_control(&seen, STEERING, "drive.steering_angle");
    let (motor, motor_others) = pick_control(&seen, SPEED, "drive.speed");
    let (Some(steer), Some(motor)) = (steer, motor) else {
        bail!(
            "{}: no steering and speed topics to draft from (looked for AckermannDriveStamped, and numbers or JSON fields named like {} / {})",
            path.display(),
            STEERING.join("|"),
            SPEED.join("|")
        );
    };
    let mut t = String::new();
    let what = if paths.len() == 1 { String::new() } else { format!(" ({} recordings; the ranges are all of theirs)", paths.len()) };
    let _ = writeln!(t, "# Topic map drafted by `drive inspect --draft-topics` from {}{what}.", path.display());
    let _ = writeln!(t, "# Check every choice below; the comments say why each was made and what else there was.\n");
    if *left == right {
        let _ = writeln!(t, "# Camera: no left/right pair of image topics, so the one with the most frames ({frames}) is both of the");
        let _ = writeln!(t, "# net's camera inputs (a mono car; a map without [right] means that). Add [right] if there is a second camera.");
        let _ = writeln!(t, "[left]\ntopic = {left:?}\n");
    } else {
        let _ = writeln!(t, "# Cameras: the left/right pair with the most frames ({frames}), compressed and rectified preferred.");
        for (l, r, n) in pairs.iter().skip(1) {
            let _ = writeln!(t, "# Other pair: {l} / {r} ({n} frames)");
        }
        let _ = writeln!(t, "[left]\ntopic = {:?}\n\n[right]\ntopic = {:?}\n", left, right);
    }
    write_control(&mut t, "steering", &steer, &steer_others, false, None);
    let wheel = wheel_topic(&seen).and_then(|(topic, w)| {
        let motor_series = seen.get(&motor.topic)?.series.get(&motor.field)?;
        wheel_evidence(topic, w.series.get("data")?, motor_series)
    });
    write_control(&mut t, "motor", &motor, &motor_others, true, wheel.as_ref());
    write_extras(&mut t, &seen);
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_names_pair_up() {
        assert_eq!(partner("/zed/zed_node/left/image_rect_color/compressed").as_deref(), Some("/zed/zed_node/right/image_rect_color/compressed"));
        assert_eq!(partner("/stereo/cam0/image_raw").as_deref(), Some("/stereo/cam1/image_raw"));
        assert_eq!(partner("/front/image"), None);
        assert!(camera_rank("/a/compressed", 10) > camera_rank("/a/raw", 10));
        assert!(camera_rank("/a/raw", 11) > camera_rank("/a/compressed", 10));
    }

    #[test]
    fn a_speed_floor_well_above_zero_is_driving_and_a_stop_near_zero_is_not() {
        // A target speed between 56 and 130: nothing recorded stands still.
        let (min, above, why) = motor_threshold([56.0, 130.0], 56.0, 130.0, None);
        assert_eq!((min, above), (0.0, 28.0));
        assert!(why.iter().any(|w| w.contains("clearly driving")), "{why:?}");
        // Speeds that reach zero: the car stood, and the old 5% rule holds.
        let (min, above, _) = motor_threshold([0.0, 2.0], 0.0, 2.0, None);
        assert_eq!((min, above), (0.0, 0.1));
        // A wheel speed that stops while the motor holds a value it never drives at: that value is standing.
        let wheel: Vec<Point> = (0..100).map(|i| (0, i * 10, if i < 20 { 0.0 } else { 2.0 })).collect();
        let motor: Vec<Point> = (0..100).map(|i| (0, i * 10, if i < 20 { 49.0 } else { 55.0 + (i % 7) as f64 })).collect();
        let w = wheel_evidence("/wheel", &wheel, &motor).unwrap();
        assert_eq!((w.standing, w.stood, w.driving_min), (20, 49.0, 55.0));
        let (min, above, _) = motor_threshold([49.0, 61.0], 49.0, 61.0, Some(&w));
        assert_eq!((min, above), (49.0, 49.0));
        // One whose stops overlap the driving values cannot tell them apart, and says so.
        let motor: Vec<Point> = (0..100).map(|i| (0, i * 10, 56.0 + (i % 7) as f64)).collect();
        let w = wheel_evidence("/wheel", &wheel, &motor).unwrap();
        let (min, above, why) = motor_threshold([56.0, 62.0], 56.0, 62.0, Some(&w));
        assert_eq!((min, above), (0.0, 28.0));
        assert!(why.iter().any(|w| w.contains("/wheel") && w.contains("cannot be told apart")), "{why:?}");
    }
}
