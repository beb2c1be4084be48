//! The batch-1 inference plan against burn's own forward pass, on the
//! shipped nets and real fixture windows, on every instruction set this
//! CPU has, with one and two threads, with the 3x3 stride-1 layers on the
//! direct kernel and on Winograd F(4x4, 3x3).

use std::path::PathBuf;
use std::sync::Arc;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use drive::kernels::Isa;
use drive::models::{CHANNELS, HEIGHT, ModelKind, Net, WIDTH};
use drive::plan::{ConvAlgo, Plan};
use drive::runs::config::DataConfig;
use drive::runs::dataset::Dataset;
use drive::runs::loader::Loader;
use drive::topics::TopicMap;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn windows(n: usize) -> Vec<Vec<f32>> {
    let ds = Arc::new(Dataset::open(&[root().join("data-fixtures/run-000-day-ccw.mcap")], &TopicMap::default(), &DataConfig::default()).unwrap());
    let all = ds.samples_of(&[0]);
    let picked: Vec<_> = (0..n).map(|i| all[i * all.len() / n]).collect();
    let b = Loader::new(ds).batch(&picked);
    b.x.chunks(CHANNELS * HEIGHT * WIDTH).map(<[f32]>::to_vec).collect()
}

fn burn_forward(net: &Net, x: &[f32], dev: &Device) -> Vec<f32> {
    let t = Tensor::<4>::from_data(TensorData::new(x.to_vec(), [1, CHANNELS, HEIGHT, WIDTH]), dev);
    net.forward(t).into_data().try_to_vec::<f32>().unwrap()
}

#[test]
fn the_plan_matches_burn_on_every_net_isa_and_thread_count() {
    let dev = Device::flex();
    let xs = windows(3);
    for kind in ModelKind::ALL {
        let (net, _) = drive::checkpoint::load(&root().join("models").join(kind.name()), &dev).unwrap();
        let net = net.valid();
        let want: Vec<Vec<f32>> = xs.iter().map(|x| burn_forward(&net, x, &dev)).collect();
        for isa in Isa::available() {
            // The fallbacks once; the ISA the product runs on with one and two threads.
            let best = isa == Isa::detect();
            // Each 3x3 stride-1 layer forced to each algorithm, whatever tuning would pick.
            for algo in [ConvAlgo::Direct, ConvAlgo::Winograd] {
                for threads in if best { vec![1, 2] } else { vec![2] } {
                    let mut plan = Plan::with_algo(&net, threads, isa, algo).unwrap();
                    // Nvidia's 3x3 layers are unpadded: Winograd takes only its 5x5
                    // stride-2 layers rearranged space-to-depth into 3x3 ones (the
                    // first, from the window; the second, after a copy step, where
                    // its 24 channels fill whole vectors: 8 lanes).
                    let forced = algo == ConvAlgo::Winograd;
                    assert_eq!(plan.winograd_steps() > 0, forced, "{kind} {algo:?}: {} Winograd layers", plan.winograd_steps());
                    let copies = plan.profile().iter().filter(|(l, _)| l == "space-to-depth").count();
                    let want_copies = usize::from(kind == ModelKind::Nvidia && forced && isa.lanes() == 8);
                    assert_eq!(copies, want_copies, "{kind} on {isa:?} ({algo:?}): space-to-depth copies");
                    for (x, w) in xs.iter().zip(&want).take(if best { 3 } else { 1 }) {
                        let got: Vec<f32> = plan.forward(x).iter().flatten().copied().collect();
                        let diff = got.iter().zip(w).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
                        assert!(diff < 1e-4, "{kind} on {isa:?} ({algo:?}) with {threads} threads: max diff {diff}");
                    }
                }
            }
        }
    }
}

#[test]
fn frfcn_halves_match_burns_per_frame_cnn_and_head() {
    let dev = Device::flex();
    let (net, _) = drive::checkpoint::load(&root().join("models/frfcn"), &dev).unwrap();
    let Net::Frfcn(m) = net.valid() else { unreachable!() };
    let x = &windows(1)[0];
    let mut plan = Plan::new(&Net::Frfcn(m.clone()), 2).unwrap();
    let per = 6 * HEIGHT * WIDTH;
    let frames = Tensor::<4>::from_data(TensorData::new(x.clone(), [6, 6, HEIGHT, WIDTH]), &dev);
    let emb_burn = m.cnn.forward(frames, &mut drive::models::Trace::off()).into_data().try_to_vec::<f32>().unwrap();
    let emb: Vec<[f32; 32]> = (0..6).map(|f| plan.embed(&x[f * per..(f + 1) * per])).collect();
    for (a, b) in emb.iter().flatten().zip(&emb_burn) {
        assert!((a - b).abs() < 1e-4, "{a} vs {b}");
    }
    let e = Tensor::<3>::from_data(TensorData::new(emb_burn, [1, 6, 32]), &dev);
    let want = m.predict(e, &mut drive::models::Trace::off()).into_data().try_to_vec::<f32>().unwrap();
    let got: Vec<f32> = plan.predict(&emb).iter().flatten().copied().collect();
    for (a, b) in got.iter().zip(&want) {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }
}

#[test]
fn batched_scoring_matches_burns_batched_forward() {
    // Validation and `drive eval --checkpoint` send batches through
    // plan::batch: 5 windows over 1, 2 and 3 workers (uneven shares, one
    // worker with nothing to do) must give burn's [5][12][2] in order.
    use drive::plan::batch::Inference;
    let dev = Device::flex();
    let xs = windows(5);
    let flat: Vec<f32> = xs.concat();
    for kind in ModelKind::ALL {
        let (net, _) = drive::checkpoint::load(&root().join("models").join(kind.name()), &dev).unwrap();
        let t = Tensor::<4>::from_data(TensorData::new(flat.clone(), [5, CHANNELS, HEIGHT, WIDTH]), &dev);
        let want = net.valid().forward(t).into_data().try_to_vec::<f32>().unwrap();
        for threads in [1, 2, 3, 6] {
            let got = Inference::new(&net, drive::device::DeviceKind::Flex, threads).unwrap().forward(flat.clone()).unwrap();
            assert_eq!(got.len(), want.len());
            let diff = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
            assert!(diff < 1e-4, "{kind} with {threads} workers: max diff {diff}");
        }
        let burn = Inference::new(&net, drive::device::DeviceKind::Ndarray, 1).unwrap().forward(flat.clone()).unwrap();
        let diff = burn.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(diff < 1e-4, "{kind} through burn's ops on ndarray: max diff {diff}");
    }
}
