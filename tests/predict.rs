//! `drive predict` and the pilot API on the fixture runs: one prediction per
//! frame that has a window's five earlier frames, the same values in the
//! MCAP (read back by drive and by the Python reader) and in `--json`, the
//! same commands as the net's forward pass on the training windows, and the
//! JPEG pilot a car program would use agreeing with both.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use drive::models::{CHANNELS, HEIGHT, WIDTH};
use drive::pilot::{Engine, Pilot};
use drive::runs::config::DataConfig;
use drive::runs::dataset::{Dataset, Sample};
use drive::runs::loader::Loader;
use drive::topics::TopicMap;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn drive(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_drive")).args(args).output().expect("running drive");
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn day() -> PathBuf {
    root().join("data-fixtures/run-000-day-ccw.mcap")
}

/// `drive predict --json` and `--out` for one checkpoint on the day fixture.
fn predict(net: &str, out: &Path) -> serde_json::Value {
    let ckpt = root().join("models").join(net);
    let (ok, stdout, err) = drive(&["predict", "--checkpoint", s(&ckpt), "--data", s(&day()), "--out", s(out), "--json"]);
    assert!(ok, "{err}");
    assert!(err.contains("stereo frames predicted"), "{err}");
    serde_json::from_str(&stdout).unwrap()
}

/// (log time, value) of every message on `topic`, read with drive's own scan.
fn messages(path: &Path, topic: &str) -> Vec<(u64, f32)> {
    let mut out = Vec::new();
    drive::runs::mcap_read::scan(path, |m| {
        if m.channel.topic == topic {
            let mut r = drive::ros::cdr::CdrReader::new(m.data).unwrap();
            out.push((m.log_time, r.f32().unwrap()));
        }
    })
    .unwrap();
    out
}

#[test]
fn predictions_cover_every_frame_with_a_window_and_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("pred.mcap");
    let r = predict("fcn", &out);
    let preds = r["predictions"].as_array().unwrap();
    // 180 stereo frames, no gaps: every frame from the 16th on has its window.
    assert_eq!(r["stereo_frames"], 180);
    assert_eq!(preds.len(), 180 - 15);
    assert_eq!(r["predicted_frames"], 165);
    assert_eq!(preds[0]["frame"], 15);
    assert_eq!(preds[0]["frames"], serde_json::json!([0, 3, 6, 9, 12, 15]));
    for (topic, key) in [("/drive/predicted/steering", "steering"), ("/drive/predicted/motor", "motor")] {
        let m = messages(&out, topic);
        assert_eq!(m.len(), preds.len(), "{topic}: one message per predicted frame");
        for (msg, p) in m.iter().zip(preds) {
            assert_eq!(msg.0, p["log_time_ns"].as_u64().unwrap());
            assert_eq!(msg.1, p[key].as_f64().unwrap() as f32, "{topic} at {}", msg.0);
            let v = p[key].as_f64().unwrap();
            assert!((0.0..=99.0).contains(&v), "{key} {v} outside the command range");
        }
    }
    // The recording's own topics came along, whole.
    for topic in ["/camera/left/image_raw/compressed", "/car/steering", "/car/mode"] {
        let mut n = (0, 0);
        drive::runs::mcap_read::scan(&day(), |m| n.0 += (m.channel.topic == topic) as usize).unwrap();
        drive::runs::mcap_read::scan(&out, |m| n.1 += (m.channel.topic == topic) as usize).unwrap();
        assert_eq!(n.0, n.1, "{topic}");
        assert!(n.0 >= 180);
    }
    // `drive inspect` reads it like any recording.
    let (ok, stdout, err) = drive(&["inspect", s(&out)]);
    assert!(ok, "{err}");
    assert!(stdout.contains("/drive/predicted/steering") && stdout.contains("std_msgs/msg/Float32"), "{stdout}");
    // And so does the independent Python reader.
    if let Some(stdout) = common::run_checker("mcap_independent.py", &["--predicted".as_ref(), out.as_os_str()], "mcap mcap-ros2-support") {
        let got: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let steer = got["/drive/predicted/steering"].as_array().unwrap();
        assert_eq!(steer.len(), preds.len());
        for (g, p) in steer.iter().zip(preds) {
            assert_eq!(g[0].as_u64(), p["log_time_ns"].as_u64());
            assert_eq!(g[1].as_f64().unwrap() as f32, p["steering"].as_f64().unwrap() as f32);
        }
    }
}

#[test]
fn predictions_are_the_nets_output_on_the_training_windows() {
    let dir = tempfile::tempdir().unwrap();
    let dev = Device::flex();
    let ds = Arc::new(Dataset::open(&[day()], &TopicMap::default(), &DataConfig::default()).unwrap());
    let loader = Loader::new(ds.clone());
    let windows = ds.runs[0].index.windows.clone();
    for net_name in ["fcn", "frfcn"] {
        let r = predict(net_name, &dir.path().join(format!("{net_name}.mcap")));
        let preds = r["predictions"].as_array().unwrap();
        assert_eq!(r["streaming"], net_name == "frfcn");
        let (net, _) = drive::checkpoint::load(&root().join("models").join(net_name), &dev).unwrap();
        let net = net.valid();
        for &end in windows.iter().step_by(20) {
            let p = preds.iter().find(|p| p["frame"] == end).expect("a prediction at every training window");
            let mut x = vec![0f32; CHANNELS * HEIGHT * WIDTH];
            let mut y = vec![0f32; 24];
            loader.sample(Sample { run: 0, end, flip: false }, &mut x, &mut y).unwrap();
            let out = net.forward(Tensor::<4>::from_data(TensorData::new(x, [1, CHANNELS, HEIGHT, WIDTH]), &dev));
            let v = out.into_data().try_to_vec::<f32>().unwrap();
            let steps = p["steps"].as_array().unwrap();
            for k in 0..12 {
                for j in 0..2 {
                    let got = steps[k][j].as_f64().unwrap() as f32;
                    assert!((got - v[2 * k + j]).abs() < 1e-4, "{net_name} frame {end} step {k}: {got} vs {}", v[2 * k + j]);
                }
            }
            assert!((p["steering"].as_f64().unwrap() - v[0] as f64 * 99.0).abs() < 1e-2);
            // The recorded command is the window's step-0 target, in units.
            assert!((p["recorded_steering"].as_f64().unwrap() - y[0] as f64 * 99.0).abs() < 1e-3);
        }
    }
}

#[test]
fn the_jpeg_pilot_sends_what_predict_writes() {
    // What a car program does (examples/pilot_mcap.rs): JPEG bytes from the
    // camera topics, every third frame, into Pilot::push_jpeg.
    let dir = tempfile::tempdir().unwrap();
    let r = predict("frfcn", &dir.path().join("p.mcap"));
    let preds = r["predictions"].as_array().unwrap();
    let mut pilot = Pilot::load(&root().join("models/frfcn"), &Engine::Plan { threads: 2 }).unwrap();
    let (mut left, mut frames) = (Vec::new(), Vec::new());
    drive::runs::mcap_read::scan(&day(), |m| {
        let img = || drive::ros::msgs::CompressedImage::decode(m.data).unwrap().data.to_vec();
        match m.channel.topic.as_str() {
            "/camera/left/image_raw/compressed" => left.push(img()),
            "/camera/right/image_raw/compressed" => frames.push((left.pop().unwrap(), img())),
            _ => {}
        }
    })
    .unwrap();
    assert_eq!(frames.len(), 180);
    let mut sent = 0;
    for (i, (l, rt)) in frames.iter().enumerate().step_by(3) {
        let cmd = pilot.push_jpeg(l, rt).unwrap();
        assert_eq!(cmd.is_some(), i >= 15, "frame {i}");
        assert!(pilot.frames_seen() <= 6);
        if let Some(c) = cmd {
            let p = preds.iter().find(|p| p["frame"] == i).unwrap();
            assert!((c.steering - p["steering"].as_f64().unwrap()).abs() < 1e-3, "frame {i}");
            assert!((c.motor - p["motor"].as_f64().unwrap()).abs() < 1e-3, "frame {i}");
            sent += 1;
        }
    }
    assert_eq!(sent, 60 - 5);
    // Any image size: a 2x larger frame is resized as training did.
    pilot.reset();
    assert_eq!(pilot.frames_seen(), 0);
    let big = vec![128u8; 336 * 188 * 3];
    for _ in 0..5 {
        assert!(pilot.push_rgb(&big, &big, 336, 188).unwrap().is_none());
    }
    let c = pilot.push_rgb(&big, &big, 336, 188).unwrap().unwrap();
    assert!(c.scaled[0] > 0.0 && c.scaled[0] < 1.0 && c.steps.len() == 12);
    assert!(pilot.push_rgb(&big, &big, 100, 100).is_err(), "a size that does not match the bytes is an error");
}

#[test]
fn a_recording_without_a_window_is_a_clear_error_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("short");
    // 0.4 s: 12 frames, fewer than a window's 16.
    let (ok, _, err) = drive(&["synth", "--out", s(&runs), "--runs", "1", "--seconds", "0.4", "--seed", "3"]);
    assert!(ok, "{err}");
    let file = drive::runs::dataset::find_runs(&runs).unwrap().remove(0);
    let out = dir.path().join("pred.mcap");
    let ckpt = root().join("models/fcn");
    let (ok, _, err) = drive(&["predict", "--checkpoint", s(&ckpt), "--data", s(&file), "--out", s(&out)]);
    assert!(!ok && err.contains("no frame has the 5 earlier frames") && err.contains(s(&file)), "{err}");
    assert!(!out.exists());
    let (ok, _, err) = drive(&["predict", "--checkpoint", s(&ckpt), "--data", s(&day()), "--out", s(&dir.path().join("none/p.mcap"))]);
    assert!(!ok && err.contains("does not exist"), "{err}");
    let (ok, _, err) = drive(&["predict", "--checkpoint", s(&ckpt), "--data", s(&day())]);
    assert!(!ok && err.contains("--out"), "{err}");
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, vec![std::ffi::OsString::from("short")], "temporary files left behind");
}

#[test]
fn a_pilot_fed_every_frame_of_a_25_hz_camera_commands_ten_times_a_second_as_predict_does() {
    let dir = tempfile::tempdir().unwrap();
    let (ok, out, err) = drive(&["synth", "--out", s(dir.path()), "--runs", "1", "--seconds", "8", "--seed", "2", "--fps", "25"]);
    assert!(ok, "{err}");
    let rec = PathBuf::from(out.lines().next().unwrap().trim());
    let ckpt = root().join("models/frfcn");
    let (ok, stdout, err) = drive(&["predict", "--checkpoint", s(&ckpt), "--data", s(&rec), "--json"]);
    assert!(ok, "{err}");
    let r: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let preds = r["predictions"].as_array().unwrap();
    // Every frame 0.5 s into the recording has a window: 25 a second.
    assert!(preds.len() >= 185, "{} predictions of 200 frames", preds.len());
    let mut frames = Vec::new();
    let mut left = None;
    drive::runs::mcap_read::scan(&rec, |m| {
        let img = || drive::ros::msgs::CompressedImage::decode(m.data).unwrap().data.to_vec();
        match m.channel.topic.as_str() {
            "/camera/left/image_raw/compressed" => left = Some((m.log_time, img())),
            "/camera/right/image_raw/compressed" => {
                let (t, l) = left.take().unwrap();
                frames.push((t, l, img()));
            }
            _ => {}
        }
    })
    .unwrap();
    assert_eq!(frames.len(), 200);
    let mut pilot = Pilot::load(&ckpt, &Engine::Plan { threads: 2 }).unwrap();
    let mut kept = Vec::new();
    for (i, (t, l, rt)) in frames.iter().enumerate() {
        if let Some(c) = pilot.push_jpeg_at(*t, l, rt).unwrap() {
            let p = preds.iter().find(|p| p["frame"] == i).unwrap_or_else(|| panic!("predict has no frame {i}"));
            for k in 0..12 {
                for j in 0..2 {
                    let want = p["steps"][k][j].as_f64().unwrap() as f32;
                    assert!((c.steps[k][j] - want).abs() < 1e-5, "frame {i} step {k}: {} vs {want}", c.steps[k][j]);
                }
            }
            kept.push(*t);
        }
    }
    // From 0.5 s on, a command every 0.1 s on average (frames 80 and 120 ms apart).
    assert!((70..=76).contains(&kept.len()), "{} commands in 8 s", kept.len());
    for w in kept.windows(2) {
        assert!([80_000_000, 120_000_000].contains(&(w[1] - w[0])), "commands {} ns apart", w[1] - w[0]);
    }
}

/// `--overlay`: per predicted frame, the left camera with its saliency as a
/// JPEG at the recording's size on /drive/overlay/left and
/// foxglove_msgs/ImageAnnotations on /drive/annotations, decoded by
/// mcap-ros2-support from the schema in the file: two line strips inside
/// the image (recorded green, predicted orange) and the commands as text.
#[test]
fn overlay_adds_the_saliency_image_and_foxglove_annotations_per_prediction() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("pred.mcap");
    let (ok, _, err) = drive(&["--threads", "1", "predict", "--checkpoint", s(&root().join("models/fcn")), "--data", s(&day()), "--out", s(&out), "--overlay"]);
    assert!(ok, "{err}");
    let pred = predict("fcn", &dir.path().join("plain.mcap"));
    let times: Vec<u64> = pred["predictions"].as_array().unwrap().iter().map(|p| p["log_time_ns"].as_u64().unwrap()).collect();
    let bytes = std::fs::read(&out).unwrap();
    let mut overlays = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/drive/overlay/left" {
            let img = drive::ros::msgs::CompressedImage::decode(&m.data).unwrap();
            let rgb = image::load_from_memory_with_format(img.data, image::ImageFormat::Jpeg).unwrap().to_rgb8();
            assert_eq!(rgb.dimensions(), (168, 94), "the recording's size");
            overlays.push(m.log_time);
        }
    }
    assert_eq!(overlays, times, "one overlay per prediction, at its log time");
    let Some(text) = common::run_checker("annotations_check.py", &[out.as_os_str()], "mcap mcap-ros2-support") else { return };
    let rows: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let ann: Vec<&serde_json::Value> = rows.iter().filter(|r| r["topic"] == "/drive/annotations").collect();
    assert_eq!(ann.len(), times.len());
    for (a, p) in ann.iter().zip(pred["predictions"].as_array().unwrap()) {
        assert_eq!(a["log_time"].as_u64(), p["log_time_ns"].as_u64());
        let strips = a["strips"].as_array().unwrap();
        assert_eq!(strips.len(), 2, "{a}");
        for st in strips {
            assert_eq!(st["type"], 3, "LINE_STRIP");
            assert!(st["n"].as_u64().unwrap() >= 5, "{st}");
            assert!(st["xs"].as_array().unwrap().iter().all(|x| (0.0..=168.0).contains(&x.as_f64().unwrap())));
            assert!(st["ys"].as_array().unwrap().iter().all(|y| (0.0..=94.0).contains(&y.as_f64().unwrap())));
        }
        let want = format!("predicted steering {:.2} motor {:.2}", p["steering"].as_f64().unwrap(), p["motor"].as_f64().unwrap());
        assert!(a["texts"][0].as_str().unwrap().contains(&want), "{a} vs {want}");
    }
    let img: Vec<&serde_json::Value> = rows.iter().filter(|r| r["topic"] == "/drive/overlay/left").collect();
    assert!(img.iter().all(|r| r["format"] == "jpeg" && r["stamp"] == r["log_time"]), "{img:?}");
    // The burn engine has no plan to explain.
    let (ok, _, err) = drive(&["--device", "ndarray", "predict", "--checkpoint", s(&root().join("models/fcn")), "--data", s(&day()), "--out", s(&out), "--overlay"]);
    assert!(!ok && err.contains("--overlay"), "{err}");
}

/// `drive sim --record --overlay`: every tick the net acts on gets the
/// overlay and annotations at that tick's camera stamp, the expert's intent
/// beside the net's command; decoded by mcap-ros2-support.
#[test]
fn sim_record_overlay_draws_each_frame_the_net_acts_on() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("drive.mcap");
    let (ok, _, err) = drive(&[
        "--threads", "1", "sim", "--checkpoint", s(&root().join("models/fcn")), "--trials", "1", "--direction", "ccw", "--seconds", "6", "--no-baselines",
        "--record", s(&out), "--overlay",
    ]);
    assert!(ok, "{err}");
    let bytes = std::fs::read(&out).unwrap();
    let (mut cams, mut overlays) = (Vec::new(), Vec::new());
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        match m.channel.topic.as_str() {
            "/camera/left/image_raw/compressed" => cams.push(m.log_time),
            "/drive/overlay/left" => overlays.push(m.log_time),
            _ => {}
        }
    }
    // The net looks every third tick from its sixth frame on: 30 Hz x 6 s = 180 ticks, a command from tick 15 on.
    assert!(overlays.len() >= 50 && overlays.len() <= 60, "{} overlays", overlays.len());
    assert!(overlays.iter().all(|t| cams.contains(t)), "overlays at camera stamps");
    assert!(overlays.windows(2).all(|w| w[1] - w[0] == 100_000_000), "0.1 s apart");
    let Some(text) = common::run_checker("annotations_check.py", &[out.as_os_str()], "mcap mcap-ros2-support") else { return };
    let ann: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()).filter(|r| r["topic"] == "/drive/annotations").collect();
    assert_eq!(ann.len(), overlays.len());
    assert!(ann.iter().all(|a| a["strips"].as_array().unwrap().len() == 2 && a["texts"][0].as_str().unwrap().starts_with("expert steering")), "{:?}", ann[0]);
}

/// ffprobe's view of a video (codec, size, frames, pts), or None (SKIPPED) without ffprobe.
fn probe(video: &Path) -> Option<(String, u64, u64, Vec<f64>)> {
    let out = match Command::new("ffprobe").args(["-v", "error", "-select_streams", "v", "-show_entries", "stream=codec_name,width,height:frame=pts_time", "-of", "json"]).arg(video).output() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("SKIPPED: no ffprobe ({e}); apt-get install ffmpeg");
            return None;
        }
    };
    assert!(out.status.success(), "ffprobe: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let st = &v["streams"][0];
    let pts = v["frames"].as_array().unwrap().iter().map(|f| f["pts_time"].as_str().unwrap().parse().unwrap()).collect();
    // And every frame decodes.
    let dec = Command::new("ffmpeg").args(["-v", "error", "-i"]).arg(video).args(["-f", "null", "-"]).output().unwrap();
    assert!(dec.status.success() && dec.stderr.is_empty(), "ffmpeg decode: {}", String::from_utf8_lossy(&dec.stderr));
    Some((st["codec_name"].as_str().unwrap().to_string(), st["width"].as_u64().unwrap(), st["height"].as_u64().unwrap(), pts))
}

/// `--video` on predict and sim: an H.264 MP4 that ffprobe reads and
/// ffmpeg decodes, one frame per prediction (or per command in sim) at the
/// frames' own times.
#[test]
fn video_writes_an_h264_mp4_of_every_predicted_frame() {
    let dir = tempfile::tempdir().unwrap();
    let mp4 = dir.path().join("pred.mp4");
    let (ok, _, err) = drive(&["--threads", "1", "predict", "--checkpoint", s(&root().join("models/frfcn")), "--data", s(&day()), "--video", s(&mp4)]);
    assert!(ok, "{err}");
    let bytes = std::fs::read(&mp4).unwrap();
    assert_eq!(&bytes[4..8], b"ftyp");
    let pred = predict("frfcn", &dir.path().join("plain.mcap"));
    let times: Vec<u64> = pred["predictions"].as_array().unwrap().iter().map(|p| p["log_time_ns"].as_u64().unwrap()).collect();
    let sim = dir.path().join("sim.mp4");
    let (ok, _, err) = drive(&["--threads", "1", "sim", "--checkpoint", s(&root().join("models/fcn")), "--trials", "1", "--direction", "ccw", "--seconds", "6", "--no-baselines", "--video", s(&sim)]);
    assert!(ok, "{err}");
    let (bad, _, err) = drive(&["predict", "--checkpoint", s(&root().join("models/fcn")), "--data", s(&day()), "--video", s(&dir.path().join("x.avi"))]);
    assert!(!bad && err.contains(".mp4"), "{err}");
    let Some((codec, w, h, pts)) = probe(&mp4) else { return };
    assert_eq!((codec.as_str(), w, h), ("h264", 672, 244), "camera and overlay side by side at 2x, the gauge below");
    assert_eq!(pts.len(), times.len());
    for (p, t) in pts.iter().zip(&times) {
        assert!((p - (t - times[0]) as f64 / 1e9).abs() < 2e-3, "pts {p} vs stamp {t}");
    }
    let (codec, _, _, pts) = probe(&sim).unwrap();
    assert_eq!(codec, "h264");
    // 6 s at 30 Hz, a command every 0.1 s from the sixth frame (0.5 s) on.
    assert_eq!(pts.len(), 55, "{pts:?}");
    assert!(pts.windows(2).all(|w| (w[1] - w[0] - 0.1).abs() < 2e-3), "{pts:?}");
}
