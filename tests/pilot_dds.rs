//! `drive pilot` against an independent DDS: Eclipse Cyclone DDS (a ROS 2
//! RMW, from PyPI) plays the car (tests/dds_car.py): it publishes a
//! recording's stereo frames and a driving mode, and records the
//! AckermannDriveStamped commands. The node's commands must be the ones
//! `drive predict` computes for those frames, in the map's units, capped by
//! --max-speed; it must stay silent while a person drives, and stop the car
//! after corrupt frames, when the frames stop, and on SIGTERM. All traffic
//! stays on loopback (../shared/dds/cyclonedds-lo.xml, --interface 127.0.0.1).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// These tests run in real time against each other's CPU: one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The Python with Cyclone DDS and the MCAP readers, or None (the test skips).
fn python() -> Option<String> {
    let py = std::env::var("DRIVE_PYTHON").ok()?;
    let ok = Command::new(&py).args(["-c", "import cyclonedds.domain, mcap_ros2.decoder"]).output().ok()?.status.success();
    ok.then_some(py)
}

const MAP: &str = r#"
[left]
topic = "/cam/left/compressed"
[right]
topic = "/cam/right/compressed"
[steering]
topic = "/cmd"
field = "drive.steering_angle"
min = -0.5
max = 0.5
[motor]
topic = "/cmd"
field = "drive.speed"
min = 0.0
max = 4.0
[state]
topic = "/car/mode"
driving = [1]
"#;

#[test]
fn fcn_drives_a_cyclone_dds_car_as_predict_would_and_stops_safely() {
    drive_the_car("fcn", 0);
}

/// F-RFCN streams on the car: one CNN pass per frame, the LSTMs per command.
#[test]
fn frfcn_drives_a_cyclone_dds_car_as_predict_would_and_stops_safely() {
    drive_the_car("frfcn", 31);
}

/// The same car with raw `sensor_msgs/Image` cameras (the left rgb8, the
/// right bgr8 with padded rows): the same pixels, so the same commands.
#[test]
fn fcn_drives_a_cyclone_dds_car_with_raw_image_cameras() {
    drive_the_car_with("fcn", 47, true);
}

/// The fixture's stereo frames as decoded pixels, for the raw-camera car:
/// u64 stamp, u32 width, u32 height, left RGB, right RGB, in stamp order.
fn raw_frames(run: &Path, out: &Path) {
    use std::collections::BTreeMap;
    let bytes = std::fs::read(run).unwrap();
    let (mut left, mut right) = (BTreeMap::new(), BTreeMap::new());
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let side = match m.channel.topic.as_str() {
            "/camera/left/image_raw/compressed" => &mut left,
            "/camera/right/image_raw/compressed" => &mut right,
            _ => continue,
        };
        let img = drive::ros::msgs::CompressedImage::decode(&m.data).unwrap();
        let rgb = image::load_from_memory_with_format(img.data, image::ImageFormat::Jpeg).unwrap().to_rgb8();
        side.insert(img.header.stamp.nanos() as u64, rgb);
    }
    let mut f = Vec::new();
    for (t, l) in &left {
        let Some(r) = right.get(t) else { continue };
        f.extend(t.to_le_bytes());
        f.extend(l.width().to_le_bytes());
        f.extend(l.height().to_le_bytes());
        f.extend(l.as_raw());
        f.extend(r.as_raw());
    }
    std::fs::write(out, f).unwrap();
}

/// A DDS domain of this test's own (tests run at once in one process).
fn domain(offset: u32) -> String {
    (40 + (std::process::id() + offset) % 150).to_string()
}

fn drive_the_car(net: &str, offset: u32) {
    drive_the_car_with(net, offset, false)
}

fn drive_the_car_with(net: &str, offset: u32, raw: bool) {
    let _one = serial();
    let Some(py) = python() else {
        eprintln!("SKIPPED: DRIVE_PYTHON with cyclonedds and mcap-ros2-support is not available");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("car.toml");
    let run = root().join("data-fixtures/run-000-day-ccw.mcap");
    let frames = dir.path().join("frames.bin");
    if raw {
        std::fs::write(&map, MAP.replace("/compressed", "/image")).unwrap();
        raw_frames(&run, &frames);
    } else {
        std::fs::write(&map, MAP).unwrap();
    }
    let ck = root().join("models").join(net);
    let domain = domain(offset);
    let mut node = Command::new(env!("CARGO_BIN_EXE_drive"))
        .args(["--threads", "1", "pilot", "--checkpoint"])
        .arg(&ck)
        .arg("--topics")
        .arg(&map)
        .args(["--domain", &domain, "--dds-interface", "lo", "--stale-ms", "300", "--max-speed", "2.0", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let result = dir.path().join("car.json");
    let mut car = Command::new(&py)
        .arg(root().join("tests/dds_car.py"))
        .arg(&run)
        .arg(&result)
        .arg(&domain)
        .env("CYCLONEDDS_URI", format!("file://{}", root().join("../shared/dds/cyclonedds-lo.xml").display()))
        .envs(raw.then(|| ("DDS_CAR_RAW", frames.clone())))
        .spawn()
        .unwrap();
    let ready = PathBuf::from(format!("{}.ready", result.display()));
    let deadline = Instant::now() + Duration::from_secs(120);
    while !ready.exists() && Instant::now() < deadline && car.try_wait().unwrap().is_none() {
        std::thread::sleep(Duration::from_millis(50));
    }
    // SAFETY: signalling our own child.
    unsafe { libc::kill(node.id() as i32, libc::SIGTERM) };
    let node_out = wait_output(&mut node);
    std::fs::write(format!("{}.stop", result.display()), "").unwrap();
    assert!(car.wait().unwrap().success(), "the car script failed; node: {}", node_out.1);
    assert!(node_out.0, "the node did not exit cleanly on SIGTERM: {}", node_out.1);
    let got: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    check(&got, &run, &ck, &node_out.1);
}

fn wait_output(child: &mut std::process::Child) -> (bool, String) {
    use std::io::Read;
    let status = child.wait().unwrap();
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    (status.success(), err)
}

fn check(got: &serde_json::Value, run: &Path, ck: &Path, node_log: &str) {
    let cmds = got["commands"].as_array().unwrap();
    let frames: Vec<u64> = got["frames"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    let half = got["half"].as_u64().unwrap() as usize;
    let of = |phase: &'static str| cmds.iter().filter(move |c| c["phase"] == phase);
    let is_stop = |c: &serde_json::Value| c["steering"].as_f64().unwrap().abs() < 1e-6 && c["speed"].as_f64().unwrap() == 0.0;
    // What drive predict says for every frame of the recording, by stamp.
    let out = Command::new(env!("CARGO_BIN_EXE_drive")).args(["--threads", "1", "predict", "--checkpoint"]).arg(ck).arg("--data").arg(run).arg("--json").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let pred: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let by_stamp: std::collections::HashMap<u64, &serde_json::Value> =
        pred["predictions"].as_array().unwrap().iter().map(|p| (p["log_time_ns"].as_u64().unwrap(), p)).collect();
    let mut compared = 0;
    for c in cmds.iter().filter(|c| !is_stop(c)) {
        let t = c["stamp_ns"].as_u64().unwrap();
        let p = by_stamp.get(&t).unwrap_or_else(|| panic!("a command for a frame predict does not answer: {t}; {node_log}"));
        let step0 = p["steps"][0].as_array().unwrap();
        let (s, m) = (step0[0].as_f64().unwrap(), step0[1].as_f64().unwrap());
        // The car's map: steering -0.5..0.5, speed 0..4 m/s, capped at 2.
        assert!((c["steering"].as_f64().unwrap() - (s - 0.5)).abs() < 1e-5, "steering at {t}: {c} vs predict {s}");
        assert!((c["speed"].as_f64().unwrap() - (4.0 * m).min(2.0)).abs() < 1e-5, "speed at {t}: {c} vs predict {m}");
        compared += 1;
    }
    assert!(of("autonomy").filter(|c| !is_stop(c)).count() >= 10, "too few commands while autonomous: {cmds:?}\n{node_log}");
    // Every 0.1 s step answered while autonomous: commands three 30 Hz frames apart, none missing.
    let stamps: Vec<u64> = of("autonomy").filter(|c| !is_stop(c)).map(|c| c["stamp_ns"].as_u64().unwrap()).collect();
    for w in stamps.windows(2) {
        assert!((w[1] - w[0]).abs_diff(100_000_000) < 2_000_000, "commands {} ms apart: {stamps:?}", (w[1] - w[0]) / 1_000_000);
    }
    assert!(compared >= 20, "only {compared} commands; {node_log}");
    // A person drove frames half..half+30: no command for any of them.
    let person: std::collections::HashSet<u64> = frames[half..half + 30].iter().copied().collect();
    assert!(!cmds.iter().any(|c| person.contains(&c["stamp_ns"].as_u64().unwrap()) && !is_stop(c)), "a command while a person drove");
    assert!(node_log.contains("a person drives: publishing nothing"), "{node_log}");
    // Three corrupt frame pairs: a stop before the good frames drive again.
    assert!(of("corrupt").chain(of("rest")).any(is_stop), "no stop after corrupt frames: {cmds:?}");
    assert!(node_log.contains("3 frame pairs in a row could not be used"), "{node_log}");
    // The frames stopped: a stop within the silence; SIGTERM: another.
    assert!(of("silence").any(is_stop), "no stop when the frames stopped: {cmds:?}\n{node_log}");
    assert!(of("sigterm").any(is_stop), "no stop on SIGTERM: {cmds:?}\n{node_log}");
}

/// `drive replay` into Cyclone DDS: the left camera's messages arrive byte
/// for byte as recorded, with the recorded stamps, at the recorded pace.
#[test]
fn replay_publishes_a_recording_as_recorded_into_cyclone_dds() {
    let _one = serial();
    let Some(py) = python() else {
        eprintln!("SKIPPED: DRIVE_PYTHON with cyclonedds and mcap-ros2-support is not available");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let run = root().join("data-fixtures/run-000-day-ccw.mcap");
    let result = dir.path().join("listen.json");
    let domain = domain(77);
    let mut listener = Command::new(&py)
        .arg(root().join("tests/dds_car.py"))
        .args(["--listen"])
        .arg(&run)
        .arg(&result)
        .args([&domain, "12"])
        .env("CYCLONEDDS_URI", format!("file://{}", root().join("../shared/dds/cyclonedds-lo.xml").display()))
        .spawn()
        .unwrap();
    let ready = PathBuf::from(format!("{}.ready", result.display()));
    while !ready.exists() && listener.try_wait().unwrap().is_none() {
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = Command::new(env!("CARGO_BIN_EXE_drive"))
        .arg("replay")
        .arg(&run)
        .args(["--domain", &domain, "--dds-interface", "lo", "--topics", "/camera/left/image_raw/compressed", "--delay", "2"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(listener.wait().unwrap().success());
    let got: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    let (received, recorded) = (got["received"].as_array().unwrap(), got["recorded"].as_object().unwrap());
    assert!(received.len() >= recorded.len() - 2, "{} of {} frames arrived", received.len(), recorded.len());
    for m in received {
        let want = recorded.get(&m["stamp_ns"].as_u64().unwrap().to_string()).expect("a stamp the recording has");
        assert_eq!(&m["data"], want, "frame {} changed on the way", m["stamp_ns"]);
    }
    // At the recorded pace: 180 frames at 30 Hz take about 6 s.
    let at = |m: &serde_json::Value| m["at"].as_f64().unwrap();
    let (span, stamps) = (at(received.last().unwrap()) - at(&received[0]), (received.last().unwrap()["stamp_ns"].as_u64().unwrap() - received[0]["stamp_ns"].as_u64().unwrap()) as f64 / 1e9);
    assert!((span - stamps).abs() < 0.5, "played {span:.2} s of a {stamps:.2} s recording");
}

/// `drive sim --ros` is a car on the graph: with `drive pilot` in another
/// process the net drives the built-in track across DDS in real time, as
/// far as in-process `drive sim` takes it on the same trial.
#[test]
fn sim_ros_and_pilot_close_the_loop_across_dds() {
    let _one = serial();
    let domain = domain(113);
    let mut node = Command::new(env!("CARGO_BIN_EXE_drive"))
        .args(["pilot", "--checkpoint"])
        .arg(root().join("models/fcn"))
        .args(["--domain", &domain, "--dds-interface", "lo"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let sim = |extra: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_drive"))
            .args(["--threads", "1", "sim", "--trials", "1", "--direction", "ccw", "--seconds", "12", "--no-baselines", "--json"])
            .args(extra)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let over_dds = sim(&["--ros", "--domain", &domain, "--dds-interface", "lo"]);
    // SAFETY: signalling our own child.
    unsafe { libc::kill(node.id() as i32, libc::SIGINT) };
    let (ok, log) = wait_output(&mut node);
    assert!(ok, "{log}");
    let in_process = sim(&["--checkpoint", root().join("models/fcn").to_str().unwrap()]);
    let d = |v: &serde_json::Value| v["distance_m"].as_f64().unwrap();
    // 12 s at 10 commands a second, less the first half second and discovery.
    assert!(over_dds["commands_received"].as_u64().unwrap() >= 60, "{over_dds}\n{log}");
    // A loaded machine (CI runs tests beside each other) may cost a failure; not the drive.
    assert!(d(&over_dds) > 0.6 * d(&in_process), "over DDS {} m, in process {} m\n{over_dds}\n{log}", d(&over_dds), d(&in_process));
}

/// A camera topic published with another type than the node takes: after
/// 5 s of silence the node stops with an error naming the topic and both
/// types, rather than waiting without a word.
#[test]
fn a_mistyped_camera_topic_is_an_error_naming_both_types() {
    let _one = serial();
    let domain = domain(131);
    let run = root().join("data-fixtures/run-000-day-ccw.mcap");
    let mut replay = Command::new(env!("CARGO_BIN_EXE_drive"))
        .arg("replay")
        .arg(&run)
        .args(["--domain", &domain, "--dds-interface", "lo", "--loop", "--delay", "0", "--topics", "/camera/left/image_raw/compressed,/camera/right/image_raw/compressed"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_drive"))
        .args(["pilot", "--checkpoint"])
        .arg(root().join("models/fcn"))
        .args(["--domain", &domain, "--dds-interface", "lo", "--image-type", "raw"])
        .output()
        .unwrap();
    // SAFETY: signalling our own child.
    unsafe { libc::kill(replay.id() as i32, libc::SIGINT) };
    let _ = replay.wait();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("/camera/left/image_raw/compressed is published as sensor_msgs::msg::dds_::CompressedImage_")
            && err.contains("subscribes to it as sensor_msgs::msg::dds_::Image_"),
        "{err}"
    );
}
