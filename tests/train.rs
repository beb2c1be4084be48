//! Training end to end on the fixtures: metrics files, summary, and the
//! resume guarantee (an interrupted run continued with --resume reproduces
//! the uninterrupted run's losses exactly).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use drive::device::DeviceKind;
use drive::models::ModelKind;
use drive::runs::config::DataConfig;
use drive::train::config::{Experiment, TrainConfig};
use drive::train::trainer::{self, EpochRow, Options};

/// burn's random draws (initialisation, dropout) come from one generator
/// per process: two trainings at once would interleave their draws, so the
/// tests here take turns.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data-fixtures")
}

fn options(out: &Path, stop: Option<usize>, resume: bool) -> Options {
    let exp = Experiment {
        model: ModelKind::Nvidia,
        train: TrainConfig { epochs: 3, batch: 8, seed: 4, ..TrainConfig::default() },
        data: DataConfig { samples_per_epoch: Some(24), val_min: 16, ..DataConfig::default() },
        data_path: Some(fixtures()),
        val_data_path: None,
        extra_train_data: Vec::new(),
        init_from: None,
    };
    Options {
        exp,
        out: out.to_path_buf(),
        device: DeviceKind::Flex,
        resume,
        resume_epochs: None,
        resume_patience: None,
        force: false,
        progress: false,
        interrupt: Arc::new(AtomicBool::new(false)),
        stop_after_batches: stop,
    }
}

fn history(out: &Path) -> Vec<EpochRow> {
    std::fs::read_to_string(out.join("metrics.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn losses(h: &[EpochRow]) -> Vec<(usize, Option<f64>, f64)> {
    h.iter().map(|r| (r.epoch, r.train_loss, r.val_loss)).collect()
}

#[test]
fn interrupted_and_resumed_equals_uninterrupted() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full");
    let s = trainer::train(&options(&full, None, false)).unwrap();
    assert_eq!(s.epochs, 3);
    assert!(!s.interrupted);
    let want = losses(&history(&full));
    assert_eq!(want.len(), 3);

    // Stopped mid-epoch (after 4 batches: epoch 2, batch 1 of 3), then resumed.
    let cut = dir.path().join("cut");
    let s = trainer::train(&options(&cut, Some(4), false)).unwrap();
    assert!(s.interrupted);
    assert_eq!(history(&cut).len(), 1);
    let s = trainer::train(&options(&cut, None, true)).unwrap();
    assert!(!s.interrupted);
    assert_eq!(losses(&history(&cut)), want, "resumed run differs from the uninterrupted one");

    // Stopped at an epoch boundary: the same.
    let edge = dir.path().join("edge");
    trainer::train(&options(&edge, Some(3), false)).unwrap();
    trainer::train(&options(&edge, None, true)).unwrap();
    assert_eq!(losses(&history(&edge)), want);
}

/// A schedule is a function of the epoch and the cap alone: a cosine run
/// interrupted mid-epoch and resumed reproduces the uninterrupted one, and
/// every epoch's rate is the formula's.
#[test]
fn a_cosine_schedule_resumes_exactly() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let cosine = |out: &Path, stop, resume| {
        let mut o = options(out, stop, resume);
        o.exp.train.lr_schedule = drive::train::config::LrSchedule::Cosine;
        o.exp.train.lr_min = 1e-4;
        o
    };
    let full = dir.path().join("full");
    let o = cosine(&full, None, false);
    trainer::train(&o).unwrap();
    let want = history(&full);
    let lrs: Vec<f64> = want.iter().map(|r| r.lr.unwrap()).collect();
    for (got, want) in lrs.iter().zip([1e-3, 5.5e-4, 1e-4]) {
        assert!((got - want).abs() < 1e-12, "{lrs:?}");
    }
    let cut = dir.path().join("cut");
    trainer::train(&cosine(&cut, Some(4), false)).unwrap();
    trainer::train(&cosine(&cut, None, true)).unwrap();
    let got = history(&cut);
    assert_eq!(losses(&got), losses(&want), "resumed cosine run differs from the uninterrupted one");
    assert_eq!(got.iter().map(|r| r.lr).collect::<Vec<_>>(), want.iter().map(|r| r.lr).collect::<Vec<_>>());
    // Against the constant rate the same seed trains differently.
    let constant = dir.path().join("constant");
    trainer::train(&options(&constant, None, false)).unwrap();
    assert_ne!(losses(&history(&constant))[1..], losses(&want)[1..]);
}

/// Table 2 on the built-in data draws 0.1% of a 4,531-window pool, 4.5
/// samples an epoch: about one epoch in a hundred draws none. Such an epoch
/// must be recorded as "no training loss" and read back, not written as a
/// null that the next read (resume, `drive eval`) chokes on.
#[test]
fn an_epoch_that_draws_no_samples_is_recorded_and_read_back() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("empty");
    let mut o = options(&out, None, false);
    o.exp.train.epochs = 2;
    o.exp.data.samples_per_epoch = None;
    o.exp.data.epoch_fraction = 1e-12;
    let s = trainer::train(&o).unwrap();
    assert_eq!(s.epochs, 2);
    let h = history(&out);
    assert!(h.iter().all(|r| r.samples == 0 && r.train_loss.is_none()), "{h:?}");
    assert!(h.iter().all(|r| r.val_loss.is_finite()));
    let saved = trainer::saved_progress(&out).unwrap().expect("saved state");
    assert_eq!(saved.history, h);
    assert!(!saved.partial);
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert!(csv.lines().nth(1).unwrap().starts_with("1,,"), "{csv}");
    // And the run continues from there.
    o.exp.train.epochs = 3;
    o.resume = true;
    o.resume_epochs = Some(3);
    assert_eq!(trainer::train(&o).unwrap().epochs, 3);
}

#[test]
fn a_run_writes_its_files_and_refuses_to_overwrite() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t");
    let s = trainer::train(&options(&out, None, false)).unwrap();
    for f in ["metrics.csv", "metrics.jsonl", "loss.png", "loss.svg", "summary.json", "best/weights.bpk", "last/optimizer.bpk", "last/train.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert!(csv.starts_with("epoch,train_loss,val_loss,val_rmse_steering,val_rmse_motor,samples,samples_per_s,wall_s,lr\n"));
    assert_eq!(csv.lines().count(), 4);
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    for k in ["model", "params", "min_loss", "min_epoch", "r", "r_div", "sigma_r", "sigma_r_div", "epochs", "samples_per_s"] {
        assert!(summary.get(k).is_some(), "summary.json lacks {k}");
    }
    assert_eq!(summary["params"], 372_022);
    let best = history(&out).iter().map(|r| r.val_loss).reduce(f64::min).unwrap();
    assert!((s.min_loss.unwrap() - best).abs() < 1e-12, "summary {:?} vs metrics {best}", s.min_loss);
    // The best checkpoint loads by itself and is the net of the best epoch.
    let (net, meta) = drive::checkpoint::load(&out.join("best"), &DeviceKind::Flex.device()).unwrap();
    assert_eq!(net.kind(), ModelKind::Nvidia);
    assert_eq!(meta.info["best"][0], s.min_epoch.unwrap());
    let again = trainer::train(&options(&out, None, false));
    let e = format!("{:#}", again.err().unwrap());
    assert!(e.contains("already holds a training run") && e.contains("--resume"), "{e}");
}

/// What a job scheduler does to a training: SIGTERM (scancel, a time
/// limit, a pod eviction) mid-epoch. The run saves where it is and exits
/// 130, "interrupted, resumable"; `--resume` then ends where an
/// uninterrupted run ends, epoch for epoch.
#[test]
fn sigterm_mid_epoch_saves_and_a_resume_equals_an_uninterrupted_run() {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    let dir = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_drive");
    let fx = fixtures();
    let args = |out: &Path| {
        vec!["--threads".to_string(), "1".into(), "train".into(), "--model".into(), "nvidia".into(), "--data".into(), fx.display().to_string(), "--epochs".into(), "4".into(), "--samples-per-epoch".into(), "256".into(), "--out".into(), out.display().to_string()]
    };
    let whole = dir.path().join("whole");
    assert!(Command::new(bin).args(args(&whole)).output().unwrap().status.success());
    let cut = dir.path().join("cut");
    let mut child = Command::new(bin).args(args(&cut)).stderr(Stdio::piped()).stdout(Stdio::null()).spawn().unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    for line in lines.by_ref() {
        if line.unwrap().trim_start().starts_with("epoch    1") {
            break;
        }
    }
    // Into epoch 2, then the scheduler's signal.
    std::thread::sleep(std::time::Duration::from_millis(500));
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let rest: Vec<String> = lines.map(|l| l.unwrap()).collect();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{rest:?}");
    assert!(rest.iter().any(|l| l.contains("interrupted and saved")), "{rest:?}");
    let saved = history(&cut);
    assert!(saved.len() < 4, "the run finished before the signal: {} epochs", saved.len());
    let mut resume = args(&cut);
    resume.push("--resume".into());
    let out = Command::new(bin).args(&resume).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(losses(&history(&cut)), losses(&history(&whole)), "the resumed run differs from the uninterrupted one");
    // Every weight, as the export reads it (the .bpk files' headers differ run to run).
    let weights = |d: &Path| {
        let (net, _) = drive::checkpoint::load(&d.join("last"), &drive::device::DeviceKind::Flex.device()).unwrap();
        drive::export::state_dict(&net).unwrap()
    };
    let (a, b) = (weights(&cut), weights(&whole));
    assert!(!a.is_empty() && a == b, "the resumed run's weights differ from the uninterrupted run's");
}
