//! `drive eval` and `drive sim` as a user runs them, on the fixture runs
//! and the built-in track: tables written and reused, offline errors that
//! add up, closed-loop figures with the fields the issue names, a recorded
//! drive that reads back as a run, and the streaming F-RFCN pilot against
//! the windowed one.

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::tensor::Device;
use drive::models::{ModelConfig, ModelKind};
use drive::sim::car::Car;
use drive::sim::closed_loop::{Frames, Policy};
use drive::pilot::{Engine, Pilot};
use drive::sim::pilot::NetPilot;
use drive::sim::synth::{StereoRenderer, SynthOptions, simulate};

fn drive(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_drive")).args(args).output().expect("running drive");
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

fn fixtures() -> String {
    format!("{}/data-fixtures", env!("CARGO_MANIFEST_DIR"))
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Trains two nets briefly on the fixtures through `drive eval` and returns the output folder.
fn small_eval(out: &Path) -> (bool, String, String) {
    drive(&[
        "--threads", "2", "eval", "--data", &fixtures(), "--models", "fcn,nvidia", "--epochs", "3", "--samples-per-epoch", "16",
        "--sim-trials", "1", "--sim-seconds", "4", "--out", s(out),
    ])
}

#[test]
fn eval_writes_the_table_reuses_runs_and_refuses_a_changed_setup() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ev");
    let (ok, stdout, err) = small_eval(&out);
    assert!(ok, "{err}");
    for row in ["r_div", "sigma_r,div", "min l", "epochs", "parameters", "91044", "372022", "Table 1"] {
        assert!(stdout.contains(row), "table lacks {row}:\n{stdout}");
    }
    for f in ["report.md", "report.json", "loss.png", "fcn/seed1/summary.json", "nvidia/seed1/best/weights.bpk"] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["models"], serde_json::json!(["fcn", "nvidia"]));
    // The table's min loss is the minimum of the run's own validation curve.
    let metrics = std::fs::read_to_string(out.join("fcn/seed1/metrics.csv")).unwrap();
    let min = metrics.lines().skip(1).map(|l| l.split(',').nth(2).unwrap().parse::<f64>().unwrap()).fold(f64::MAX, f64::min);
    let fcn_min = report["table"]["min_loss"]["fcn"]["mean"].as_f64().unwrap();
    assert_eq!(report["best"]["params"], "fcn");
    assert!((fcn_min - min).abs() < 1e-6 * min.max(1e-9) + 1e-9, "report {fcn_min} vs metrics.csv {min}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("| parameters | **91044** | 372022 |"), "{md}");

    // Table 3: each net's best checkpoint drove both passes, beside the baselines.
    assert!(stdout.contains("Table 3 (closed loop, 1 tracks x 2 directions x 4 s") && stdout.contains("mixed pass"), "{stdout}");
    assert!(md.contains("## Table 3: closed loop") && md.contains("| straight (motor 64) |"), "{md}");
    for f in ["closed-loop/day/fcn-seed1.json", "closed-loop/mixed/nvidia-seed1.json", "closed-loop/day/expert.json"] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let t3 = &report["closed_loop"]["passes"][0];
    assert_eq!(t3["nets"]["fcn"]["per_seed"][0][1]["trials"], 2, "{t3}");
    assert_eq!(err.matches("closed loop, day pass").count(), 2, "{err}");

    // Same command again: both runs and all drives are reused, the report is the same.
    let (ok, again, err) = small_eval(&out);
    assert!(ok, "{err}");
    assert_eq!(err.matches("reusing the finished run").count(), 2, "{err}");
    assert!(!err.contains("closed loop, day pass"), "drove again:\n{err}");
    assert_eq!(again, stdout);

    // A different setup in the same folder is refused, naming what changed.
    let (ok, _, err) = drive(&["eval", "--data", &fixtures(), "--models", "fcn", "--epochs", "3", "--samples-per-epoch", "8", "--out", s(&out)]);
    assert!(!ok);
    assert!(err.contains("samples_per_epoch: 16 -> 8"), "{err}");

    // Offline errors of one of those checkpoints: the MSE is the mean of the per-step squared errors.
    let ck = out.join("fcn/seed1/best");
    let png = dir.path().join("tub.png");
    let (ok, js, err) = drive(&["eval", "--checkpoint", s(&ck), "--data", &fixtures(), "--json", "--plot", s(&png)]);
    assert!(ok, "{err}");
    let r: serde_json::Value = serde_json::from_str(&js).unwrap();
    assert!(r["windows"].as_u64().unwrap() > 10, "{r}");
    assert_eq!(r["runs"].as_array().unwrap().len(), 1, "one of the two fixture runs is held out: {r}");
    assert!(r["held_out"].as_str().unwrap().contains("validation runs"));
    for who in ["net", "mean_baseline"] {
        let e = &r[who];
        let steps = e["per_step"].as_array().unwrap();
        assert_eq!(steps.len(), 12);
        let mse: f64 = steps
            .iter()
            .map(|x| (x["rmse_steering"].as_f64().unwrap().powi(2) + x["rmse_motor"].as_f64().unwrap().powi(2)) / 2.0)
            .sum::<f64>()
            / 12.0;
        assert!((mse - e["mse"].as_f64().unwrap()).abs() < 1e-9, "{who}: {mse} vs {}", e["mse"]);
        assert!(e["step0"]["mae_steering"].as_f64().unwrap() <= e["step0"]["rmse_steering"].as_f64().unwrap() + 1e-12);
    }
    assert!(png.is_file());

    // Without --data the checkpoint's saved scoring facts (held-out runs,
    // training mean) give the same figures, without reading the training runs.
    let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(ck.join("model.json")).unwrap()).unwrap();
    let held = &meta["scoring"]["held_out"];
    assert_eq!(held["kind"], "files", "{meta}");
    assert_eq!(held["paths"].as_array().unwrap().len(), 1, "{meta}");
    assert_eq!(meta["scoring"]["mean_targets"].as_array().unwrap().len(), 24, "{meta}");
    let (ok, fast, err) = drive(&["eval", "--checkpoint", s(&ck), "--json"]);
    assert!(ok, "{err}");
    assert!(!err.contains("predates"), "{err}");
    let f: serde_json::Value = serde_json::from_str(&fast).unwrap();
    let same = |a: &serde_json::Value, b: &serde_json::Value| {
        assert_eq!(a["runs"], b["runs"]);
        assert_eq!(a["windows"], b["windows"]);
        for who in ["net", "mean_baseline"] {
            let (x, y) = (a[who]["mse"].as_f64().unwrap(), b[who]["mse"].as_f64().unwrap());
            assert!((x - y).abs() <= 1e-9 * x.max(1e-12), "{who}: {x} vs {y}");
        }
    };
    same(&r, &f);
    // A checkpoint from before the scoring facts still scores, the slow way, and says why.
    let old = dir.path().join("old");
    std::fs::create_dir_all(&old).unwrap();
    for e in std::fs::read_dir(&ck).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), old.join(e.file_name())).unwrap();
    }
    let mut m = meta.clone();
    m.as_object_mut().unwrap().remove("scoring");
    std::fs::write(old.join("model.json"), serde_json::to_string_pretty(&m).unwrap()).unwrap();
    let (ok, slow, err) = drive(&["eval", "--checkpoint", s(&old), "--json"]);
    assert!(ok, "{err}");
    assert!(err.contains("predates the scoring facts"), "{err}");
    same(&r, &serde_json::from_str(&slow).unwrap());
}

fn untrained_checkpoint(dir: &Path, kind: ModelKind) -> PathBuf {
    let dev = Device::flex();
    let cfg = ModelConfig::new(kind);
    let net = cfg.init(&dev);
    let ck = dir.join(kind.name());
    drive::checkpoint::save(&ck, &net, &drive::checkpoint::Meta::new(&net, cfg, serde_json::json!({}))).unwrap();
    ck
}

#[test]
fn sim_json_has_the_table_3_fields_and_the_baselines() {
    let dir = tempfile::tempdir().unwrap();
    let ck = untrained_checkpoint(dir.path(), ModelKind::Nvidia);
    let rec = dir.path().join("drive.mcap");
    let (ok, out, err) = drive(&[
        "--threads", "2", "sim", "--checkpoint", s(&ck), "--trials", "1", "--direction", "ccw", "--seconds", "4", "--json", "--record", s(&rec),
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for k in ["autonomy", "time_to_failure_s", "distance_to_failure_m", "failures", "time_s", "distance_m", "trials"] {
        assert!(v.get(k).is_some(), "missing {k}: {v}");
    }
    assert_eq!(v["model"], "nvidia");
    assert!((v["time_s"].as_f64().unwrap() - 4.0).abs() < 1e-6);
    let n = v["failures"].as_u64().unwrap() as f64;
    let want = (4.0 - 6.0 * n) / 4.0;
    assert!((v["autonomy"].as_f64().unwrap() - want).abs() < 1e-9, "{v}");
    assert_eq!(v["baselines"]["expert"]["failures"], 0, "{v}");
    assert!(v["baselines"]["straight"]["distance_m"].as_f64().unwrap() > 1.0, "{v}");

    // The recording is a run like any synth run: 30 Hz stereo, 4 s.
    let (ok, out, err) = drive(&["inspect", "--json", s(&rec)]);
    assert!(ok, "{err}");
    let i: serde_json::Value = serde_json::from_str(&out).unwrap();
    let topics = i[0]["topics"].as_array().unwrap();
    for t in ["/camera/left/image_raw/compressed", "/camera/right/image_raw/compressed", "/car/steering", "/car/motor", "/car/mode"] {
        let found = topics.iter().find(|x| x["topic"] == t).unwrap_or_else(|| panic!("no {t} in {i}"));
        assert_eq!(found["count"], 120, "{t}");
    }
    assert_eq!(i[0]["complete"], true);
}

#[test]
fn sim_text_output_compares_the_policies() {
    let (ok, out, err) = drive(&["sim", "--trials", "1", "--seconds", "20"]);
    assert!(ok, "{err}");
    assert!(out.contains("expert") && out.contains("straight") && out.contains("autonomy"), "{out}");
}

/// Frames of the expert's drive at 10 FPS, as a pilot sees them.
fn expert_frames(n: usize) -> Vec<(Car, Frames)> {
    let spec = SynthOptions { seconds: 4.0, ..SynthOptions::default() }.run(0);
    let scene = spec.scene();
    let ticks = simulate(&spec, &scene);
    let r = StereoRenderer::new(spec.rig);
    ticks
        .iter()
        .enumerate()
        .skip(30)
        .step_by(3)
        .take(n)
        .map(|(k, t)| {
            let [l, rr] = r.render(&scene, &t.car, t.t, k as u64);
            (t.car, Frames { left: l, right: rr, width: spec.rig.width, height: spec.rig.height, stamp_ns: None, jpeg: [Vec::new(), Vec::new()] })
        })
        .collect()
}

#[test]
fn streaming_frfcn_pilot_sends_the_windowed_commands() {
    let dev = Device::flex();
    let net = ModelConfig::new(ModelKind::Frfcn).init(&dev);
    // The car's way (plan, streaming) against burn's own windowed forward.
    let mut stream = NetPilot::new("frfcn", Pilot::new(&net, NetPilot::units(), &Engine::Plan { threads: 2 }).unwrap());
    let mut window = NetPilot::new("frfcn", Pilot::windowed(&net, NetPilot::units(), &Engine::Burn(dev.clone())).unwrap());
    let track = drive::sim::track::Track::generate(1, drive::sim::track::Shape::Oval, false);
    let frames = expert_frames(9);
    let mut sent = 0;
    for (i, (car, f)) in frames.iter().enumerate() {
        let k = 3 * i as u64;
        assert!(!stream.looks(k + 1) && stream.looks(k), "looks at 10 Hz only");
        let a = stream.act(k, car, &track, Some(f)).unwrap();
        let b = window.act(k, car, &track, Some(f)).unwrap();
        // Nothing until six frames (0.5 s) are in.
        assert_eq!(a.is_some(), i >= 5, "frame {i}");
        if let (Some(a), Some(b)) = (a, b) {
            assert!((a.0 - b.0).abs() < 1e-3 && (a.1 - b.1).abs() < 1e-3, "frame {i}: {a:?} vs {b:?}");
            sent += 1;
        } else {
            assert_eq!(a, b);
        }
    }
    assert_eq!(sent, 4);
    // After a reset (the car was put back), it waits for six new frames again.
    stream.reset();
    let (car, f) = &frames[0];
    assert_eq!(stream.act(0, car, &track, Some(f)).unwrap(), None);
}

#[test]
fn tables_train_both_samplings_stop_on_patience_and_check_the_claims() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tables");
    let (ok, stdout, err) = drive(&[
        "--threads", "2", "eval", "--tables", "--data", &fixtures(), "--models", "frfcn,nvidia", "--seeds", "2", "--epochs", "4",
        "--samples-per-epoch", "8", "--patience", "1", "--sparse-epochs", "3", "--sim-trials", "1", "--sim-seconds", "4", "--out", s(&out),
    ]);
    assert!(ok, "{err}");
    assert!(stdout.contains("Table 1 (full sampling)") && stdout.contains("Table 2 (sparse sampling") && stdout.contains("Table 3"), "{stdout}");
    assert!(stdout.contains("The paper's claims at these seeds"), "{stdout}");
    for f in ["report.md", "report.json", "full/report.md", "sparse/report.md", "full/frfcn/seed2/best/weights.bpk", "sparse/nvidia/seed1/summary.json", "full/closed-loop/day/frfcn-seed2.json"] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    // Sparse runs drive nothing: Table 3 is over the full-sampling nets.
    assert!(!out.join("sparse/closed-loop").exists());
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(r["sparse"]["sparse"], 0.1);
    assert_eq!((r["full"]["epochs"].as_u64(), r["sparse"]["epochs"].as_u64()), (Some(4), Some(3)), "--sparse-epochs caps the sparse half only");
    let claims = r["claims"].as_array().unwrap();
    let tables: Vec<&str> = claims.iter().map(|c| c["table"].as_str().unwrap()).collect();
    assert!(tables.contains(&"1") && tables.contains(&"2") && tables.contains(&"3"), "{claims:?}");
    for c in claims {
        assert!(["reproduced", "not_reproduced", "not_distinguishable"].contains(&c["verdict"].as_str().unwrap()), "{c}");
    }
    // Patience 1: a run ends one epoch after its best, or at the cap (4, and 3
    // for the sparse half), where patience never starts for a net that did
    // not beat the mean predictor.
    let capped = |half: &str, cap: u64| r[half]["runs"].as_array().unwrap().iter().map(move |run| (run, cap));
    for (run, cap) in capped("full", 4).chain(capped("sparse", 3)) {
        let trained = run["epochs_trained"].as_u64().unwrap();
        let best = run["conv"]["min_epoch"].as_u64().unwrap();
        let stopped = run["stopped"].as_str().unwrap();
        if stopped.starts_with("patience") {
            assert_eq!(trained, best + 1, "{run}");
        } else {
            let unlearned = run["conv"]["min_loss"].as_f64().unwrap() >= run["mean_baseline_loss"].as_f64().unwrap();
            let why = if unlearned { "; patience never started, as no epoch beat predicting the training mean" } else { "" };
            assert_eq!((trained, stopped), (cap, format!("the epoch cap ({cap}){why}").as_str()), "{run}");
        }
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.starts_with("# drive eval: the paper's Tables 1, 2 and 3") && md.contains("](full/loss.png)") && md.contains("](sparse/loss.png)"), "{md}");
}

/// `--shard K/N` over one output folder: two shards at once train disjoint
/// slices without touching each other's trainings, and each drives its
/// own runs for Table 3; the final run without --shard finds all of them
/// done, trains and drives nothing, and writes the report. A shard skips
/// what another live process is training.
#[test]
fn shards_train_disjoint_slices_at_once_and_the_final_run_reports() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tables");
    let args = |shard: Option<&str>| -> Vec<String> {
        let mut v: Vec<String> = [
            "--threads", "1", "eval", "--tables", "--data", &fixtures(), "--models", "fcn,nvidia", "--seeds", "2", "--epochs", "2",
            "--samples-per-epoch", "8", "--sparse-epochs", "2", "--sim-trials", "1", "--sim-seconds", "2", "--out", s(&out),
        ]
        .iter()
        .map(|x| x.to_string())
        .collect();
        if let Some(k) = shard {
            v.extend(["--shard".to_string(), k.to_string()]);
        }
        v
    };
    let spawn = |shard: &str| Command::new(env!("CARGO_BIN_EXE_drive")).args(args(Some(shard))).output();
    let (a, b) = std::thread::scope(|sc| {
        let a = sc.spawn(|| spawn("1/2").unwrap());
        let b = sc.spawn(|| spawn("2/2").unwrap());
        (a.join().unwrap(), b.join().unwrap())
    });
    for o in [&a, &b] {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(String::from_utf8_lossy(&o.stdout).contains("this shard's 4 of the 8 trainings are done"), "{}", String::from_utf8_lossy(&o.stdout));
    }
    // 8 trainings (2 nets x 2 seeds x 2 samplings), each trained by exactly one shard, none locked any more.
    let (ea, eb) = (String::from_utf8_lossy(&a.stderr), String::from_utf8_lossy(&b.stderr));
    let mut trained = 0;
    for half in ["full", "sparse"] {
        for net in ["fcn", "nvidia"] {
            for seed in [1, 2] {
                let d = out.join(half).join(net).join(format!("seed{seed}"));
                assert!(d.join("summary.json").is_file() && !d.join(".lock").exists(), "{}", d.display());
                let tag = format!("{net} seed {seed}: training {}", d.display());
                assert!(ea.contains(&tag) != eb.contains(&tag), "{tag}: trained by {} shards", usize::from(ea.contains(&tag)) + usize::from(eb.contains(&tag)));
                trained += 1;
            }
        }
    }
    assert_eq!(trained, 8);
    assert!(!out.join("report.md").exists(), "a shard wrote the report");
    // Table 3's drives of the full half's runs, each by the shard that trained it.
    for pass in ["day", "mixed"] {
        for net in ["fcn", "nvidia"] {
            for seed in [1, 2] {
                assert!(out.join(format!("full/closed-loop/{pass}/{net}-seed{seed}.json")).is_file(), "{pass} {net} seed {seed}");
                let tag = format!("{pass} pass: {net} seed {seed} drives");
                assert!(ea.contains(&tag) != eb.contains(&tag), "{tag}: driven by {} shards", usize::from(ea.contains(&tag)) + usize::from(eb.contains(&tag)));
            }
        }
    }
    // `--report` over more seeds than were trained: nothing trained or
    // driven, no report, a failing status and the missing seed's trainings
    // and drives named.
    let mut more = args(None);
    more.push("--report".into());
    let seeds = more.iter().position(|a| a == "--seeds").unwrap() + 1;
    more[seeds] = "3".into();
    let (ok, _, err) = drive(&more.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!ok && !out.join("report.md").exists(), "{err}");
    assert!(err.contains("4 training(s) or drive(s) not done") && err.contains("full/fcn/seed3: not started") && err.contains("sparse/nvidia/seed3: not started"), "{err}");
    assert!(!err.contains(": training ") && !err.contains(" drives "), "--report trained or drove: {err}");
    // The final run, with the output folder spelled relative to another
    // working directory: the shards' trainings and drives are reused, not
    // redone (drives are keyed by the checkpoint's content, not its path).
    let mut relative = args(None);
    let o = relative.iter().position(|a| a == "--out").unwrap() + 1;
    relative[o] = "tables".into();
    let final_run = Command::new(env!("CARGO_BIN_EXE_drive")).args(&relative).current_dir(dir.path()).output().unwrap();
    let (ok, stdout, err) = (final_run.status.success(), String::from_utf8_lossy(&final_run.stdout).to_string(), String::from_utf8_lossy(&final_run.stderr).to_string());
    assert!(ok, "{err}");
    assert!(!err.contains(": training ") && !err.contains(" drives "), "the final run trained or drove again: {err}");
    assert_eq!(err.matches("reusing the finished run").count(), 8, "{err}");
    assert!(stdout.contains("Table 1 (full sampling)") && out.join("report.md").is_file(), "{stdout}");
    // A training folder locked by a live process (pid 1): a shard skips it
    // and goes on with the rest of its slice, so two processes can share a
    // slice; a run without --shard, which needs every training, refuses,
    // naming the lock.
    let d = out.join("full/fcn/seed1");
    std::fs::write(d.join(".lock"), format!("{} 1", std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default().trim())).unwrap();
    let (ok, stdout, err) = drive(&args(Some("1/2")).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(ok, "{err}");
    assert!(err.contains("fcn seed 1: skipped, another process holds it") && err.matches("reusing the finished run").count() == 3, "{err}");
    assert!(stdout.contains("this shard's 3 of the 8 trainings are done") && stdout.contains("1 more of its slice skipped"), "{stdout}");
    assert!(d.join(".lock").exists(), "a shard removed a live process's lock");
    let (ok, _, err) = drive(&args(None).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!ok && err.contains("is being trained by another drive") && err.contains(".lock"), "{err}");
    // A malformed shard is a clear error.
    let (ok, _, err) = drive(&["eval", "--tables", "--shard", "3/2"]);
    assert!(!ok && err.contains("K must be in 1..=N"), "{err}");
}

/// Ctrl-C during the full half of `--tables` stops the command there: the
/// sparse half does not start a training only to be interrupted at once
/// (which left an empty training folder behind), and the full half's
/// training is saved for the same command to resume.
#[test]
fn an_interrupted_tables_run_stops_before_the_sparse_half() {
    use std::io::{BufRead, BufReader};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tables");
    let mut child = Command::new(env!("CARGO_BIN_EXE_drive"))
        .args([
            "--threads", "1", "eval", "--tables", "--data", &fixtures(), "--models", "fcn", "--seeds", "1", "--epochs", "200",
            "--samples-per-epoch", "8", "--sparse-epochs", "2", "--no-sim", "--out", s(&out),
        ])
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let mut seen = Vec::new();
    for line in lines.by_ref() {
        let line = line.unwrap();
        seen.push(line.clone());
        if line.trim_start().starts_with("epoch    2") {
            break;
        }
    }
    assert!(seen.iter().any(|l| l.contains("epoch    2")), "no second epoch: {seen:?}");
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let rest: Vec<String> = lines.map(|l| l.unwrap()).collect();
    let status = child.wait().unwrap();
    let err = rest.join("\n");
    assert!(!status.success() && err.contains("interrupted; run the same command again"), "{err}");
    assert!(!out.join("sparse").exists() && !err.contains("sparse/fcn"), "the sparse half started: {err}");
    assert!(out.join("full/fcn/seed1/last/train.json").is_file() && !out.join("full/fcn/seed1/.lock").exists());
}
