//! Windows in seconds: at the built-in world's 30 Hz they are exactly the
//! windows counted in frames that the shipped nets and the committed tables
//! were trained on (every third frame in, every third frame's command out),
//! for recordings made as each built-in set makes its runs.

use drive::runs::config::{Builtin, DataConfig, load_data_config};
use drive::runs::index::RunIndex;
use drive::sim::cache::builtin_options;
use drive::sim::synth::synth;
use drive::topics::TopicMap;

/// The windows of a run as they were counted in frames before windows were
/// defined in seconds: every frame at least 15 frames into a segment and 33
/// before its end, inputs 3 frames apart, targets 3 frames apart.
fn frame_counted(index: &RunIndex) -> Vec<(u32, [u32; 6], [u32; 12])> {
    let mut out = Vec::new();
    for s in &index.segments {
        if s.len() > 15 + 33 {
            for e in s.start + 15..=s.end - 33 {
                let e = e as u32;
                out.push((e, std::array::from_fn(|k| e - 15 + 3 * k as u32), std::array::from_fn(|k| e + 3 * k as u32)));
            }
        }
    }
    out
}

#[test]
fn every_built_in_sets_windows_are_those_counted_in_frames() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    // The data settings the built-in sets are trained under: the default, and the presets' (tables, ship).
    let mut configs = vec![("default", DataConfig::default())];
    for c in ["configs/tables.toml", "configs/ship.toml", "configs/paper.toml"] {
        configs.push((c, load_data_config(&root.join(c)).unwrap()));
    }
    for set in [Builtin::Default, Builtin::Large] {
        let (name, mut opts) = builtin_options(set);
        // One short run per light condition of the set, made as its runs are.
        opts.runs = opts.conditions.len();
        opts.seconds = 12.0;
        let dir = tempfile::tempdir().unwrap();
        let runs = synth(&opts, dir.path(), false).unwrap();
        for run in &runs {
            for (cname, cfg) in &configs {
                let index = RunIndex::build(run, &TopicMap::default(), cfg).unwrap();
                let want = frame_counted(&index);
                assert!(!want.is_empty(), "{name} {}: no windows under {cname}", run.display());
                let got: Vec<(u32, [u32; 6], [u32; 12])> = index
                    .windows
                    .iter()
                    .map(|&e| {
                        let w = index.window(e).unwrap();
                        (e, w.inputs, w.targets)
                    })
                    .collect();
                assert_eq!(got, want, "{name} {} under {cname}", run.display());
                // The targets read at the steps' times are the target frames' commands.
                for &e in &index.windows {
                    let w = index.window(e).unwrap();
                    let frames: Vec<[f32; 2]> = w.targets.iter().map(|&f| [index.frames[f as usize].steering, index.frames[f as usize].motor]).collect();
                    assert_eq!(index.targets_of(&w).to_vec(), frames, "{name} {} under {cname}, window {e}", run.display());
                }
            }
        }
    }
}

fn at_fps(base: &drive::sim::SynthOptions, fps: u32) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let f = synth(&drive::sim::SynthOptions { fps, ..base.clone() }, dir.path(), false).unwrap().remove(0);
    (dir, f)
}

#[test]
fn a_drive_recorded_at_15_25_and_60_hz_windows_the_same_times_as_at_30() {
    let base = drive::sim::SynthOptions { runs: 1, seconds: 12.0, seed: 9, conditions: vec![drive::sim::Condition::Day], ..Default::default() };
    let cfg = DataConfig::default();
    let (_d30, f30) = at_fps(&base, 30);
    let i30 = RunIndex::build(&f30, &TopicMap::default(), &cfg).unwrap();
    let t = |i: &RunIndex, f: u32| i.frames[f as usize].t_ns as i64;
    for fps in [15u32, 25, 60] {
        let (_d, f) = at_fps(&base, fps);
        let i = RunIndex::build(&f, &TopicMap::default(), &cfg).unwrap();
        assert!((1.0 / i.period_s - fps as f64).abs() < 0.01, "{fps} Hz recorded at {} Hz", 1.0 / i.period_s);
        let period = 1_000_000_000 / fps as i64;
        // The same drive: where a frame of each rate falls on one instant, the controls agree.
        let at30: std::collections::HashMap<u64, (f32, f32)> = i30.frames.iter().map(|f| (f.t_ns, (f.steering, f.motor))).collect();
        let shared: Vec<_> = i.frames.iter().filter_map(|f| Some(((f.steering, f.motor), *at30.get(&f.t_ns)?))).collect();
        assert!(shared.len() >= 12 && shared.iter().all(|(a, b)| a == b), "{fps} Hz: {} shared instants", shared.len());
        // The windows cover the same stretch of the drive and each spans 1.6 s.
        let (first, last) = (i.windows[0], *i.windows.last().unwrap());
        assert!((t(&i, first) - t(&i30, i30.windows[0])).abs() <= period, "{fps} Hz: first window");
        assert!((t(&i, last) - t(&i30, *i30.windows.last().unwrap())).abs() <= period, "{fps} Hz: last window");
        for &e in &i.windows {
            let w = i.window(e).unwrap();
            let span = t(&i, w.targets[11]) - t(&i, w.inputs[0]);
            assert!((span - 1_600_000_000).abs() <= period, "{fps} Hz, window {e}: {span} ns");
            // Each target is the command in force k * 0.1 s after the newest
            // frame: that of the last 30 Hz frame (a tick) at or before then.
            for (k, got) in i.targets_of(&w).iter().enumerate() {
                let at = t(&i, e) as u64 + k as u64 * 100_000_000;
                let tick = &i30.frames[i30.frames.partition_point(|f| f.t_ns <= at) - 1];
                assert_eq!(*got, [tick.steering, tick.motor], "{fps} Hz, window {e}, step {k}");
            }
        }
        // One window per camera frame of the driving stretch: about fps / 30 as many.
        let ratio = i.windows.len() as f64 / i30.windows.len() as f64;
        assert!((ratio - fps as f64 / 30.0).abs() < 0.05, "{fps} Hz: {} windows against {} at 30 Hz", i.windows.len(), i30.windows.len());
    }
}

#[test]
fn sim_drives_a_net_with_a_camera_at_another_rate() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let run = |fps: &str| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_drive"))
            .args(["--threads", "2", "sim", "--checkpoint"])
            .arg(root.join("models/fcn"))
            .args(["--trials", "1", "--direction", "ccw", "--seconds", "20", "--no-baselines", "--json", "--fps", fps])
            .output()
            .unwrap();
        (out.status.success(), String::from_utf8_lossy(&out.stdout).to_string(), String::from_utf8_lossy(&out.stderr).to_string())
    };
    for fps in ["25", "60"] {
        let (ok, js, err) = run(fps);
        assert!(ok, "{err}");
        let v: serde_json::Value = serde_json::from_str(&js).unwrap();
        assert!(v["distance_m"].as_f64().unwrap() > 10.0, "at {fps} Hz the net hardly drove: {v}");
    }
    let (ok, _, err) = run("5");
    assert!(!ok && err.contains("--fps 5"), "{err}");
}
