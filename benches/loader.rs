//! Loader throughput: windows per second into ready `[32, 36, 94, 168]`
//! tensors, on 2 threads, with a frame cache far smaller than the data
//! (every frame is decoded from its JPEG: the cold path training meets when
//! epochs draw 0.1% of the windows). `cargo bench --bench loader`.

use std::sync::Arc;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use drive::device::{DeviceKind, init_threads};
use drive::runs::config::DataConfig;
use drive::runs::dataset::{Dataset, find_runs};
use drive::runs::loader::Loader;
use drive::topics::TopicMap;
use rand::SeedableRng;
use rand::seq::SliceRandom;

fn loader(c: &mut Criterion) {
    init_threads(Some(2));
    let device = DeviceKind::Flex.device();
    let files = find_runs(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data-fixtures")).unwrap();
    let files: Vec<_> = files.into_iter().filter(|f| !f.to_string_lossy().contains("broken")).collect();
    let mut g = c.benchmark_group("loader_2threads");
    g.sample_size(20).measurement_time(Duration::from_secs(6)).warm_up_time(Duration::from_secs(1));
    for (name, cache) in [("cold_cache16", 16usize), ("warm_cache4096", 4096)] {
        let cfg = DataConfig { cache_frames: cache, ..DataConfig::default() };
        let ds = Arc::new(Dataset::open(&files, &TopicMap::default(), &cfg).unwrap());
        let loader = Loader::new(ds.clone());
        let mut samples = ds.samples_of(&[0, 1]);
        samples.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
        let mut at = 0;
        g.throughput(Throughput::Elements(32));
        g.bench_function(format!("batch32_{name}"), |b| {
            b.iter(|| {
                let s: Vec<_> = (0..32).map(|i| samples[(at + i) % samples.len()]).collect();
                at += 32;
                let batch = loader.batch(&s);
                let (x, y) = batch.into_tensors(36, 12, &device);
                (x.dims(), y.dims())
            })
        });
    }
    g.finish();
}

criterion_group!(benches, loader);
criterion_main!(benches);
