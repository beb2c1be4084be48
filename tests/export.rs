//! `drive export` against an independent runtime: every shipped net in
//! models/ is exported and run in ONNX Runtime (tests/onnx_check.py) on
//! real windows from data-fixtures, at batch 1 and 8, beside drive's own
//! forward pass; F-RFCN's streaming pair against its one-graph file. The
//! safetensors file holds every weight under its PyTorch name. Bad input
//! (a missing folder, corrupt weights) is a clear error that writes nothing.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use drive::models::{CHANNELS, HEIGHT, ModelKind, Net, WIDTH};
use drive::runs::config::DataConfig;
use drive::runs::dataset::{Dataset, find_runs};
use drive::runs::loader::Loader;
use drive::topics::TopicMap;

const WINDOWS: usize = 24;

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

/// `WINDOWS` real windows spread over both fixture runs, mirrored twins among them.
fn fixture_windows() -> Vec<f32> {
    let files = find_runs(&root().join("data-fixtures/run-000-day-ccw.mcap"))
        .unwrap()
        .into_iter()
        .chain(find_runs(&root().join("data-fixtures/run-001-night-cw.mcap")).unwrap())
        .collect::<Vec<_>>();
    let ds = Arc::new(Dataset::open(&files, &TopicMap::default(), &DataConfig::default()).unwrap());
    let all = ds.samples_of(&(0..ds.runs.len() as u32).collect::<Vec<_>>());
    assert!(all.len() >= WINDOWS, "fixtures give only {} windows", all.len());
    let step = all.len() / WINDOWS;
    let picked: Vec<_> = (0..WINDOWS).map(|i| all[i * step + i % 2]).collect();
    let b = Loader::new(ds).batch(&picked);
    assert!(b.skipped.is_empty(), "{:?}", b.skipped);
    b.x
}

fn forward(net: &Net, x: &[f32], batch: usize, dev: &Device) -> Vec<f32> {
    let per = CHANNELS * HEIGHT * WIDTH;
    x.chunks(per * batch)
        .flat_map(|c| {
            let n = c.len() / per;
            let t = Tensor::<4>::from_data(TensorData::new(c.to_vec(), [n, CHANNELS, HEIGHT, WIDTH]), dev);
            net.forward(t).into_data().try_to_vec::<f32>().unwrap()
        })
        .collect()
}

fn write_f32(path: &Path, v: &[f32]) {
    std::fs::write(path, v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
}

#[test]
fn onnx_runtime_reproduces_every_shipped_net() {
    let dir = tempfile::tempdir().unwrap();
    let x = fixture_windows();
    let inputs = dir.path().join("inputs.f32");
    write_f32(&inputs, &x);
    let dev = Device::flex();
    let mut nets = Vec::new();
    for kind in ModelKind::ALL {
        let ckpt = root().join("models").join(kind.name());
        let onnx = dir.path().join(format!("{kind}.onnx"));
        let mut args = vec!["export", "--checkpoint", s(&ckpt), "--onnx", s(&onnx)];
        if kind == ModelKind::Frfcn {
            args.push("--streaming");
        }
        let (ok, out, err) = drive(&args);
        assert!(ok, "{kind}: {err}");
        assert!(out.contains("wrote") && out.contains("steering = 0 + command * (99 - 0)"), "{out}");
        let (net, _) = drive::checkpoint::load(&ckpt, &dev).unwrap();
        let net = net.valid();
        let (b1, b8) = (dir.path().join(format!("{kind}.b1.f32")), dir.path().join(format!("{kind}.b8.f32")));
        write_f32(&b1, &forward(&net, &x, 1, &dev));
        write_f32(&b8, &forward(&net, &x, 8, &dev));
        let mut entry = serde_json::json!({
            "name": kind.name(), "onnx": onnx, "inputs": inputs, "windows": WINDOWS,
            "drive_batch1": b1, "drive_batch8": b8,
        });
        if kind == ModelKind::Frfcn {
            let parts = [dir.path().join("frfcn.embed.onnx"), dir.path().join("frfcn.head.onnx")];
            assert!(parts.iter().all(|p| p.is_file()), "--streaming wrote {:?}", std::fs::read_dir(dir.path()).unwrap().collect::<Vec<_>>());
            entry["streaming"] = serde_json::json!(parts);
        }
        nets.push(entry);
    }
    let manifest = dir.path().join("manifest.json");
    let m = serde_json::json!({"tolerance": 1e-4, "streaming_tolerance": 1e-5, "threads": 2, "nets": nets});
    std::fs::write(&manifest, m.to_string()).unwrap();
    let Some(stdout) = common::run_checker("onnx_check.py", &[manifest.as_os_str()], "onnxruntime onnx numpy") else { return };
    eprintln!("{stdout}");
    let r: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(r["results"].as_array().unwrap().len(), 4);
    for res in r["results"].as_array().unwrap() {
        // The outputs are sigmoids: a graph that lost a layer shows up here too.
        let [lo, hi] = [res["output_range"][0].as_f64().unwrap(), res["output_range"][1].as_f64().unwrap()];
        assert!(lo > 0.0 && hi < 1.0 && hi - lo > 1e-3, "{res}");
    }
}

#[test]
fn safetensors_holds_every_weight_under_pytorch_names() {
    let dir = tempfile::tempdir().unwrap();
    let dev = Device::flex();
    for kind in ModelKind::ALL {
        let ckpt = root().join("models").join(kind.name());
        let out = dir.path().join(format!("{kind}.safetensors"));
        let (ok, _, err) = drive(&["export", "--checkpoint", s(&ckpt), "--safetensors", s(&out)]);
        assert!(ok, "{err}");
        let bytes = std::fs::read(&out).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let (net, _) = drive::checkpoint::load(&ckpt, &dev).unwrap();
        let mut trainable = 0;
        let mut stats = 0;
        for (name, view) in st.tensors() {
            let n: usize = view.shape().iter().product();
            if name.ends_with("running_mean") || name.ends_with("running_var") {
                stats += n;
            } else if !name.ends_with("num_batches_tracked") {
                assert_eq!(view.dtype(), safetensors::Dtype::F32, "{name}");
                trainable += n;
            }
        }
        assert_eq!(trainable, net.trainable_params(), "{kind}: trainable weights in the file");
        assert_eq!(trainable + stats, net.num_params(), "{kind}: with BatchNorm statistics");
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        assert_eq!(meta.metadata().as_ref().unwrap()["drive.net"], kind.name());
    }
    // Names and layouts a PyTorch module of the same shape has.
    let bytes = std::fs::read(dir.path().join("frfcn.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let shape = |n: &str| st.tensor(n).unwrap_or_else(|_| panic!("no {n}")).shape().to_vec();
    assert_eq!(shape("cnn.head.h1.conv.weight"), [12, 6, 3, 3]);
    assert_eq!(shape("cnn.body.f1.expand3.weight"), [8, 4, 3, 3]);
    assert_eq!(shape("cnn.body.f1.bn.running_var"), [16]);
    assert_eq!(shape("encoder.weight_ih_l0"), [256, 32]);
    assert_eq!(shape("encoder.weight_hh_l0"), [256, 64]);
    assert_eq!(shape("decoder.bias_hh_l0"), [256]);
    assert_eq!(shape("head.fc1.weight"), [24, 64]);
    let bytes = std::fs::read(dir.path().join("nvidia.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("fc1.linear.weight").unwrap().shape(), [250, 768]);
    assert_eq!(st.tensor("c1.bn.num_batches_tracked").unwrap().dtype(), safetensors::Dtype::I64);
}

#[test]
fn pytorch_lstm_layout_matches_burn_gates() {
    // The safetensors LSTM weights, applied as PyTorch does (gates i, f, g, o),
    // reproduce burn's LSTM on one step: the layout is not just the right shape.
    use drive::export::graph::TorchData;
    let dev = Device::flex();
    let (net, _) = drive::checkpoint::load(&root().join("models/frfcn"), &dev).unwrap();
    let Net::Frfcn(m) = net.valid() else { unreachable!() };
    let sd = drive::export::state_dict(&Net::Frfcn(m.clone())).unwrap();
    let get = |n: &str| match &sd.iter().find(|t| t.name == n).unwrap().data {
        TorchData::F32(v) => v.clone(),
        TorchData::I64(_) => unreachable!(),
    };
    let (wih, whh, bih, bhh) = (get("encoder.weight_ih_l0"), get("encoder.weight_hh_l0"), get("encoder.bias_ih_l0"), get("encoder.bias_hh_l0"));
    let x: Vec<f32> = (0..32).map(|i| ((i * 7 % 11) as f32 - 5.0) / 10.0).collect();
    let hsz = 64;
    let gate = |g: usize, k: usize| -> f32 {
        let row = g * hsz + k;
        let mut v = bih[row] + bhh[row];
        for (j, xj) in x.iter().enumerate() {
            v += wih[row * 32 + j] * xj;
        }
        v // h0 = 0, so weight_hh does not contribute
    };
    let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
    let torch_h: Vec<f32> = (0..hsz)
        .map(|k| {
            let (i, g, o) = (sig(gate(0, k)), gate(2, k).tanh(), sig(gate(3, k)));
            let c = i * g; // c0 = 0: the forget gate multiplies zero
            o * c.tanh()
        })
        .collect();
    assert_eq!(whh.len(), 4 * hsz * hsz);
    let input = Tensor::<3>::from_data(TensorData::new(x.clone(), [1, 1, 32]), &dev);
    let (_, state) = m.encoder.forward(input, None);
    let burn_h = state.hidden.into_data().try_to_vec::<f32>().unwrap();
    for (a, b) in torch_h.iter().zip(&burn_h) {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }
}

#[test]
fn bad_exports_are_clear_errors_that_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = root().join("models/fcn");
    // A folder that does not exist.
    let target = dir.path().join("no/such/folder/fcn.onnx");
    let (ok, _, err) = drive(&["export", "--checkpoint", s(&ckpt), "--onnx", s(&target)]);
    assert!(!ok && err.contains("does not exist") && err.contains("no/such/folder"), "{err}");
    assert!(!dir.path().join("no").exists());
    // --streaming on a net that has no per-frame half.
    let (ok, _, err) = drive(&["export", "--checkpoint", s(&ckpt), "--onnx", s(&dir.path().join("f.onnx")), "--streaming"]);
    assert!(!ok && err.contains("frfcn"), "{err}");
    assert!(!dir.path().join("f.onnx").exists(), "half an export was left behind");
    // A checkpoint whose weights file is damaged.
    let bad = dir.path().join("bad");
    std::fs::create_dir(&bad).unwrap();
    std::fs::copy(ckpt.join("model.json"), bad.join("model.json")).unwrap();
    let mut w = std::fs::read(ckpt.join("weights.bpk")).unwrap();
    w.truncate(w.len() / 2);
    std::fs::write(bad.join("weights.bpk"), &w).unwrap();
    let out = dir.path().join("bad.onnx");
    let (ok, _, err) = drive(&["export", "--checkpoint", s(&bad), "--onnx", s(&out)]);
    assert!(!ok && err.contains("weights.bpk") && !err.contains("panicked"), "{err}");
    assert!(!out.exists());
    // Garbage instead of weights.
    std::fs::write(bad.join("weights.bpk"), b"not a burnpack file at all").unwrap();
    let (ok, _, err) = drive(&["export", "--checkpoint", s(&bad), "--onnx", s(&out)]);
    assert!(!ok && err.contains("weights.bpk") && !err.contains("panicked"), "{err}");
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, vec![std::ffi::OsString::from("bad")], "temporary files left behind");
}

/// docs/pytorch-layout.md lists every tensor of every net's safetensors
/// export, in forward order, with its shape. `DRIVE_BLESS_DOCS=1` rewrites it.
#[test]
fn the_documented_pytorch_layout_is_the_exported_one() {
    use drive::export::graph::TorchData;
    let dev = Device::flex();
    let mut doc = String::from(
        "# PyTorch layout of `drive export --safetensors`\n\n\
         Every tensor of each net's safetensors file, in forward order: the names are a PyTorch\n\
         module's `state_dict` keys when its attributes are named like drive's layers (see the\n\
         rules in deploy.md, \"Weights for PyTorch\"). f32 unless marked i64. Generated from the\n\
         exporter by `DRIVE_BLESS_DOCS=1 cargo test --release --test export documented`; the test\n\
         fails when this file and the exporter disagree.\n",
    );
    for kind in ModelKind::ALL {
        let net = drive::models::ModelConfig::new(kind).init(&dev);
        doc += &format!("\n## {} ({})\n\n| name | shape |\n|---|---|\n", kind.name(), kind.paper_name());
        for t in drive::export::state_dict(&net).unwrap() {
            let shape = format!("{:?}", t.shape);
            let dtype = if matches!(t.data, TorchData::I64(_)) { " i64" } else { "" };
            doc += &format!("| `{}` | {shape}{dtype} |\n", t.name);
        }
    }
    let path = root().join("docs/pytorch-layout.md");
    if std::env::var_os("DRIVE_BLESS_DOCS").is_some() {
        std::fs::write(&path, &doc).unwrap();
    }
    let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(on_disk == doc, "{} is out of date: rerun with DRIVE_BLESS_DOCS=1", path.display());
}
