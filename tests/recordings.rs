//! A user's own recordings, first try: one recording trains (time-block
//! validation), `--val-data`, rosbag2 bag folders (drive's own split bags
//! and the real multi-file layout in shared/data), a drafted topic map that
//! trains without edits.

use std::path::{Path, PathBuf};
use std::process::Command;

use drive::runs::config::{DataConfig, SplitRule};
use drive::runs::dataset::Dataset;
use drive::runs::index::RunIndex;
use drive::runs::split::split;
use drive::topics::TopicMap;

fn drive(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_drive")).args(args).output().expect("running drive");
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// One synthesized recording of `seconds`, as a file or (`split`) a bag folder.
fn record(dir: &Path, seconds: &str, split: Option<&str>, topics: Option<&Path>) -> PathBuf {
    let mut args = vec!["synth", "--out", s(dir), "--runs", "1", "--seconds", seconds, "--seed", "21"];
    if let Some(sp) = split {
        args.extend(["--split-every", sp]);
    }
    if let Some(t) = topics {
        args.extend(["--topics", s(t)]);
    }
    let (ok, out, err) = drive(&args);
    assert!(ok, "{err}");
    PathBuf::from(out.lines().next().unwrap().trim())
}

#[test]
fn one_recording_trains_on_time_blocks_that_never_touch() {
    let dir = tempfile::tempdir().unwrap();
    let rec = record(dir.path(), "24", None, None);
    // The library: no training window shares a frame or a target with a
    // validation window, and a full window span lies between them.
    let cfg = DataConfig { samples_per_epoch: Some(16), ..DataConfig::default() };
    let ds = Dataset::open(std::slice::from_ref(&rec), &TopicMap::default(), &cfg).unwrap();
    let sp = split(&ds, 1);
    assert_eq!(sp.rule, SplitRule::Time);
    let index = &ds.runs[0].index;
    let (back, ahead) = index.reach();
    let span = (back + ahead + 1) as i64;
    assert!(!sp.train_pool.is_empty() && !sp.held_out.is_empty() && !sp.val.is_empty());
    let window = |s: &drive::runs::dataset::Sample| index.window(s.end).expect("a sample is a window");
    let last_train = sp.train_pool.iter().map(|s| *window(s).targets.last().unwrap() as i64).max().unwrap();
    let first_val = sp.held_out.iter().map(|s| window(s).inputs[0] as i64).min().unwrap();
    assert!(first_val - last_train > span, "train spans end at frame {last_train}, validation spans start at {first_val}");
    // The command line: the split line says which rule, and a validation loss comes out.
    let out = dir.path().join("t");
    let (ok, stdout, err) = drive(&["train", "--model", "nvidia", "--data", s(&rec), "--epochs", "2", "--samples-per-epoch", "16", "--out", s(&out)]);
    assert!(ok, "{err}");
    assert!(err.contains("split: time blocks held out: the last 20% of every segment"), "{err}");
    assert!(stdout.contains("min validation loss"), "{stdout}");
    // Forcing whole runs on one recording is a clear error that says what to do.
    let (ok, _, err) = drive(&["train", "--model", "nvidia", "--data", s(&rec), "--split", "runs", "--epochs", "1", "--out", s(&dir.path().join("r"))]);
    assert!(!ok && err.contains("at least 2 usable runs") && err.contains("--split time"), "{err}");
}

#[test]
fn a_users_recording_validates_on_every_held_out_window_or_on_val_windows() {
    let dir = tempfile::tempdir().unwrap();
    let rec = record(dir.path(), "24", None, None);
    let cfg = DataConfig { val_min: 1000, ..DataConfig::default() };
    let ds = Dataset::open(std::slice::from_ref(&rec), &TopicMap::default(), &cfg).unwrap();
    let held = split(&ds, 1).held_out.len();
    assert!(held > 64 && held < 1000, "{held} held-out samples: the test wants fewer than the default's 1000 and more than the old 64");
    let val_samples = |out: &Path| -> u64 {
        let text = std::fs::read_to_string(out.join("summary.json")).unwrap();
        serde_json::from_str::<serde_json::Value>(&text).unwrap()["val_samples"].as_u64().unwrap()
    };
    // By default a user's data validates on at least 1000 windows: here all of them.
    let out = dir.path().join("all");
    let (ok, _, err) = drive(&["train", "--model", "nvidia", "--data", s(&rec), "--epochs", "1", "--samples-per-epoch", "8", "--out", s(&out)]);
    assert!(ok, "{err}");
    assert_eq!(val_samples(&out), held as u64);
    // --val-windows sets the size (drawn once, so about it).
    let out = dir.path().join("some");
    let (ok, _, err) = drive(&["train", "--model", "nvidia", "--data", s(&rec), "--epochs", "1", "--samples-per-epoch", "8", "--val-windows", "40", "--out", s(&out)]);
    assert!(ok, "{err}");
    let n = val_samples(&out);
    assert!((20..=60).contains(&n), "--val-windows 40 gave {n}");
    let (ok, _, err) = drive(&["train", "--model", "nvidia", "--data", s(&rec), "--val-windows", "0", "--out", s(&dir.path().join("z"))]);
    assert!(!ok && err.contains("--val-windows must be at least 1"), "{err}");
}

#[test]
fn a_users_recording_without_epochs_trains_until_patience_on_the_ship_recipe() {
    let dir = tempfile::tempdir().unwrap();
    let rec = record(dir.path(), "24", None, None);
    let setup = |out: &Path| -> serde_json::Value {
        let text = std::fs::read_to_string(out.join("last/train.json")).unwrap();
        serde_json::from_str::<serde_json::Value>(&text).unwrap()["experiment"]["train"].clone()
    };
    // No --epochs: the recipe (cosine, a cap of 30), stopped by patience; small epochs keep the test short.
    let out = dir.path().join("auto");
    let (ok, stdout, err) = drive(&["train", "--model", "nvidia", "--data", s(&rec), "--samples-per-epoch", "16", "--patience", "2", "--out", s(&out)]);
    assert!(ok, "{err}");
    let t = setup(&out);
    assert_eq!((t["epochs"].as_u64(), t["patience"].as_u64(), t["lr_schedule"].as_str()), (Some(30), Some(2), Some("cosine")), "{t}");
    assert!(stdout.contains("stopped by") && (stdout.contains("patience") || stdout.contains("epoch cap")), "{stdout}");
    // With --epochs: a fixed count and the constant rate, as before.
    let (ok, _, err) = drive(&["train", "--model", "nvidia", "--data", s(&rec), "--epochs", "1", "--samples-per-epoch", "8", "--out", s(&dir.path().join("fixed"))]);
    assert!(ok, "{err}");
    let t = setup(&dir.path().join("fixed"));
    assert_eq!((t["epochs"].as_u64(), t["patience"].as_u64(), t["lr_schedule"].as_str()), (Some(1), None, Some("constant")), "--epochs: a fixed count, as before: {t}");
}

/// The messages of `rec` that `keep` keeps (given each one's time since the first), into `out`.
fn copy_some(rec: &Path, out: &Path, keep: impl Fn(&mcap::Message, f64) -> bool) {
    let bytes = std::fs::read(rec).unwrap();
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(out).unwrap())).unwrap();
    let mut t0 = None;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let t0 = *t0.get_or_insert(m.log_time);
        if keep(&m, (m.log_time - t0) as f64 / 1e9) {
            w.write(&m).unwrap();
        }
    }
    w.finish().unwrap();
}

/// `rec` without its first `skip_s` seconds: a recording that starts
/// while the car already drives, so no message shows it standing.
fn crop_start(rec: &Path, skip_s: f64, out: &Path) {
    copy_some(rec, out, |_, t| t >= skip_s);
}

#[test]
fn a_mono_cars_recording_drafts_one_camera_for_both_inputs_and_trains() {
    let dir = tempfile::tempdir().unwrap();
    let rec = record(dir.path(), "24", None, None);
    let mono = dir.path().join("mono.mcap");
    copy_some(&rec, &mono, |m, _| !m.channel.topic.contains("right"));
    let (ok, draft, err) = drive(&["inspect", s(&mono), "--draft-topics"]);
    assert!(ok, "{err}");
    assert!(draft.contains("mono car") && !draft.lines().any(|l| l == "[right]"), "{draft}");
    let map = TopicMap::parse(&draft, "the draft").unwrap();
    assert!(map.mono());
    let index = RunIndex::build(&mono, &map, &DataConfig::default()).unwrap();
    assert!(index.windows.len() > 300 && index.report.no_stereo_partner == 0, "{:?}", index.report);
    let toml = dir.path().join("mono.toml");
    std::fs::write(&toml, &draft).unwrap();
    let (ok, stdout, err) = drive(&["train", "--model", "fcn", "--data", s(&mono), "--topics", s(&toml), "--epochs", "1", "--samples-per-epoch", "8", "--out", s(&dir.path().join("t"))]);
    assert!(ok && stdout.contains("min validation loss"), "{err}");
}

#[test]
fn a_drafted_map_keeps_the_slow_driving_of_a_speed_with_a_floor() {
    // The built-in motor command with its idle start cut off: its slowest
    // value is the expert slowing for curves, well above a stop.
    let dir = tempfile::tempdir().unwrap();
    let rec = record(dir.path(), "40", None, None);
    let cropped = dir.path().join("driving.mcap");
    crop_start(&rec, 3.0, &cropped);
    let (ok, draft, err) = drive(&["inspect", s(&cropped), "--draft-topics"]);
    assert!(ok, "{err}");
    assert!(draft.contains("clearly driving"), "{draft}");
    let drafted = TopicMap::parse(&draft, "the draft").unwrap();
    let windows = |map: &TopicMap| RunIndex::build(&cropped, map, &DataConfig::default()).unwrap().windows.len();
    let (got, hand) = (windows(&drafted), windows(&TopicMap::default()));
    assert!(hand > 500 && got as f64 >= 0.95 * hand as f64, "drafted map: {got} windows, hand-written: {hand}");
    // The old draft's cut, 5% of the range above the slowest value, drops
    // the curves; inspect says so, naming the rule.
    let index = RunIndex::build(&cropped, &drafted, &DataConfig::default()).unwrap();
    let lo = index.frames.iter().map(|f| drafted.motor.unscale(f.motor as f64)).fold(f64::INFINITY, f64::min);
    let cut = format!("{}\n[motor]\ntopic = \"/car/motor\"\nmin = {lo}\nmax = {}\nmoving_above = {}\n", strip_motor(&draft), drafted.motor.max, lo + 0.05 * (drafted.motor.max - lo));
    let cut_map = dir.path().join("cut.toml");
    std::fs::write(&cut_map, cut).unwrap();
    let (ok, out, err) = drive(&["inspect", s(&cropped), "--topics", s(&cut_map)]);
    assert!(ok, "{err}");
    assert!(out.contains("the 'not moving' rule drops"), "{out}\n{err}");
    let old = windows(&TopicMap::load(&cut_map).unwrap());
    println!("windows: drafted map {got}, hand-written {hand}, cut at the floor {old}");
}

#[test]
fn a_map_drafted_from_a_folder_covers_every_recording_in_it() {
    // Two tracks whose steering ranges differ: a map drafted from either alone clips the other.
    let dir = tempfile::tempdir().unwrap();
    let topics = root().join("configs/topics-f1tenth.toml");
    let (ok, _, err) = drive(&["synth", "--out", s(dir.path()), "--runs", "4", "--seconds", "20", "--seed", "11", "--topics", s(&topics)]);
    assert!(ok, "{err}");
    let (ok, draft, err) = drive(&["inspect", s(dir.path()), "--draft-topics"]);
    assert!(ok, "{err}");
    assert!(draft.contains("(4 recordings; the ranges are all of theirs)"), "{draft}");
    let map = TopicMap::parse(&draft, "the draft").unwrap();
    for run in drive::runs::dataset::find_runs(dir.path()).unwrap() {
        let index = RunIndex::build(&run, &map, &DataConfig::default()).unwrap();
        assert_eq!(index.report.bad_control, 0, "{}: {:?}", run.display(), index.report);
    }
}

/// A drafted map's text without its [motor] table.
fn strip_motor(toml: &str) -> String {
    let mut out = String::new();
    let mut skip = false;
    for line in toml.lines() {
        if line.starts_with('[') {
            skip = line == "[motor]";
        }
        if !skip {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

#[test]
fn val_data_validates_on_exactly_the_given_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let fx = root().join("data-fixtures");
    let (day, night) = (fx.join("run-000-day-ccw.mcap"), fx.join("run-001-night-cw.mcap"));
    let out = dir.path().join("v");
    let (ok, _, err) =
        drive(&["train", "--model", "nvidia", "--data", s(&day), "--val-data", s(&night), "--epochs", "2", "--samples-per-epoch", "16", "--out", s(&out)]);
    assert!(ok, "{err}");
    assert!(err.contains("--val-data: 1 recording(s) for training, 1 given for validation"), "{err}");
    // Offline scores of that checkpoint come from the given recording.
    let (ok, js, err) = drive(&["eval", "--checkpoint", s(&out.join("best")), "--json"]);
    assert!(ok, "{err}");
    let r: serde_json::Value = serde_json::from_str(&js).unwrap();
    assert_eq!(r["runs"], serde_json::json!([night.display().to_string()]), "{r}");
    assert!(r["held_out"].as_str().unwrap().contains("--val-data"), "{r}");
    // The same recording on both sides is refused.
    let (ok, _, err) = drive(&["train", "--model", "nvidia", "--data", s(&day), "--val-data", s(&day), "--out", s(&dir.path().join("w"))]);
    assert!(!ok && err.contains("cannot train and validate"), "{err}");
}

#[test]
fn a_split_bag_folder_is_one_recording() {
    let dir = tempfile::tempdir().unwrap();
    let whole = record(&dir.path().join("file"), "8", None, None);
    let bag = record(&dir.path().join("bag"), "8", Some("3"), None);
    assert!(bag.join("metadata.yaml").is_file());
    let files: Vec<String> = drive::runs::recording::files(&bag).unwrap().0.iter().map(|p| p.file_name().unwrap().to_string_lossy().into()).collect();
    assert_eq!(files, ["run-000-day-ccw_0.mcap", "run-000-day-ccw_1.mcap", "run-000-day-ccw_2.mcap"]);
    // The same frames, segments and windows as the same run in one file:
    // segments run on across the files' boundaries.
    let (a, b) = (RunIndex::build(&whole, &TopicMap::default(), &DataConfig::default()).unwrap(), RunIndex::build(&bag, &TopicMap::default(), &DataConfig::default()).unwrap());
    assert_eq!(a.frames.len(), b.frames.len());
    assert_eq!(a.segments, b.segments);
    assert_eq!(a.windows, b.windows);
    assert_eq!(b.report.segments, 1);
    // inspect reports one recording with its three files.
    let (ok, out, err) = drive(&["inspect", s(&dir.path().join("bag"))]);
    assert!(ok, "{err}");
    assert_eq!(out.matches("== ").count(), 1, "{out}");
    assert!(out.contains("rosbag2 bag folder, one recording in 3 file(s)"), "{out}");
    // A missing split file is a warning naming it; the rest still reads.
    std::fs::remove_file(bag.join("run-000-day-ccw_1.mcap")).unwrap();
    let c = RunIndex::build(&bag, &TopicMap::default(), &DataConfig::default()).unwrap();
    assert!(c.warnings.iter().any(|w| w.contains("run-000-day-ccw_1.mcap") && w.contains("missing")), "{:?}", c.warnings);
    assert_eq!(c.frames.len(), a.frames.len() - 90);
    assert_eq!(c.report.gaps, 1, "the missing three seconds are a gap");
    let (ok, out, _) = drive(&["inspect", s(&bag)]);
    assert!(ok && out.contains("run-000-day-ccw_1.mcap named in metadata.yaml is missing"), "{out}");
}

#[test]
fn the_real_split_bag_reads_as_one_timeline_with_metadatas_counts() {
    let bag = root().join("../shared/data/real/rosbag2_wbag_split");
    if !bag.is_dir() {
        eprintln!("SKIPPED: {} not found", bag.display());
        return;
    }
    let (ok, js, err) = drive(&["inspect", s(&bag), "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&js).unwrap();
    let r = &v[0];
    let names: Vec<&str> = r["files"].as_array().unwrap().iter().map(|f| f["path"].as_str().unwrap().rsplit('/').next().unwrap()).collect();
    assert_eq!(names, ["wbag_0.mcap", "wbag_1.mcap", "wbag_2.mcap", "wbag_3.mcap", "wbag_4.mcap"]);
    // Per-topic counts are the metadata's topics_with_message_count.
    let meta = std::fs::read_to_string(bag.join("metadata.yaml")).unwrap();
    let mut want = std::collections::BTreeMap::new();
    let lines: Vec<&str> = meta.lines().collect();
    for (i, l) in lines.iter().enumerate() {
        if let Some(n) = l.trim().strip_prefix("- message_count: ") {
            let name = lines[i + 2].trim().strip_prefix("name: ").unwrap();
            want.insert(name.to_string(), n.parse::<u64>().unwrap());
        }
    }
    assert_eq!(want.len(), 8);
    for t in r["topics"].as_array().unwrap() {
        assert_eq!(t["count"].as_u64(), want.get(t["topic"].as_str().unwrap()).copied(), "{t}");
    }
    assert_eq!(r["messages"], 6074);
    // One timeline: each file starts where the one before ended.
    let mut last = 0u64;
    for f in drive::runs::recording::files(&bag).unwrap().0 {
        let mut first = None;
        let mut end = 0u64;
        drive::runs::mcap_read::scan(&f, |m| {
            first.get_or_insert(m.log_time);
            end = end.max(m.log_time);
        })
        .unwrap();
        assert!(first.unwrap() >= last, "{} starts before the file before it ends", f.display());
        last = end;
    }
    // No cameras: a clear "not usable" line, not a failure.
    assert!(r["training"]["Err"].as_str().unwrap().contains("no left camera topic"));
}

#[test]
fn a_drafted_topic_map_trains_a_zed_ackermann_bag_without_edits() {
    let dir = tempfile::tempdir().unwrap();
    // A car that logs a ZED stereo camera and ackermann_msgs on /drive, no mode topic.
    let map = dir.path().join("car.toml");
    std::fs::write(
        &map,
        "[left]\ntopic = \"/zed/zed_node/left/image_rect_color/compressed\"\n[right]\ntopic = \"/zed/zed_node/right/image_rect_color/compressed\"\n\
         [steering]\ntopic = \"/drive\"\nfield = \"drive.steering_angle\"\nmin = -0.4189\nmax = 0.4189\n\
         [motor]\ntopic = \"/drive\"\nfield = \"drive.speed\"\nmin = 0.0\nmax = 4.0\n",
    )
    .unwrap();
    let bag = record(&dir.path().join("bags"), "24", Some("10"), Some(&map));
    let (ok, draft, err) = drive(&["inspect", s(&bag), "--draft-topics"]);
    assert!(ok, "{err}");
    let drafted = TopicMap::parse(&draft, "draft").unwrap();
    assert_eq!(drafted.left.topic, "/zed/zed_node/left/image_rect_color/compressed");
    assert_eq!(drafted.right.topic, "/zed/zed_node/right/image_rect_color/compressed");
    assert_eq!((drafted.steering.topic.as_str(), drafted.steering.field.as_str()), ("/drive", "drive.steering_angle"));
    assert_eq!((drafted.motor.topic.as_str(), drafted.motor.field.as_str()), ("/drive", "drive.speed"));
    assert_eq!(drafted.steering.min, -drafted.steering.max, "signed steering is made symmetric");
    assert!(drafted.state.is_none() && drafted.motor.moving_above.is_some());
    assert!(draft.contains("# min and max come from the range this recording shows"), "{draft}");
    let toml = dir.path().join("my.toml");
    std::fs::write(&toml, &draft).unwrap();
    let out = dir.path().join("t");
    let (ok, stdout, err) =
        drive(&["train", "--model", "fcn", "--data", s(&bag), "--topics", s(&toml), "--epochs", "2", "--samples-per-epoch", "16", "--out", s(&out)]);
    assert!(ok, "{err}");
    assert!(err.contains("time blocks held out") && stdout.contains("min validation loss"), "{err}\n{stdout}");
    // Offline errors come in the bag's units: radians and m/s from the drafted map.
    let (ok, json, err) = drive(&["eval", "--checkpoint", s(&out.join("best")), "--data", s(&bag), "--json"]);
    assert!(ok, "{err}");
    let r: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(r["steering"]["what"], "drive.steering_angle of /drive");
    assert_eq!(r["steering"]["min"].as_f64().unwrap(), drafted.steering.min);
    assert_eq!(r["motor"]["max"].as_f64().unwrap(), drafted.motor.max);
    let (ok, text, err) = drive(&["eval", "--checkpoint", s(&out.join("best")), "--data", s(&bag)]);
    assert!(ok && text.contains("errors in recorded units: steering = drive.steering_angle of /drive"), "{err}\n{text}");
    // A recording without a camera pair is a clear error.
    let (ok, _, err) = drive(&["inspect", s(&root().join("../shared/data/real/rosbag2_talker.mcap")), "--draft-topics"]);
    assert!(!ok && err.contains("no left/right pair of image topics"), "{err}");
}
