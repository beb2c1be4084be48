//! The nets against shared/spec/models.md: exact trainable parameter counts,
//! every spatial size in the spec's tables, compute in the spec's range, and
//! the properties the rest of drive relies on (backends agree, streaming
//! equals windowed, checkpoints round-trip, gradients stay finite).

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use drive::bench::random_window;
use drive::checkpoint::{self, Meta};
use drive::device::DeviceKind;
use drive::models::{Act, ModelConfig, ModelInfo, ModelKind, Net, blocks::elu, FrfcnStream, HEIGHT, WIDTH};

fn flex() -> Device {
    DeviceKind::Flex.device()
}

fn max_abs_diff(a: Tensor<3>, b: Tensor<3>) -> f32 {
    (a - b).abs().max().into_scalar()
}

#[test]
fn trainable_parameter_counts_match_the_spec() {
    let d = flex();
    let expect = [
        (ModelKind::Fcn, 91_044),
        (ModelKind::SqueezeFcn, 99_912),
        (ModelKind::Frfcn, 121_054),
        (ModelKind::Nvidia, 372_022),
    ];
    for (kind, n) in expect {
        let net = ModelConfig::new(kind).init(&d);
        assert_eq!(net.trainable_params(), n, "{kind}");
    }
    // The ELU variant of FCN has the same count (it only swaps activation and pooling).
    let elu_fcn = ModelConfig { kind: ModelKind::Fcn, fcn_activation: Act::Elu }.init(&d);
    assert_eq!(elu_fcn.trainable_params(), 91_044);
}

#[test]
fn burn_num_params_also_counts_batchnorm_statistics() {
    // Nvidia* has 1,100 BatchNorm weights+biases (spec: 372,022 vs 370,922
    // without BN), so 1,100 running mean/var values on top: the reason
    // trainable_params exists.
    let net = ModelConfig::new(ModelKind::Nvidia).init(&flex());
    assert_eq!(net.num_params(), 372_022 + 1_100);
}

fn assert_sizes(kind: ModelKind, expect: &[(&str, &[usize])]) {
    let d = flex();
    let trace = ModelConfig::new(kind).init(&d).trace(&d);
    for (name, shape) in expect {
        assert_eq!(trace.shape(name), Some(*shape), "{kind} layer {name}");
    }
}

#[test]
fn fcn_spatial_sizes() {
    assert_sizes(
        ModelKind::Fcn,
        &[
            ("c1", &[16, 46, 83]),
            ("c2", &[16, 46, 83]),
            ("c3", &[24, 46, 83]),
            ("pool3", &[24, 23, 41]),
            ("c4", &[24, 23, 41]),
            ("pool5", &[32, 11, 20]),
            ("c6", &[32, 11, 20]),
            ("pool7", &[48, 5, 10]),
            ("c8", &[48, 5, 10]),
            ("c9", &[32, 3, 5]),
            ("c10", &[24, 2, 3]),
            ("c11", &[12, 1, 2]),
        ],
    );
}

#[test]
fn squeezefcn_spatial_sizes() {
    assert_sizes(
        ModelKind::SqueezeFcn,
        &[
            ("head1", &[12, 94, 168]),
            ("head3", &[16, 46, 83]),
            ("head_pool", &[16, 23, 41]),
            ("fire3", &[32, 23, 41]),
            ("body1_pool", &[32, 11, 20]),
            ("fire7", &[64, 11, 20]),
            ("body2_pool", &[64, 5, 10]),
            ("fire8", &[64, 5, 10]),
            ("tail1", &[48, 3, 5]),
            ("tail2", &[32, 2, 3]),
            ("tail3", &[12, 1, 2]),
        ],
    );
}

#[test]
fn frfcn_spatial_sizes() {
    assert_sizes(
        ModelKind::Frfcn,
        &[
            ("head1", &[12, 94, 168]),
            ("head_pool", &[16, 23, 41]),
            ("body1_pool", &[32, 11, 20]),
            ("body2_pool", &[64, 5, 10]),
            ("fire8", &[64, 5, 10]),
            ("tail1", &[32, 3, 5]),
            ("tail2", &[16, 2, 3]),
            ("tail3", &[16, 1, 2]),
            ("encoder", &[64]),
            ("decoder", &[12, 64]),
            ("step_head", &[2]),
        ],
    );
}

#[test]
fn nvidia_spatial_sizes() {
    assert_sizes(
        ModelKind::Nvidia,
        &[
            ("c1", &[24, 45, 82]),
            ("c2", &[36, 21, 39]),
            ("c3", &[48, 9, 18]),
            ("c4", &[64, 4, 8]),
            ("c5", &[64, 2, 6]),
            ("fc1", &[250]),
            ("fc2", &[100]),
            ("fc3", &[24]),
        ],
    );
}

#[test]
fn compute_is_in_the_specs_range() {
    let d = flex();
    // Spec: FCN ~60 M, SqueezeFCN ~110 M, F-RFCN ~350 M (~58 M streamed), Nvidia* ~106 M.
    let expect = [
        (ModelKind::Fcn, 60e6),
        (ModelKind::SqueezeFcn, 110e6),
        (ModelKind::Frfcn, 350e6),
        (ModelKind::Nvidia, 106e6),
    ];
    for (kind, macs) in expect {
        let info = ModelInfo::of(kind, &d);
        let ratio = info.macs as f64 / macs;
        assert!((0.9..1.1).contains(&ratio), "{kind}: {} MACs, spec ~{macs}", info.macs);
        if kind == ModelKind::Frfcn {
            let s = info.streaming_macs.unwrap() as f64 / 58e6;
            assert!((0.9..1.1).contains(&s), "frfcn streamed: {:?}", info.streaming_macs);
        } else {
            assert_eq!(info.streaming_macs, None);
        }
    }
}

#[test]
fn outputs_are_b_12_2_in_unit_range() {
    let d = flex();
    for kind in ModelKind::ALL {
        let net = ModelConfig::new(kind).init(&d).valid();
        let y = net.forward(random_window(3, &d));
        assert_eq!(y.dims(), [3, 12, 2], "{kind}");
        let v: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap();
        assert!(v.iter().all(|x| (0.0..=1.0).contains(x)), "{kind}: output outside [0, 1]");
    }
}

#[test]
fn elu_gradient_is_finite_for_large_inputs() {
    let d = flex().autodiff();
    let x = Tensor::<1>::from_floats([-100.0, -1.0, 0.0, 1.0, 90.0, 100.0, 1000.0], &d).require_grad();
    let y = elu(x.clone());
    let grads = y.clone().sum().backward();
    let g: Vec<f32> = x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
    assert!(g.iter().all(|v| v.is_finite()), "ELU gradient not finite: {g:?}");
    // d/dx elu = 1 for x > 0, exp(x) for x < 0.
    let want = [(-100f32).exp(), (-1f32).exp(), 1.0, 1.0, 1.0, 1.0, 1.0];
    for (a, b) in g.iter().zip(want) {
        assert!((a - b).abs() < 1e-6, "{g:?}");
    }
    let v: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap();
    assert!((v[0] - ((-100f32).exp() - 1.0)).abs() < 1e-6 && v[6] == 1000.0, "{v:?}");
}

#[test]
fn training_step_gradients_are_finite_for_every_net() {
    // Training mode (autodiff device): dropout and batch statistics active.
    let d = flex().autodiff();
    for kind in ModelKind::ALL {
        let net = ModelConfig::new(kind).init(&d);
        let y = net.forward(random_window(2, &d));
        let target = Tensor::<3>::random([2, 12, 2], Distribution::Uniform(0.0, 1.0), &d);
        let loss = (y - target).powi_scalar(2).mean();
        let grads = loss.backward();
        let mut finite = true;
        let mut count = 0;
        net.visit(&mut GradCheck { grads: &grads, finite: &mut finite, count: &mut count });
        assert!(finite, "{kind}: a gradient is not finite");
        assert!(count > 0, "{kind}: no parameter received a gradient");
    }
}

struct GradCheck<'a> {
    grads: &'a burn::tensor::Gradients,
    finite: &'a mut bool,
    count: &'a mut usize,
}

impl burn::module::ModuleVisitor for GradCheck<'_> {
    fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
        if let Some(g) = p.val().grad(self.grads) {
            *self.count += 1;
            let v: Vec<f32> = g.into_data().try_to_vec::<f32>().unwrap();
            *self.finite &= v.iter().all(|x| x.is_finite());
        }
    }
}

#[test]
fn flex_and_ndarray_agree() {
    let dir = tempfile::tempdir().unwrap();
    let f = flex();
    let n = DeviceKind::Ndarray.device();
    for kind in ModelKind::ALL {
        let net = ModelConfig::new(kind).init(&f);
        let path = dir.path().join(format!("{kind}.bpk"));
        net.clone().save_file(&path).unwrap();
        let on_ndarray: Net = ModelConfig::new(kind).init(&n).load_file(&path);
        let x = random_window(2, &f);
        let data: TensorData = x.clone().into_data();
        let a = net.valid().forward(x);
        let b = on_ndarray.valid().forward(Tensor::from_data(data, &n));
        let diff: f32 = (a - Tensor::from_data(b.into_data(), &f)).abs().max().into_scalar();
        assert!(diff < 1e-4, "{kind}: flex vs ndarray max abs diff {diff}");
    }
}

#[test]
fn streaming_frfcn_equals_windowed_forward() {
    let d = flex();
    let Net::Frfcn(model) = ModelConfig::new(ModelKind::Frfcn).init(&d) else { unreachable!() };
    let frames: Vec<Tensor<4>> = (0..9)
        .map(|_| Tensor::random([1, 6, HEIGHT, WIDTH], Distribution::Uniform(-0.5, 0.5), &d))
        .collect();
    let windowed = model.valid();
    let mut stream = FrfcnStream::new(&model);
    let mut compared = 0;
    for (i, f) in frames.iter().enumerate() {
        let out = stream.push(f.clone());
        if i < 5 {
            assert!(out.is_none(), "prediction before six frames");
            continue;
        }
        let window = Tensor::cat(frames[i - 5..=i].to_vec(), 1); // [1, 36, H, W], oldest first
        let want = windowed.forward(window, &mut drive::models::Trace::off());
        let diff = max_abs_diff(out.unwrap(), want);
        assert!(diff < 1e-5, "frame {i}: streaming vs windowed max abs diff {diff}");
        compared += 1;
    }
    assert_eq!(compared, 4);
    stream.reset();
    assert_eq!(stream.frames_seen(), 0);
}

#[test]
fn checkpoint_round_trip_gives_the_same_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let d = flex();
    for kind in ModelKind::ALL {
        let cfg = ModelConfig::new(kind);
        let net = cfg.init(&d);
        let ckpt = dir.path().join(kind.name());
        let meta = Meta::new(&net, cfg.clone(), serde_json::json!({"test": true}));
        checkpoint::save(&ckpt, &net, &meta).unwrap();
        // Saving again over an existing checkpoint replaces it.
        checkpoint::save(&ckpt, &net, &meta).unwrap();
        let (loaded, meta2) = checkpoint::load(&ckpt, &d).unwrap();
        assert_eq!(loaded.kind(), kind);
        assert_eq!(meta2.model, cfg);
        assert_eq!(meta2.params, net.trainable_params());
        let x = random_window(2, &d);
        let diff = max_abs_diff(net.valid().forward(x.clone()), loaded.valid().forward(x));
        assert_eq!(diff, 0.0, "{kind}");
    }
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "temporary directories left behind");
}

#[test]
fn loading_a_non_checkpoint_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let err = checkpoint::load(dir.path(), &flex()).unwrap_err().to_string();
    assert!(err.contains("not a drive checkpoint"), "{err}");
    std::fs::write(dir.path().join("model.json"), "{\"format\": 1}").unwrap();
    let err = format!("{:#}", checkpoint::load(dir.path(), &flex()).unwrap_err());
    assert!(err.contains("model.json"), "{err}");
}
