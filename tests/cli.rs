//! The binary as a user meets it.

use std::process::Command;

fn drive(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_drive")).args(args).output().expect("running drive");
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

#[test]
fn help_lists_every_subcommand() {
    let (ok, out, _) = drive(&["--help"]);
    assert!(ok);
    for cmd in ["models", "bench", "synth", "inspect", "train", "eval", "sim", "export", "predict", "dagger"] {
        assert!(out.lines().any(|l| l.trim_start().starts_with(cmd)), "--help lacks {cmd}:\n{out}");
    }
}

#[test]
fn models_json_has_the_four_exact_counts() {
    let (ok, out, err) = drive(&["models", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let got: Vec<(String, u64)> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["name"].as_str().unwrap().to_string(), m["params"].as_u64().unwrap()))
        .collect();
    let want = [("fcn", 91_044), ("squeezefcn", 99_912), ("frfcn", 121_054), ("nvidia", 372_022)];
    assert_eq!(got, want.map(|(n, p)| (n.to_string(), p)).to_vec());
}

#[test]
fn models_table_is_readable() {
    let (ok, out, _) = drive(&["models"]);
    assert!(ok);
    assert!(out.contains("F-RFCN") && out.contains("121054"), "{out}");
}

#[test]
fn bench_frfcn_json_reports_both_rates_and_threads() {
    let (ok, out, err) = drive(&["bench", "--model", "frfcn", "--threads", "2", "--iters", "2", "--warmup", "1", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["model"], "frfcn");
    assert_eq!(v["threads"], 2);
    // Both rates measured, and consistent with their medians. Which is faster
    // is a benchmark's to say (docs/bench.md): two iterations on a loaded
    // CI machine once timed streaming below the windowed rate.
    for (rate, ms) in [("fps", "median_ms"), ("streaming_fps", "streaming_median_ms")] {
        let (r, m) = (v[rate].as_f64().unwrap(), v[ms].as_f64().unwrap());
        assert!(r.is_finite() && r > 0.0 && (r * m / 1000.0 - 1.0).abs() < 1e-6, "{rate} is not 1000 / {ms}: {v}");
    }
}

#[test]
fn bench_rejects_an_unknown_model() {
    let (ok, _, err) = drive(&["bench", "--model", "resnet"]);
    assert!(!ok);
    assert!(err.contains("resnet") && err.contains("frfcn"), "{err}");
}

#[test]
fn sim_without_a_checkpoint_fails_clearly() {
    let (ok, _, err) = drive(&["sim", "--checkpoint", "no/such/checkpoint", "--trials", "1", "--seconds", "2"]);
    assert!(!ok);
    assert!(err.contains("no/such/checkpoint") && err.contains("not a drive checkpoint"), "{err}");
}

fn real(name: &str) -> String {
    format!("{}/../shared/data/real/{name}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn inspect_reports_the_real_rosbag2_file() {
    let (ok, out, err) = drive(&["inspect", &real("rosbag2_humble_sensors.mcap")]);
    assert!(ok, "{err}");
    assert!(out.contains("194 messages on 32 channels"), "{out}");
    let line = |topic: &str| out.lines().find(|l| l.trim_start().starts_with(topic)).unwrap_or_else(|| panic!("no {topic}:\n{out}")).to_string();
    assert!(line("/compressed_image").contains("640x480 jpeg (361069 bytes)"));
    assert!(line("/image ").contains("640x480 raw rgb8 step 1920"));
    assert!(out.contains("training: not usable") && out.contains("no left camera topic"));
}

#[test]
fn inspect_json_covers_every_shared_file_and_the_fixtures() {
    for path in [format!("{}/../shared/data/real", env!("CARGO_MANIFEST_DIR")), format!("{}/data-fixtures", env!("CARGO_MANIFEST_DIR"))] {
        let (ok, out, err) = drive(&["inspect", &path, "--json"]);
        assert!(ok, "{err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        let files = v.as_array().unwrap();
        assert!(files.len() >= 3, "{out}");
        for f in files {
            assert!(f["channels"].as_u64().unwrap() > 0, "{f}");
        }
        if path.ends_with("data-fixtures") {
            let day = files.iter().find(|f| f["path"].as_str().unwrap().ends_with("run-000-day-ccw.mcap")).unwrap();
            assert_eq!(day["training"]["Ok"]["windows"], 102);
            let cut = files.iter().find(|f| f["path"].as_str().unwrap().contains("truncated")).unwrap();
            assert_eq!(cut["complete"], false);
            assert!(cut["problems"][0].as_str().unwrap().contains("truncated"));
        }
    }
}

#[test]
fn inspect_of_a_non_mcap_file_fails_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.mcap");
    std::fs::write(&p, "not mcap").unwrap();
    let (ok, out, err) = drive(&["inspect", p.to_str().unwrap()]);
    assert!(!ok);
    assert!(out.contains("not an MCAP file") && err.contains("1 of 1 file(s) could not be read"), "{out}\n{err}");
    let (ok, _, err) = drive(&["inspect", "/nonexistent/place"]);
    assert!(!ok && err.contains("no such file or folder"), "{err}");
}

#[test]
fn train_from_the_command_line_then_resume_errors_are_clear() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t");
    let data = format!("{}/data-fixtures", env!("CARGO_MANIFEST_DIR"));
    let args = ["train", "--model", "nvidia", "--data", &data, "--epochs", "1", "--samples-per-epoch", "16", "--out", out.to_str().unwrap()];
    let (ok, stdout, err) = drive(&args);
    assert!(ok, "{err}");
    assert!(stdout.contains("min validation loss") && stdout.contains("mean-prediction loss"), "{stdout}");
    assert!(err.contains("epoch    1"), "{err}");
    let (ok, _, err) = drive(&args);
    assert!(!ok && err.contains("--resume"), "{err}");
    // Resumed with a larger budget, it says where it picks up.
    let mut more = args.to_vec();
    more[6] = "2";
    more.push("--resume");
    let (ok, _, err) = drive(&more);
    assert!(ok, "{err}");
    assert!(err.contains("resuming at epoch 2 of 2: 1 epochs done") && err.contains("epoch    2"), "{err}");
    let fresh = dir.path().join("none");
    let (ok, _, err) = drive(&["train", "--model", "fcn", "--data", &data, "--resume", "--out", fresh.to_str().unwrap()]);
    assert!(!ok && err.contains("no checkpoint to resume from"), "{err}");
    let (ok, _, err) = drive(&["train", "--model", "fcn", "--data", "/nonexistent", "--out", fresh.to_str().unwrap()]);
    assert!(!ok && err.contains("/nonexistent"), "{err}");
}

#[test]
fn training_gives_the_same_losses_on_every_run_at_one_and_two_threads() {
    // F-RFCN's per-frame convolutions have the most images a batch: a
    // weight gradient summed in an order that follows work stealing made
    // two runs at two threads train different weights.
    let dir = tempfile::tempdir().unwrap();
    let data = format!("{}/data-fixtures", env!("CARGO_MANIFEST_DIR"));
    let losses = |threads: &str, name: &str| {
        let out = dir.path().join(name);
        let (ok, _, err) = drive(&["--threads", threads, "train", "--model", "frfcn", "--data", &data, "--epochs", "2", "--samples-per-epoch", "64", "--out", out.to_str().unwrap()]);
        assert!(ok, "{err}");
        let metrics = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
        // Every loss in full (f64) precision, epoch by epoch.
        let lines: Vec<String> = metrics
            .lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).unwrap();
                format!("{} {} {}", v["epoch"], v["train_loss"], v["val_loss"])
            })
            .collect();
        assert_eq!(lines.len(), 2, "{metrics}");
        lines
    };
    let two = losses("2", "a");
    assert_eq!(losses("2", "b"), two, "two runs at two threads");
    assert_eq!(losses("1", "c"), two, "one thread against two");
}

#[test]
fn a_config_cannot_change_the_window_the_nets_take() {
    // frames_in = 8 once reached the first convolution and panicked there.
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[data]\nframes_in = 8\n").unwrap();
    let data = format!("{}/data-fixtures", env!("CARGO_MANIFEST_DIR"));
    let out = dir.path().join("t");
    for cmd in [&["train", "--model", "fcn"][..], &["eval", "--models", "fcn"]] {
        let rest = ["--data", &data, "--config", cfg.to_str().unwrap(), "--epochs", "1", "--out", out.to_str().unwrap()];
        let (ok, _, err) = drive(&[cmd, &rest[..]].concat());
        assert!(!ok && err.contains("bad.toml") && err.contains("frames_in = 8") && !err.contains("panicked"), "{cmd:?}: {err}");
    }
    let (ok, _, err) = drive(&["inspect", &data, "--config", cfg.to_str().unwrap()]);
    assert!(!ok && err.contains("frames_in = 8"), "{err}");
    assert!(!out.exists());
}

#[test]
fn a_trained_checkpoint_carries_its_topic_map_into_the_export() {
    let dir = tempfile::tempdir().unwrap();
    // The built-in map with another steering range: the export must use this one.
    let map = drive::topics::DEFAULT_TOML.replacen("min = 0.0", "min = -1.0", 1).replacen("max = 99.0", "max = 100.0", 1);
    let topics = dir.path().join("topics.toml");
    std::fs::write(&topics, &map).unwrap();
    let out = dir.path().join("t");
    let data = format!("{}/data-fixtures", env!("CARGO_MANIFEST_DIR"));
    let (ok, _, err) = drive(&[
        "train", "--model", "nvidia", "--data", &data, "--topics", topics.to_str().unwrap(), "--epochs", "1", "--samples-per-epoch", "8",
        "--out", out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("best/model.json")).unwrap()).unwrap();
    assert_eq!(meta["topics"]["steering"]["min"], -1.0);
    std::fs::remove_file(&topics).unwrap(); // the checkpoint must not need the file any more
    let onnx = dir.path().join("n.onnx");
    let (ok, stdout, err) = drive(&["export", "--checkpoint", out.join("best").to_str().unwrap(), "--onnx", onnx.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(stdout.contains("steering = -1 + command * (100 - -1)"), "{stdout}");
}

#[test]
fn a_bad_learning_rate_or_schedule_on_the_command_line_is_refused() {
    let (ok, _, err) = drive(&["train", "--model", "fcn", "--lr", "-0.001", "--out", "/nonexistent/never"]);
    assert!(!ok && err.contains("the training flags") && err.contains("lr must be a positive number"), "{err}");
    let (ok, _, err) = drive(&["train", "--model", "fcn", "--lr-schedule", "linear"]);
    assert!(!ok && err.contains("linear") && err.contains("cosine"), "{err}");
    let (ok, out, _) = drive(&["train", "--help"]);
    assert!(ok && out.contains("--lr-schedule") && out.contains("cosine"), "{out}");
}

#[test]
fn bench_layers_reports_every_step_against_the_measured_peak() {
    let (ok, out, err) = drive(&["--threads", "1", "bench", "--layers", "--model", "fcn,frfcn", "--iters", "2", "--warmup", "1", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for r in v.as_array().unwrap() {
        assert!(r["peak"]["gmacs_one"].as_f64().unwrap() > 0.0, "{r}");
        let layers = r["layers"].as_array().unwrap();
        let convs = layers.iter().filter(|l| l["step"].as_str().unwrap().starts_with("conv")).count();
        assert!(convs >= 5, "{r}");
        // The plan's per-step multiply-adds add up to the net's own count (drive models),
        // all of it for FCN, all but the LSTMs and head for F-RFCN.
        let steps: f64 = layers.iter().map(|l| l["mmacs"].as_f64().unwrap()).sum();
        let pass = r["pass_mmacs"].as_f64().unwrap();
        match r["model"].as_str().unwrap() {
            "fcn" => assert!((steps - pass).abs() < 0.01 * pass, "fcn: {steps} vs {pass}"),
            _ => assert!(steps < pass && steps > 0.9 * pass, "frfcn: {steps} vs {pass}"),
        }
        assert!(layers.iter().all(|l| l["gmacs"].is_null() == (l["mmacs"].as_f64().unwrap() == 0.0)), "{r}");
    }
    let (ok, _, err) = drive(&["bench", "--layers", "--stock"]);
    assert!(!ok && err.contains("--stock"), "{err}");
}

#[test]
fn bench_train_layers_takes_a_step_apart_at_one_thread_and_at_two() {
    let (ok, out, err) = drive(&["--threads", "2", "bench", "--train", "--layers", "--model", "fcn,frfcn", "--batch", "4", "--iters", "2", "--warmup", "1", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let reports = v.as_array().unwrap();
    let threads: Vec<u64> = reports.iter().map(|r| r["threads"].as_u64().unwrap()).collect();
    assert_eq!(threads, [1, 2, 1, 2], "each net at one thread, then at --threads");
    let (_, models, _) = drive(&["models", "--json"]);
    let models: serde_json::Value = serde_json::from_str(&models).unwrap();
    for r in reports {
        let name = r["model"].as_str().unwrap();
        let macs = models.as_array().unwrap().iter().find(|m| m["name"] == name).unwrap()["macs"].as_f64().unwrap() / 1e6;
        let layers = r["layers"].as_array().unwrap();
        let first = &layers[0];
        assert!(first["layer"].as_str().unwrap().starts_with("conv 36->") || name == "frfcn", "{first}");
        // The first convolution runs its forward and weight gradient kernels, no input gradient.
        assert_eq!(first["input_grad_ms"].as_f64().unwrap(), 0.0, "{first}");
        let first_fwd = first["mmacs"].as_f64().unwrap() / 2.0 / 4.0;
        let counted = r["mmacs_per_sample"].as_f64().unwrap();
        assert!((counted - (3.0 * macs - first_fwd)).abs() < 1e-6 * counted, "{name}: {counted} vs 3 x {macs} - {first_fwd}");
        // drive's kernels do all but burn's small fully connected layers.
        let kernels = r["kernel_mmacs_per_sample"].as_f64().unwrap();
        assert!(kernels <= counted * 1.0001 && kernels > 0.97 * counted, "{name}: kernels {kernels} of {counted}");
        if name == "frfcn" {
            assert!(layers.iter().any(|l| l["layer"].as_str().unwrap().starts_with("lstm")), "{r}");
        }
        // The parts share the mean step between them (burn's are what is left of each pass).
        let parts = r["parts"].as_array().unwrap();
        let sum: f64 = parts.iter().map(|p| p["ms"].as_f64().unwrap()).sum();
        let step = r["mean_step_ms"].as_f64().unwrap();
        assert!((sum - step).abs() < 0.02 * step, "{name}: parts {sum} ms of a {step} ms step");
        for want in ["forward kernels", "input gradient", "weight gradient", "layout conversions", "BatchNorm", "Adam", "loader hand-off", "burn's ops"] {
            assert!(parts.iter().any(|p| p["part"].as_str().unwrap().contains(want)), "{name}: no {want} in {parts:?}");
        }
        let peak = r["peak_share"].as_f64().unwrap();
        assert!(peak > 0.0 && peak < 2.0, "{name}: {peak}");
        // The memory-bound parts count their bytes: BatchNorm's forward
        // moves 3 x 4 bytes per element of its input, the layout
        // conversions at least the window's.
        assert!(r["bandwidth_gbs"].as_f64().unwrap() > 0.1, "{name}: {r}");
        let part = |want: &str| parts.iter().find(|p| p["part"].as_str().unwrap().contains(want)).unwrap_or_else(|| panic!("{name}: no {want}"));
        let window_mb = (4 * 36 * 94 * 168 * 4) as f64 / 1e6;
        assert!(part("layout conversions, forward")["mb"].as_f64().unwrap() >= window_mb, "{name}: {parts:?}");
        let bn = part("BatchNorm, forward");
        assert!(bn["mb"].as_f64().unwrap() > 0.0 && bn["gbs"].as_f64().unwrap() > 0.0, "{name}: {bn}");
        assert!(part("convolutions, forward kernels")["mb"].as_f64().unwrap() == 0.0, "{name}: kernels count multiply-adds, not bytes");
        let (compute, memory) = (r["compute_floor_ms"].as_f64().unwrap(), r["memory_floor_ms"].as_f64().unwrap());
        assert!(compute > 0.0 && memory > 0.0, "{name}: floors {compute} and {memory} ms");
        // At the peak itself the counted multiply-adds take the floor's time.
        let want = r["mmacs_per_sample"].as_f64().unwrap() * 4.0 / r["peak_gmacs"].as_f64().unwrap();
        assert!((compute - want).abs() < 1e-6 * want, "{name}: {compute} vs {want}");
        // The kernels' own time is the sum of their parts' rows, and with
        // nothing else in the step its share can only be higher.
        let kernel_ms = r["kernel_ms"].as_f64().unwrap();
        let rows: f64 = ["forward kernels", "input gradient kernels", "weight gradient kernels", "LSTMs, forward", "LSTMs, backward"]
            .iter()
            .filter_map(|w| parts.iter().find(|p| p["part"].as_str().unwrap().contains(w)))
            .map(|p| p["ms"].as_f64().unwrap())
            .sum();
        assert!((kernel_ms - rows).abs() < 1e-6 * kernel_ms.max(1.0), "{name}: kernels {kernel_ms} ms vs rows {rows}");
        let bound = r["kernel_bound_share"].as_f64().unwrap();
        let want = counted * 4.0 / kernel_ms / r["peak_gmacs"].as_f64().unwrap();
        assert!((bound - want).abs() < 1e-6 * want && bound > r["peak_share"].as_f64().unwrap(), "{name}: bound {bound} vs {want}, {r}");
    }
}
