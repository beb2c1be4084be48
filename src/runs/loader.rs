//! Samples -> ready tensors for training. Frames are decoded on demand in
//! parallel (rayon), resized to the nets' 94x168, and kept in a bounded LRU
//! cache, so memory depends on `cache_frames`, not on the data set. A
//! background thread prepares the next batches while the current one trains.

use std::num::NonZeroUsize;
use std::sync::mpsc::{Receiver, sync_channel};
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result};
use burn::tensor::{Device, Tensor, TensorData};
use lru::LruCache;
use rayon::prelude::*;

use super::dataset::{Dataset, Sample};
use super::decode;
use crate::facts::{HEIGHT, STEREO_CHANNELS, WIDTH};

const FRAME_BYTES: usize = HEIGHT * WIDTH * 3;

type Key = (u32, u32, u8);

pub struct Loader {
    pub ds: Arc<Dataset>,
    cache: Mutex<LruCache<Key, Arc<Vec<u8>>>>,
    lut: [f32; 256],
}

/// Inputs `[n, 36, 94, 168]` and targets `[n, 12, 2]` as flat f32, plus the
/// samples that could not be read (a corrupt frame skips its window).
pub struct Batch {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub samples: Vec<Sample>,
    pub skipped: Vec<(Sample, String)>,
}

impl Batch {
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Moves the buffers into tensors on `device` (no copy on the CPU backends).
    pub fn into_tensors(self, channels: usize, steps: usize, device: &Device) -> (Tensor<4>, Tensor<3>) {
        let n = self.len();
        let x = Tensor::from_data(TensorData::new(self.x, [n, channels, HEIGHT, WIDTH]), device);
        let y = Tensor::from_data(TensorData::new(self.y, [n, steps, 2]), device);
        (x, y)
    }
}

/// `u8 / 255 - 0.5`, the nets' pixel scale.
pub fn pixel_lut() -> [f32; 256] {
    std::array::from_fn(|v| v as f32 / 255.0 - 0.5)
}

/// One RGB8 frame at the nets' size -> its three colour planes (`3 * H * W`),
/// mirrored left-right for the flip twin. Training and closed-loop driving
/// both go through here, so the nets see the same pixels in both.
pub fn write_planes(lut: &[f32; 256], rgb: &[u8], mirror: bool, out: &mut [f32]) {
    for k in 0..3 {
        let plane = &mut out[k * HEIGHT * WIDTH..(k + 1) * HEIGHT * WIDTH];
        for h in 0..HEIGHT {
            let row = &rgb[h * WIDTH * 3..(h + 1) * WIDTH * 3];
            let o = &mut plane[h * WIDTH..(h + 1) * WIDTH];
            if mirror {
                for (w, v) in o.iter_mut().enumerate() {
                    *v = lut[row[(WIDTH - 1 - w) * 3 + k] as usize];
                }
            } else {
                for (w, v) in o.iter_mut().enumerate() {
                    *v = lut[row[w * 3 + k] as usize];
                }
            }
        }
    }
}

impl Loader {
    pub fn new(ds: Arc<Dataset>) -> Self {
        let cap = NonZeroUsize::new(ds.cfg.cache_frames.max(1)).expect("non-zero");
        let lut = pixel_lut();
        Self { ds, cache: Mutex::new(LruCache::new(cap)), lut }
    }

    pub fn channels(&self) -> usize {
        self.ds.cfg.frames_in * STEREO_CHANNELS
    }

    pub fn steps(&self) -> usize {
        self.ds.cfg.steps_out
    }

    /// One camera frame at the nets' size, RGB8, from the cache or decoded now.
    pub fn frame(&self, run: u32, frame: u32, cam: u8) -> Result<Arc<Vec<u8>>> {
        let key = (run, frame, cam);
        if let Some(hit) = self.cache.lock().expect("cache lock").get(&key) {
            return Ok(hit.clone());
        }
        let r = &self.ds.runs[run as usize];
        let f = &r.index.frames[frame as usize];
        let (loc, dec) = if cam == 0 { (f.left, r.index.left_decoder) } else { (f.right, r.index.right_decoder) };
        let bytes = r.reader.lock().expect("reader lock").fetch(loc)?;
        let side = if cam == 0 { "left" } else { "right" };
        let (img, _) = decode::image(dec, &bytes)
            .with_context(|| format!("{}: {side} camera frame {frame} (t = {} ns)", r.index.path.display(), f.t_ns))?;
        let img = decode::to_net_size(img, WIDTH as u32, HEIGHT as u32);
        let data = Arc::new(img.into_raw());
        self.cache.lock().expect("cache lock").put(key, data.clone());
        Ok(data)
    }

    /// Writes one sample's input (`channels * H * W`) and targets (`steps * 2`).
    pub fn sample(&self, s: Sample, x: &mut [f32], y: &mut [f32]) -> Result<()> {
        let r = &self.ds.runs[s.run as usize];
        let w = r.index.window(s.end).with_context(|| format!("{}: frame {} ends no window", r.index.path.display(), s.end))?;
        for (i, &fi) in w.inputs.iter().enumerate() {
            for cam in 0..2u8 {
                // The mirrored twin: the left input sees the mirrored right camera.
                let src = if s.flip { 1 - cam } else { cam };
                let img = self.frame(s.run, fi, src)?;
                let ch = 6 * i + 3 * cam as usize;
                write_planes(&self.lut, &img, s.flip, &mut x[ch * HEIGHT * WIDTH..(ch + 3) * HEIGHT * WIDTH]);
            }
        }
        self.ds.commands_into(s, &w, y);
        Ok(())
    }

    /// Assembles the samples that can be read, in parallel, each written in
    /// place into the batch buffer (no per-sample copies).
    pub fn batch(&self, samples: &[Sample]) -> Batch {
        let (xn, yn) = (self.channels() * HEIGHT * WIDTH, self.steps() * 2);
        let mut x = vec![0f32; xn * samples.len()];
        let mut y = vec![0f32; yn * samples.len()];
        let errors: Vec<Option<String>> = x
            .par_chunks_mut(xn)
            .zip(y.par_chunks_mut(yn))
            .zip(samples.par_iter())
            .map(|((xs, ys), &s)| self.sample(s, xs, ys).err().map(|e| format!("{e:#}")))
            .collect();
        let mut b = Batch { x, y, samples: Vec::with_capacity(samples.len()), skipped: Vec::new() };
        // Close the gaps left by unreadable samples (rare: corrupt frames).
        let mut kept = 0;
        for (i, (s, err)) in samples.iter().zip(errors).enumerate() {
            match err {
                None => {
                    if kept != i {
                        b.x.copy_within(i * xn..(i + 1) * xn, kept * xn);
                        b.y.copy_within(i * yn..(i + 1) * yn, kept * yn);
                    }
                    b.samples.push(*s);
                    kept += 1;
                }
                Some(e) => b.skipped.push((*s, e)),
            }
        }
        b.x.truncate(kept * xn);
        b.y.truncate(kept * yn);
        b
    }

    /// Batches of `batch_size` over `samples`, prepared `prefetch` ahead on a
    /// background thread.
    pub fn batches(self: &Arc<Self>, samples: Vec<Sample>, batch_size: usize) -> Receiver<Batch> {
        let (tx, rx) = sync_channel(self.ds.cfg.prefetch.max(1));
        let me = self.clone();
        std::thread::spawn(move || {
            for chunk in samples.chunks(batch_size.max(1)) {
                if tx.send(me.batch(chunk)).is_err() {
                    break; // the consumer stopped
                }
            }
        });
        rx
    }

    pub fn cached_frames(&self) -> usize {
        self.cache.lock().expect("cache lock").len()
    }

    pub fn frame_bytes() -> usize {
        FRAME_BYTES
    }
}
