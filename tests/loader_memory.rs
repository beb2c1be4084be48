//! The loader's memory does not grow with the data set: a data set whose
//! decoded frames need ~20x the frame cache goes through the loader while
//! peak RSS is watched. Alone in its own test binary so that no other test
//! allocates at the same time.

use std::sync::Arc;

use drive::runs::config::DataConfig;
use drive::runs::dataset::{Dataset, find_runs};
use drive::runs::loader::Loader;
use drive::sim::{self, Condition, SynthOptions};
use drive::topics::TopicMap;

fn peak_rss_kb() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = s.lines().find(|l| l.starts_with("VmHWM:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

#[test]
fn peak_rss_is_bounded_by_the_cache_not_the_data() {
    let dir = tempfile::tempdir().unwrap();
    let opts = SynthOptions { runs: 6, seconds: 12.0, seed: 11, conditions: vec![Condition::Day, Condition::Night], ..SynthOptions::default() };
    sim::synth(&opts, dir.path(), false).unwrap();
    let cfg = DataConfig { cache_frames: 200, flip: false, prefetch: 2, ..DataConfig::default() };
    let ds = Arc::new(Dataset::open(&find_runs(dir.path()).unwrap(), &TopicMap::default(), &cfg).unwrap());
    let images: usize = ds.runs.iter().map(|r| 2 * r.index.frames.len()).sum();
    let decoded_mb = (images * Loader::frame_bytes()) as f64 / 1e6;
    let cache_mb = (cfg.cache_frames * Loader::frame_bytes()) as f64 / 1e6;
    assert!(images >= 10 * cfg.cache_frames, "data set only {images} images");

    let loader = Arc::new(Loader::new(ds.clone()));
    let samples = ds.samples_of(&(0..ds.runs.len() as u32).collect::<Vec<_>>());
    let batch = 4;
    let batch_mb = (batch * 36 * 94 * 168 * 4) as f64 / 1e6;
    let before = peak_rss_kb();
    let mut seen = 0;
    for b in loader.batches(samples.clone(), batch) {
        assert!(b.skipped.is_empty(), "{:?}", b.skipped.first());
        seen += b.len();
    }
    let growth_mb = (peak_rss_kb().saturating_sub(before)) as f64 / 1e3;
    assert_eq!(seen, samples.len());
    assert!(loader.cached_frames() <= cfg.cache_frames);
    // Cache + the batches in flight (prefetch + one building + one in use) + slack for
    // chunk buffers and allocator pages: far below what the decoded data set needs.
    let bound = cache_mb + (cfg.prefetch + 2) as f64 * batch_mb + 40.0;
    eprintln!(
        "loader memory: {images} images ({decoded_mb:.0} MB decoded), cache {} frames ({cache_mb:.1} MB), \
         {seen} windows, peak RSS grew {growth_mb:.1} MB (bound {bound:.0} MB)",
        cfg.cache_frames
    );
    assert!(growth_mb < bound, "peak RSS grew {growth_mb:.1} MB, bound {bound:.1} MB");
    assert!(growth_mb < decoded_mb / 2.0);
}
