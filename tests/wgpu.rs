//! `--device wgpu` against flex, in a build with `--features wgpu`: the
//! four nets' forward passes on real windows, their gradients on one
//! batch, short trainings from the same start (tests/backends.rs says why
//! a few steps only), and a checkpoint trained on wgpu driving on flex. CI runs
//! these on Mesa's software Vulkan (lavapipe); where no adapter exists they
//! print SKIPPED with the reason and pass.
#![cfg(feature = "wgpu")]

#[path = "common/epoch.rs"]
mod epoch;

use std::process::Command;
use std::sync::Arc;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use drive::device::DeviceKind;
use drive::models::{CHANNELS, HEIGHT, ModelKind, WIDTH};
use drive::runs::config::DataConfig;
use drive::runs::dataset::Dataset;
use drive::runs::loader::Loader;
use drive::topics::TopicMap;
use epoch::{BATCH, assert_agree, root, rows, seeded_net};

const WGPU: DeviceKind = DeviceKind::Wgpu(None);

/// The wgpu device, or None (with the reason printed) where none can be opened.
fn gpu() -> Option<Device> {
    match WGPU.check() {
        Ok(()) => Some(WGPU.device()),
        Err(e) => {
            println!("SKIPPED: no wgpu adapter: {e:#}");
            None
        }
    }
}

fn windows(n: usize) -> (Vec<f32>, usize) {
    let ds = Arc::new(Dataset::open(&[root().join("data-fixtures/run-000-day-ccw.mcap")], &TopicMap::default(), &DataConfig::default()).unwrap());
    let all = ds.samples_of(&[0]);
    let picked: Vec<_> = (0..n).map(|i| all[i * all.len() / n]).collect();
    (Loader::new(ds).batch(&picked).x, n)
}

#[test]
fn the_four_nets_forward_on_wgpu_as_on_flex() {
    let Some(gpu) = gpu() else { return };
    let (x, n) = windows(2);
    let dir = tempfile::tempdir().unwrap();
    for kind in ModelKind::ALL {
        let (net, cfg) = seeded_net(kind);
        let ck = dir.path().join(kind.name());
        drive::checkpoint::save(&ck, &net, &drive::checkpoint::Meta::new(&net, cfg, serde_json::json!({}))).unwrap();
        let out = |dev: &Device| -> Vec<f32> {
            let (net, _) = drive::checkpoint::load(&ck, dev).unwrap();
            let xt = Tensor::<4>::from_data(TensorData::new(x.clone(), [n, CHANNELS, HEIGHT, WIDTH]), dev);
            net.valid().forward(xt).into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
        };
        let (a, b) = (out(&Device::flex()), out(&gpu));
        let worst = a.iter().zip(&b).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max);
        assert!(worst <= 1e-4, "{kind}: wgpu differs from flex by {worst}");
    }
}

#[test]
fn one_adam_step_on_wgpu_trains_every_net_as_flex_does() {
    let Some(_) = gpu() else { return };
    for kind in [ModelKind::Fcn, ModelKind::SqueezeFcn, ModelKind::Frfcn, ModelKind::Nvidia] {
        let dir = tempfile::tempdir().unwrap();
        let (f, g) = rows(kind, DeviceKind::Flex, WGPU, BATCH, dir.path());
        assert_agree(kind, (&f, &g), ("flex", "wgpu"), 1e-3);
    }
}

#[test]
fn three_adam_steps_on_wgpu_agree_and_the_checkpoint_drives_on_flex() {
    let Some(_) = gpu() else { return };
    let dir = tempfile::tempdir().unwrap();
    let kind = ModelKind::Fcn;
    let (f, g) = rows(kind, DeviceKind::Flex, WGPU, 3 * BATCH, dir.path());
    assert_agree(kind, (&f, &g), ("flex", "wgpu"), 1e-3);
    // The checkpoint trained on wgpu is an ordinary one: it loads and drives on flex.
    let best = dir.path().join("b/best");
    drive::checkpoint::load(&best, &Device::flex()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_drive"))
        .args(["sim", "--checkpoint", best.to_str().unwrap(), "--trials", "1", "--seconds", "3", "--no-baselines", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["model"], "fcn");
    assert!(v["time_s"].as_f64().unwrap() > 5.0, "{v}");
}

#[test]
fn every_command_takes_the_wgpu_device() {
    let Some(_) = gpu() else { return };
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_drive")).args(args).output().unwrap();
        assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let fx = root().join("data-fixtures");
    let t = dir.path().join("t");
    run(&["--device", "wgpu", "train", "--model", "fcn", "--data", fx.to_str().unwrap(), "--epochs", "1", "--samples-per-epoch", "8", "--out", t.to_str().unwrap()]);
    let best = t.join("best");
    run(&["--device", "wgpu", "eval", "--checkpoint", best.to_str().unwrap(), "--json", "--max-windows", "16"]);
    run(&["--device", "wgpu", "predict", "--checkpoint", best.to_str().unwrap(), "--data", fx.join("run-000-day-ccw.mcap").to_str().unwrap(), "--json"]);
    run(&["--device", "wgpu", "sim", "--checkpoint", best.to_str().unwrap(), "--trials", "1", "--seconds", "2", "--no-baselines"]);
    let b = run(&["--device", "wgpu", "bench", "--model", "fcn", "--iters", "2", "--warmup", "1", "--json"]);
    assert!(b.contains("\"device\": \"wgpu\""), "{b}");
    let b = run(&["--device", "wgpu", "bench", "--train", "--model", "fcn", "--iters", "1", "--warmup", "1", "--batch", "4", "--json"]);
    assert!(b.contains("samples_per_s"), "{b}");
}




/// Every trainable parameter's gradient on one batch, in the module's order.
struct Grads<'a>(&'a burn::tensor::Gradients, Vec<Vec<f32>>);

impl burn::module::ModuleVisitor for Grads<'_> {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
        if let Some(g) = param.grad(self.0) {
            self.1.push(g.into_data().convert::<f32>().try_to_vec::<f32>().unwrap());
        }
    }
}

/// The worst parameter tensor's max |wgpu - flex| over its max |flex|, for
/// the gradients of one training-mode batch of 8 real windows.
fn gradient_gap(kind: ModelKind, gpu: &Device) -> f32 {
    let (x, n) = windows(8);
    let dir = tempfile::tempdir().unwrap();
    let (net, cfg) = seeded_net(kind);
    let ck = dir.path().join("net");
    drive::checkpoint::save(&ck, &net, &drive::checkpoint::Meta::new(&net, cfg, serde_json::json!({}))).unwrap();
    let grads = |dev: &Device| -> Vec<Vec<f32>> {
        let dev = dev.clone().autodiff();
        let (net, _) = drive::checkpoint::load(&ck, &dev).unwrap();
        let xt = Tensor::<4>::from_data(TensorData::new(x.clone(), [n, CHANNELS, HEIGHT, WIDTH]), &dev);
        drive::fast::seed_dropout(Some(3));
        let y = net.forward(xt);
        drive::fast::seed_dropout(None);
        let g = (y - 0.5).powi_scalar(2).mean().backward();
        let mut v = Grads(&g, Vec::new());
        net.visit(&mut v);
        v.1
    };
    let (a, b) = (grads(&Device::flex()), grads(gpu));
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(&b)
        .map(|(p, q)| {
            let worst = p.iter().zip(q).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max);
            worst / p.iter().map(|v| v.abs()).fold(1e-12f32, f32::max)
        })
        .fold(0f32, f32::max)
}

#[test]
fn gradients_on_wgpu_equal_flexs() {
    let Some(gpu) = gpu() else { return };
    for kind in [ModelKind::Fcn, ModelKind::Nvidia] {
        let gap = gradient_gap(kind, &gpu);
        eprintln!("{kind}: worst gradient gap {gap:.1e} of the parameter's largest gradient");
        assert!(gap <= 1e-3, "{kind}: a gradient on wgpu is {gap:.1e} of its scale off flex's");
    }
}

#[test]
#[ignore = "fails on lavapipe (SqueezeFCN 13x, F-RFCN 50x a gradient's scale off, 2026-12-16): cubecl 0.11 launches some kernels with more workgroups than the device's 65,535 per dimension (docs/gpu.md)"]
fn full_resolution_gradients_on_wgpu_equal_flexs() {
    let Some(gpu) = gpu() else { return };
    for kind in [ModelKind::SqueezeFcn, ModelKind::Frfcn] {
        let gap = gradient_gap(kind, &gpu);
        assert!(gap <= 1e-3, "{kind}: a gradient on wgpu is {gap:.1e} of its scale off flex's");
    }
}
