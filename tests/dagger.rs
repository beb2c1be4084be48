//! `drive dagger` as a user runs it, on the fixture runs: a round records
//! runs in the synth layout whose commands are the expert's labels, the
//! fine-tune trains on them without validating on them, every round is
//! scored, and a rerun continues the loop instead of redoing it.

use std::path::{Path, PathBuf};
use std::process::Command;

use drive::runs::config::DataConfig;
use drive::runs::dataset::{Dataset, find_runs};
use drive::topics::TopicMap;

fn drive(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_drive")).args(args).output().expect("running drive");
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn base(dir: &Path) -> PathBuf {
    let fx = format!("{}/data-fixtures", env!("CARGO_MANIFEST_DIR"));
    let out = dir.join("base");
    let (ok, _, err) = drive(&["--threads", "2", "train", "--model", "nvidia", "--data", &fx, "--epochs", "2", "--samples-per-epoch", "16", "--out", s(&out)]);
    assert!(ok, "{err}");
    out.join("best")
}

fn dagger(ck: &Path, out: &Path, rounds: &str, driver: &str) -> (bool, String, String) {
    drive(&[
        "--threads", "2", "dagger", "--checkpoint", s(ck), "--rounds", rounds, "--tracks", "2", "--seconds", "6", "--epochs", "1",
        "--samples-per-epoch", "16", "--sim-trials", "1", "--sim-seconds", "4", "--driver", driver, "--out", s(out),
    ])
}

#[test]
fn rounds_record_the_experts_labels_train_on_them_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let ck = base(dir.path());
    let out = dir.path().join("loop");
    let (ok, stdout, err) = dagger(&ck, &out, "1", "expert");
    assert!(ok, "{err}");
    assert!(stdout.contains("round") && stdout.contains("night"), "{stdout}");

    // The round's runs read as any recording: windows, and labels that follow the road.
    let runs = out.join("round-01/runs");
    let files = find_runs(&runs).unwrap();
    assert_eq!(files.len(), 2, "{files:?}");
    let ds = Dataset::open(&files, &TopicMap::default(), &DataConfig::default()).unwrap();
    for r in &ds.runs {
        assert!(r.index.windows.len() > 50, "{}: {} windows", r.index.path.display(), r.index.windows.len());
        let steer: Vec<f32> = r.index.frames.iter().map(|f| f.steering).collect();
        let (lo, hi) = steer.iter().fold((1f32, 0f32), |(l, h), &v| (l.min(v), h.max(v)));
        assert!(hi - lo > 0.005, "{}: the labels never change ({lo}..{hi})", r.index.path.display());
    }
    assert!(!std::fs::read_dir(out.join("round-01")).unwrap().any(|e| e.unwrap().file_name().to_string_lossy().starts_with(".runs.tmp")));

    // The fine-tune added them to training only, and started from the checkpoint.
    let train: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("round-01/train/last/train.json")).unwrap()).unwrap();
    assert_eq!(train["experiment"]["init_from"], s(&ck), "{}", train["experiment"]);
    assert_eq!(train["experiment"]["extra_train_data"][0], s(&runs));
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("round-01/train/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["val_runs"], 1, "validation stays on the original held-out run: {summary}");
    assert_eq!(summary["train_runs"], 3, "{summary}");

    // The curve: rounds 0 and 1, each scored by day and at night, and its plot.
    let d: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("dagger.json")).unwrap()).unwrap();
    let rounds = d["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 2);
    assert_eq!(rounds[1]["runs"], 2);
    assert!(rounds[1]["windows_added"].as_u64().unwrap() > 100);
    for r in rounds {
        for pass in ["day", "night"] {
            assert!(r["scored"][pass]["autonomy"].is_number(), "{r}");
            assert_eq!(r["scored"][pass]["trials"], 2);
        }
    }
    assert!(out.join("autonomy.png").is_file());

    // A rerun with more rounds keeps round 1 as it is and adds round 2.
    let stamp = std::fs::metadata(out.join("round-01/round.json")).unwrap().modified().unwrap();
    let (ok, _, err) = dagger(&ck, &out, "2", "expert");
    assert!(ok, "{err}");
    assert_eq!(std::fs::metadata(out.join("round-01/round.json")).unwrap().modified().unwrap(), stamp, "round 1 was redone");
    let d: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("dagger.json")).unwrap()).unwrap();
    assert_eq!(d["rounds"].as_array().unwrap().len(), 3);
    let train: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("round-02/train/last/train.json")).unwrap()).unwrap();
    assert_eq!(train["experiment"]["extra_train_data"].as_array().unwrap().len(), 2, "round 2 trains on both rounds' runs");
    assert!(train["experiment"]["init_from"].as_str().unwrap().ends_with("round-01/train/best"));

    // Another setup in the same folder is refused, naming what to do.
    let (ok, _, err) = dagger(&ck, &out, "2", "net");
    assert!(!ok && err.contains("set up differently") && err.contains("--out"), "{err}");
}

#[test]
fn an_interrupted_round_resumes_at_its_step() {
    let dir = tempfile::tempdir().unwrap();
    let ck = base(dir.path());
    let out = dir.path().join("loop");
    let (ok, _, err) = dagger(&ck, &out, "1", "net");
    assert!(ok, "{err}");
    // As if stopped after recording: the fine-tune and the score are gone, a
    // half-written recording folder is left over. The rerun keeps the runs.
    let runs = out.join("round-01/runs");
    let kept: Vec<_> = find_runs(&runs).unwrap().iter().map(|p| std::fs::read(p).unwrap()).collect();
    std::fs::remove_dir_all(out.join("round-01/train")).unwrap();
    std::fs::remove_file(out.join("round-01/round.json")).unwrap();
    std::fs::create_dir_all(out.join("round-01/.runs.tmp-1")).unwrap();
    let (ok, _, err) = dagger(&ck, &out, "1", "net");
    assert!(ok, "{err}");
    assert!(!err.contains("drives 2 new tracks"), "the round was recorded again: {err}");
    let again: Vec<_> = find_runs(&runs).unwrap().iter().map(|p| std::fs::read(p).unwrap()).collect();
    assert_eq!(kept, again);
    assert!(out.join("round-01/train/best/weights.bpk").is_file());
    assert!(out.join("round-01/round.json").is_file());
}

#[test]
fn a_checkpoint_without_training_state_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let ck = base(dir.path());
    let bare = dir.path().join("bare");
    std::fs::create_dir_all(&bare).unwrap();
    for f in ["model.json", "weights.bpk"] {
        std::fs::copy(ck.join(f), bare.join(f)).unwrap();
    }
    let (ok, _, err) = dagger(&bare, &dir.path().join("x"), "1", "net");
    assert!(!ok && err.contains("carries no training state") && err.contains("models/NET"), "{err}");
}
