//! Whether a net's saliency means something, on the built-in world, where
//! the renderer knows which pixels show the path's edges: the share of the
//! saliency mass on those pixels against their share of the image, the
//! same for the net with freshly initialised weights (Adebayo et al.
//! 2018's randomisation check: a map that does not change with the
//! weights shows the image, not the net), and a deletion check (blanking
//! the most salient pixels should move the steering more than blanking as
//! many at random).

use std::collections::VecDeque;
use std::time::Instant;

use anyhow::Result;
use burn::tensor::Device;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::facts::{HEIGHT, WIDTH};
use crate::models::{FRAMES, ModelConfig, Net};
use crate::plan::Plan;
use crate::plan::saliency::Saliency;
use crate::runs::loader::{pixel_lut, write_planes};
use crate::sim::car::HZ;
use crate::sim::closed_loop::{JPEG_QUALITY, decode_jpeg, placed, trials};
use crate::sim::expert::Expert;
use crate::sim::render::{Condition, Rig, Scene};
use crate::sim::stereo::StereoRenderer;
use crate::sim::track::Track;

/// The frames a check looks at.
#[derive(Clone, Debug)]
pub struct CheckOptions {
    /// Windows scored (each one newest frame, both cameras).
    pub frames: usize,
    /// Picks the tracks (from the closed-loop protocol's held-out seeds)
    /// and the random pixels of the deletion check.
    pub seed: u64,
    /// The share of pixels the deletion check blanks.
    pub blank: f64,
    pub threads: usize,
    /// Where to write the first windows' overlays and edge masks as PNG.
    pub png: Option<std::path::PathBuf>,
}

impl Default for CheckOptions {
    fn default() -> Self {
        Self { frames: 200, seed: 7, blank: 0.05, threads: 1, png: None }
    }
}

/// A net's figures (means over the frames, both cameras).
#[derive(Clone, Debug, Serialize)]
pub struct Figures {
    pub net: String,
    pub frames: usize,
    /// Edge pixels as a share of the image.
    pub edge_share: f64,
    /// The saliency mass on them, as a share of the map's mass.
    pub edge_mass: f64,
    /// `edge_mass / edge_share`: 1 is a map blind to the edges.
    pub edge_ratio: f64,
    /// The same ratio for the same net with freshly initialised weights.
    pub random_init_edge_ratio: f64,
    /// Mean |change of step-0 steering| (0..1 scale) when the most salient
    /// `blank` share of each camera's pixels is set to grey in every frame.
    pub deletion_salient: f64,
    /// The same, blanking as many pixels chosen at random.
    pub deletion_random: f64,
    /// The cross-check, input gradient x input on the newest frame
    /// ([`crate::eval::gradient`]): its edge ratio, for the trained and the
    /// fresh net, and its deletion check (the same random baseline applies).
    pub gradient_edge_ratio: f64,
    pub gradient_random_init_edge_ratio: f64,
    pub gradient_deletion_salient: f64,
    /// Median milliseconds of the plan's forward pass and of the saliency after it.
    pub forward_ms: f64,
    pub saliency_ms: f64,
}

/// One scored window: the net's input and the newest frame's edge masks.
struct Sample {
    x: Vec<f32>,
    edges: [Vec<bool>; 2],
    /// The newest frame as decoded, RGB8 (left, right).
    rgb: [Vec<u8>; 2],
}

/// The windows: the expert drives held-out tracks, day and night, and every
/// 0.3 s the last six frames 0.1 s apart (after a JPEG round trip, as a
/// recording holds them) make one window.
fn samples(o: &CheckOptions) -> Result<Vec<Sample>> {
    const PER_TRACK: usize = 20;
    let tracks = o.frames.div_ceil(PER_TRACK);
    let rig = Rig::new(WIDTH, HEIGHT);
    let renderer = StereoRenderer::new(rig);
    let lut = pixel_lut();
    let stride = (HZ / 10.0).round() as u64; // ticks per 0.1 s
    let mut out = Vec::with_capacity(o.frames);
    for trial in trials(tracks, &[false], &[Condition::Day, Condition::Night], 0.0, o.seed) {
        let track = Track::generate(trial.seed, trial.shape, trial.reverse);
        let scene = Scene::new(track, trial.look(), trial.seed);
        let mut expert = Expert::new(trial.seed, &scene.look);
        let mut car = placed(&scene.track, 0);
        let mut frames: VecDeque<Vec<f32>> = VecDeque::new();
        let mut tick = 0u64;
        while out.len() < o.frames && out.len() < (trial.index + 1) * PER_TRACK {
            if tick % stride == 0 {
                let [l, r] = renderer.render_jpeg(&scene, &car, tick as f32 / HZ, tick, JPEG_QUALITY);
                let rgb = [decode_jpeg(&l)?, decode_jpeg(&r)?];
                let mut planes = vec![0f32; 6 * HEIGHT * WIDTH];
                write_planes(&lut, &rgb[0], false, &mut planes[..3 * HEIGHT * WIDTH]);
                write_planes(&lut, &rgb[1], false, &mut planes[3 * HEIGHT * WIDTH..]);
                frames.push_back(planes);
                if frames.len() > FRAMES {
                    frames.pop_front();
                }
                // A window every third frame once six are there.
                if frames.len() == FRAMES && (tick / stride).is_multiple_of(3) {
                    out.push(Sample { x: frames.iter().flatten().copied().collect(), edges: renderer.edge_masks(&scene, &car), rgb });
                }
            }
            let c = expert.command(&car, &scene.track);
            car.step(c.steering, c.motor);
            tick += 1;
        }
    }
    Ok(out)
}

/// Mass of `map` on `mask`, as a share of all its mass (None for an all-zero map).
fn mass_on(map: &[f32], mask: &[bool]) -> Option<f64> {
    let total: f64 = map.iter().map(|&v| v as f64).sum();
    (total > 0.0).then(|| map.iter().zip(mask).filter(|(_, m)| **m).map(|(&v, _)| v as f64).sum::<f64>() / total)
}

/// The window with the pixels `which` picks per camera set to grey (0 after
/// the input scaling) in every frame.
fn blanked(x: &[f32], which: &[Vec<usize>; 2]) -> Vec<f32> {
    let mut y = x.to_vec();
    let hw = HEIGHT * WIDTH;
    for f in 0..FRAMES {
        for (cam, pixels) in which.iter().enumerate() {
            for c in 0..3 {
                let plane = (f * 6 + cam * 3 + c) * hw;
                for &p in pixels {
                    y[plane + p] = 0.0;
                }
            }
        }
    }
    y
}

/// The `n` most salient pixels of a map.
fn top(map: &[f32], n: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..map.len()).collect();
    idx.sort_by(|&a, &b| map[b].total_cmp(&map[a]));
    idx.truncate(n);
    idx
}

struct Edges {
    share: f64,
    mass: f64,
}

/// Edge share and saliency mass over the samples, both cameras.
/// `each` gets the window's step-0 steering and the pass's and the saliency's milliseconds.
fn edge_figures(plan: &mut Plan, samples: &[Sample], mut each: impl FnMut(&mut Plan, &Sample, &Saliency, f64, (f64, f64))) -> Edges {
    let mut acc = EdgeMass::default();
    for s in samples {
        let t0 = Instant::now();
        let steer = plan.forward(&s.x)[0][0] as f64;
        let t1 = Instant::now();
        let sal = plan.saliency();
        let ms = ((t1 - t0).as_secs_f64() * 1e3, t1.elapsed().as_secs_f64() * 1e3);
        acc.add(s, &sal.cameras);
        each(plan, s, &sal, steer, ms);
    }
    acc.edges()
}

/// [`edge_figures`] for the input gradient x input maps; `each` gets them.
fn gradient_edges(net: &Net, samples: &[Sample], mut each: impl FnMut(&Sample, &[Vec<f32>; 2])) -> Result<Edges> {
    let grad = crate::eval::gradient::InputGradient::new(net);
    let mut acc = EdgeMass::default();
    for s in samples {
        let maps = grad.maps(&s.x)?;
        acc.add(s, &maps);
        each(s, &maps);
    }
    Ok(acc.edges())
}

/// The edge pixels' share of the image and the maps' mass on them, summed
/// per camera image whose map has any mass, for [`Edges`]' means.
#[derive(Default)]
struct EdgeMass {
    share: f64,
    mass: f64,
    n: usize,
}

impl EdgeMass {
    fn add(&mut self, s: &Sample, maps: &[Vec<f32>; 2]) {
        for (map, m) in maps.iter().zip(&s.edges) {
            if let Some(on) = mass_on(map, m) {
                self.share += m.iter().filter(|e| **e).count() as f64 / m.len() as f64;
                self.mass += on;
                self.n += 1;
            }
        }
    }

    fn edges(&self) -> Edges {
        let n = self.n.max(1) as f64;
        Edges { share: self.share / n, mass: self.mass / n }
    }
}

/// The figures of `net` (named `name`), whose architecture `config` builds
/// freshly initialised for the randomisation check.
pub fn check(net: &Net, config: &ModelConfig, name: &str, o: &CheckOptions) -> Result<Figures> {
    let samples = samples(o)?;
    anyhow::ensure!(!samples.is_empty(), "no frames to score (--frames 0?)");
    let mut plan = Plan::new(net, o.threads)?;
    let n_blank = ((HEIGHT * WIDTH) as f64 * o.blank).round() as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed ^ 0x626c_616e_6b);
    let (mut del_sal, mut del_rnd) = (0f64, 0f64);
    let (mut fwd_t, mut sal_t) = (Vec::new(), Vec::new());
    if let Some(dir) = &o.png {
        write_pngs(&mut plan, &samples, dir, name)?;
    }
    let trained = edge_figures(&mut plan, &samples, |plan, s, sal, base, (fwd_ms, sal_ms)| {
        fwd_t.push(fwd_ms);
        sal_t.push(sal_ms);
        let salient = [top(&sal.cameras[0], n_blank), top(&sal.cameras[1], n_blank)];
        let random: [Vec<usize>; 2] = std::array::from_fn(|_| {
            let mut all: Vec<usize> = (0..HEIGHT * WIDTH).collect();
            all.shuffle(&mut rng);
            all.truncate(n_blank);
            all
        });
        del_sal += (plan.forward(&blanked(&s.x, &salient))[0][0] as f64 - base).abs();
        del_rnd += (plan.forward(&blanked(&s.x, &random))[0][0] as f64 - base).abs();
    });
    let device = Device::flex();
    device.seed(o.seed ^ rng.random::<u64>());
    let fresh = config.init(&device);
    let random = edge_figures(&mut Plan::new(&fresh, o.threads)?, &samples, |_, _, _, _, _| {});
    let mut grad_del = 0f64;
    let grad = gradient_edges(net, &samples, |s, maps| {
        let base = plan.forward(&s.x)[0][0] as f64;
        let salient = [top(&maps[0], n_blank), top(&maps[1], n_blank)];
        grad_del += (plan.forward(&blanked(&s.x, &salient))[0][0] as f64 - base).abs();
    })?;
    let grad_fresh = gradient_edges(&fresh, &samples, |_, _| {})?;
    let n = samples.len() as f64;
    Ok(Figures {
        net: name.to_string(),
        frames: samples.len(),
        edge_share: trained.share,
        edge_mass: trained.mass,
        edge_ratio: trained.mass / trained.share,
        random_init_edge_ratio: random.mass / random.share,
        deletion_salient: del_sal / n,
        deletion_random: del_rnd / n,
        gradient_edge_ratio: grad.mass / grad.share,
        gradient_random_init_edge_ratio: grad_fresh.mass / grad_fresh.share,
        gradient_deletion_salient: grad_del / n,
        forward_ms: crate::eval::stats::median(&fwd_t),
        saliency_ms: crate::eval::stats::median(&sal_t),
    })
}

/// The first windows' left camera with its saliency, and with its edge
/// mask in red, as `DIR/NET-NN-saliency.png` and `DIR/NET-NN-edges.png`.
fn write_pngs(plan: &mut Plan, samples: &[Sample], dir: &std::path::Path, name: &str) -> Result<()> {
    use anyhow::Context;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let stem: String = name.trim_end_matches('/').rsplit('/').take(2).collect::<Vec<_>>().into_iter().rev().collect::<Vec<_>>().join("-");
    for (i, s) in samples.iter().take(8).enumerate() {
        plan.forward(&s.x);
        let sal = plan.saliency();
        let shown = crate::viz::overlay(&s.rgb[0], (WIDTH, HEIGHT), &sal.cameras[0], (HEIGHT, WIDTH));
        let mut edges = s.rgb[0].clone();
        for (p, e) in edges.chunks_exact_mut(3).zip(&s.edges[0]) {
            if *e {
                p.copy_from_slice(&[255, 0, 0]);
            }
        }
        for (what, px) in [("saliency", shown), ("edges", edges)] {
            let path = dir.join(format!("{stem}-{i:02}-{what}.png"));
            image::save_buffer(&path, &px, WIDTH as u32, HEIGHT as u32, image::ExtendedColorType::Rgb8).with_context(|| format!("writing {}", path.display()))?;
        }
    }
    Ok(())
}
