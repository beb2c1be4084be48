//! Batch-1 inference of the four nets and F-RFCN's streaming step, on 2
//! threads (CI's size), on drive's inference plan and on burn's own ops.
//! `cargo bench --bench inference`.

use std::time::Duration;

use burn::module::Module;
use burn::tensor::{Distribution, Tensor};
use criterion::{Criterion, criterion_group, criterion_main};
use drive::bench::random_window;
use drive::device::{DeviceKind, init_threads};
use drive::models::{FRAMES, FrfcnStream, HEIGHT, ModelConfig, ModelKind, Net, WIDTH};
use drive::plan::Plan;

fn inference(c: &mut Criterion) {
    init_threads(Some(2));
    let d = DeviceKind::Flex.device();
    let mut g = c.benchmark_group("batch1_2threads");
    g.sample_size(20).measurement_time(Duration::from_secs(5)).warm_up_time(Duration::from_secs(1));
    for kind in ModelKind::ALL {
        let net = ModelConfig::new(kind).init(&d).valid();
        let x = random_window(1, &d);
        let xv: Vec<f32> = x.clone().into_data().try_to_vec::<f32>().unwrap();
        let mut plan = Plan::new(&net, 2).unwrap();
        g.bench_function(format!("{kind}_plan"), |b| b.iter(|| plan.forward(&xv)));
        g.bench_function(format!("{kind}_burn"), |b| b.iter(|| net.forward(x.clone()).into_data()));
        if let Net::Frfcn(m) = &net {
            let frame = &xv[..6 * HEIGHT * WIDTH];
            let mut emb: Vec<[f32; 32]> = (0..FRAMES).map(|_| plan.embed(frame)).collect();
            g.bench_function("frfcn_streaming_plan", |b| {
                b.iter(|| {
                    emb.remove(0);
                    emb.push(plan.embed(frame));
                    plan.predict(&emb)
                })
            });
            let mut stream = FrfcnStream::new(m);
            let frame = Tensor::<4>::random([1, 6, HEIGHT, WIDTH], Distribution::Uniform(-0.5, 0.5), &d);
            for _ in 0..FRAMES - 1 {
                stream.push(frame.clone());
            }
            g.bench_function("frfcn_streaming_burn", |b| b.iter(|| stream.push(frame.clone()).unwrap().into_data()));
        }
    }
    g.finish();
}

criterion_group!(benches, inference);
criterion_main!(benches);
