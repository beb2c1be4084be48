//! Rendering + JPEG encoding of stereo frames on 2 threads at the nets'
//! 168x94, the work `drive synth` does per frame (target: >= 300 stereo
//! frames/s). `cargo bench --bench synth`; criterion prints elements/s.

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use drive::device::init_threads;
use drive::sim::synth::{StereoRenderer, simulate};
use drive::sim::{Condition, SynthOptions};
use rayon::prelude::*;

fn render_encode(c: &mut Criterion) {
    init_threads(Some(2));
    let mut g = c.benchmark_group("synth_168x94_2threads");
    g.sample_size(20).measurement_time(Duration::from_secs(5)).warm_up_time(Duration::from_secs(1));
    for condition in [Condition::Day, Condition::Night] {
        let opts = SynthOptions { conditions: vec![condition], seconds: 10.0, ..SynthOptions::default() };
        let spec = opts.run(0);
        let scene = spec.scene();
        let ticks = simulate(&spec, &scene);
        let renderer = StereoRenderer::new(spec.rig);
        let batch = &ticks[60..124];
        g.throughput(Throughput::Elements(batch.len() as u64));
        g.bench_function(format!("stereo_render_jpeg_{}", condition.name()), |b| {
            b.iter(|| {
                batch
                    .par_iter()
                    .enumerate()
                    .map(|(i, t)| renderer.render_jpeg(&scene, &t.car, t.t, i as u64, 85)[0].len())
                    .sum::<usize>()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, render_encode);
criterion_main!(benches);
