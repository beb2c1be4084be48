//! One short training from a saved start on two devices, for the tests
//! that hold a backend running burn's stock operations (ndarray, wgpu)
//! against flex with drive's kernels. Included by path where needed, so
//! the tests that do not train do not compile it.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use burn::tensor::Device;
use drive::device::DeviceKind;
use drive::models::{ModelConfig, ModelKind};
use drive::runs::config::DataConfig;
use drive::train::config::{Experiment, TrainConfig};
use drive::train::trainer::{self, EpochRow, Options};

/// Held while a test seeds burn's process-wide generator and draws a net
/// from it, so tests running beside each other do not take each other's draws.
pub static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A net of `kind` drawn from a seeded generator.
pub fn seeded_net(kind: ModelKind) -> (drive::models::Net, ModelConfig) {
    let _g = INIT.lock().unwrap_or_else(|e| e.into_inner());
    Device::flex().seed(17);
    let cfg = ModelConfig::new(kind);
    (cfg.init(&Device::flex()), cfg)
}

/// Batches of 8 from the fixtures; validation on 16 windows.
pub const BATCH: usize = 8;

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn options(kind: ModelKind, out: &Path, device: DeviceKind, start: &Path, samples: usize) -> Options {
    Options {
        exp: Experiment {
            model: kind,
            train: TrainConfig { epochs: 1, batch: BATCH, seed: 5, ..TrainConfig::default() },
            data: DataConfig { samples_per_epoch: Some(samples), val_min: 16, ..DataConfig::default() },
            data_path: Some(root().join("data-fixtures")),
            val_data_path: None,
            extra_train_data: Vec::new(),
            init_from: Some(start.to_path_buf()),
        },
        out: out.to_path_buf(),
        device,
        resume: false,
        resume_epochs: None,
        resume_patience: None,
        force: false,
        progress: false,
        interrupt: Arc::new(AtomicBool::new(false)),
        stop_after_batches: None,
    }
}

/// The first epoch's row of `samples` samples on each device, from one
/// seeded start (its checkpoint is `dir/start`, the trainings `dir/a`, `dir/b`).
pub fn rows(kind: ModelKind, a: DeviceKind, b: DeviceKind, samples: usize, dir: &Path) -> (EpochRow, EpochRow) {
    let (net, cfg) = seeded_net(kind);
    let start = dir.join("start");
    drive::checkpoint::save(&start, &net, &drive::checkpoint::Meta::new(&net, cfg, serde_json::json!({}))).unwrap();
    let row = |name: &str, device: DeviceKind| -> EpochRow {
        let out = dir.join(name);
        trainer::train(&options(kind, &out, device, &start, samples)).unwrap();
        let text = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
        serde_json::from_str(text.lines().next().unwrap()).unwrap()
    };
    (row("a", a), row("b", b))
}

pub fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(1e-12)
}

/// Asserts both losses agree to `tol` relative, naming the net and devices.
pub fn assert_agree(kind: ModelKind, (a, b): (&EpochRow, &EpochRow), names: (&str, &str), tol: f64) {
    let (ta, tb) = (a.train_loss.unwrap(), b.train_loss.unwrap());
    eprintln!("{kind}: training loss {} {ta} {} {tb} ({:.1e}); validation {} {} ({:.1e})", names.0, names.1, rel(ta, tb), a.val_loss, b.val_loss, rel(a.val_loss, b.val_loss));
    assert!(rel(ta, tb) <= tol, "{kind} training loss: {} {ta} vs {} {tb}", names.0, names.1);
    assert!(rel(a.val_loss, b.val_loss) <= tol, "{kind} validation loss: {} {} vs {} {}", names.0, a.val_loss, names.1, b.val_loss);
}
