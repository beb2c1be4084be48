//! Ground-plane rendering for a low stereo camera on the car.
//!
//! The world is flat, so each pixel's ray meets the ground at a point that
//! is fixed in the car's frame: it is computed once per camera ([`Rays`]),
//! and a frame is then one rotation + translation and a few texture lookups
//! per pixel. Everything the net can learn from is in the picture (path
//! edges, their curvature, the car's offset); nothing encodes the label.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::car::Car;
use super::texture::Texture;
use super::track::Track;

/// Stereo rig on the car: a low mount pitched down, wide field of view.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct Rig {
    pub width: usize,
    pub height: usize,
    pub hfov_deg: f32,
    pub pitch_deg: f32,
    pub mount_height: f32,
    pub baseline: f32,
    /// Camera position ahead of the rear axle.
    pub forward: f32,
}

impl Rig {
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, hfov_deg: 100.0, pitch_deg: 14.0, mount_height: 0.2, baseline: 0.12, forward: 0.25 }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Condition {
    /// Daylight, sun strength and exposure varying per run.
    Day,
    /// Low warm light, long dim sky.
    Dusk,
    /// Dark: the car's headlight cone and sensor noise.
    Night,
    /// Night with a bright moving flashlight spot as a distractor.
    Flashlight,
}

impl Condition {
    pub fn name(self) -> &'static str {
        match self {
            Condition::Day => "day",
            Condition::Dusk => "dusk",
            Condition::Night => "night",
            Condition::Flashlight => "flashlight",
        }
    }
}

/// Per-pixel geometry of one camera, in the car frame (x forward, y left, from the rear axle).
enum Ray {
    Ground { x: f32, y: f32, footprint: f32, dist: f32, headlight: f32 },
    Sky { azimuth: f32, elevation: f32 },
}

pub struct Rays {
    rays: Vec<Ray>,
}

impl Rays {
    /// `side`: +1 left camera, -1 right camera.
    pub fn new(rig: &Rig, side: f32) -> Self {
        let (w, h) = (rig.width as f32, rig.height as f32);
        let f = (w / 2.0) / (rig.hfov_deg.to_radians() / 2.0).tan();
        let (sp, cp) = rig.pitch_deg.to_radians().sin_cos();
        let cam_y = side * rig.baseline / 2.0;
        let mut rays = Vec::with_capacity(rig.width * rig.height);
        for v in 0..rig.height {
            for u in 0..rig.width {
                // Camera frame: x right, y down, z forward; through the pixel centre.
                let xc = (u as f32 + 0.5 - w / 2.0) / f;
                let yc = (v as f32 + 0.5 - h / 2.0) / f;
                let (dx, dy, dz) = (cp - yc * sp, -xc, -sp - yc * cp);
                let norm = (dx * dx + dy * dy + dz * dz).sqrt();
                if dz < -1e-3 {
                    let t = rig.mount_height / -dz;
                    let (gx, gy) = (rig.forward + t * dx, cam_y + t * dy);
                    let dist = t * norm;
                    let grazing = (-dz / norm).max(0.02);
                    let footprint = dist / f / grazing.sqrt();
                    // Headlight: a cone along the car's axis, fading with distance.
                    let ang = gy.atan2(gx - rig.forward);
                    let headlight = (-(ang / 0.5).powi(2)).exp() * 1.6 / (1.0 + (dist / 2.2).powi(2));
                    rays.push(Ray::Ground { x: gx, y: gy, footprint, dist, headlight });
                } else {
                    let azimuth = dy.atan2(dx);
                    let elevation = dz.atan2((dx * dx + dy * dy).sqrt());
                    rays.push(Ray::Sky { azimuth, elevation });
                }
            }
        }
        Self { rays }
    }
}

/// How a run's world looks: surface colours, lighting, markings.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Look {
    pub condition: Condition,
    pub path: [f32; 3],
    pub grass: [f32; 3],
    pub bark: [f32; 3],
    /// Fraction of the surroundings covered by bark / woodchips.
    pub bark_share: f32,
    pub tape: Option<[f32; 3]>,
    pub sky_top: [f32; 3],
    pub sky_horizon: [f32; 3],
    pub light: [f32; 3],
    pub ambient: f32,
    pub headlight: f32,
    pub noise: f32,
    pub edge_roughness: f32,
}

impl Look {
    pub fn random(seed: u64, condition: Condition) -> Self {
        let mut r = ChaCha8Rng::seed_from_u64(seed ^ 0x6c6f_6f6b);
        let jitter = |r: &mut ChaCha8Rng, c: [f32; 3], a: f32| c.map(|v| (v * r.random_range(1.0 - a..1.0 + a)).clamp(0.0, 1.0));
        let path = if r.random_bool(0.6) {
            jitter(&mut r, [0.58, 0.57, 0.55], 0.15) // concrete
        } else {
            jitter(&mut r, [0.66, 0.57, 0.42], 0.12) // sand
        };
        let grass = jitter(&mut r, [0.22, 0.40, 0.13], 0.2);
        let bark = jitter(&mut r, [0.36, 0.24, 0.14], 0.2);
        let bark_share = r.random_range(0.0..0.6);
        let tape = r.random_bool(0.3).then(|| if r.random_bool(0.5) { [0.92, 0.92, 0.88] } else { [0.95, 0.82, 0.15] });
        let sun = r.random_range(0.8..1.3);
        let (sky_top, sky_horizon, light, ambient, headlight, noise) = match condition {
            Condition::Day => ([0.35, 0.55, 0.9], [0.75, 0.85, 0.95], [sun, sun, sun * 0.97], 0.0, 0.0, 0.006),
            Condition::Dusk => {
                let s = r.random_range(0.35..0.55);
                ([0.18, 0.2, 0.38], [0.85, 0.55, 0.35], [s * 1.1, s * 0.85, s * 0.65], 0.0, 0.25, 0.015)
            }
            Condition::Night | Condition::Flashlight => {
                ([0.01, 0.01, 0.03], [0.04, 0.04, 0.07], [0.0, 0.0, 0.0], r.random_range(0.03..0.07), 1.0, 0.035)
            }
        };
        Self {
            condition,
            path,
            grass,
            bark,
            bark_share,
            tape,
            sky_top,
            sky_horizon,
            light,
            ambient,
            headlight,
            noise,
            edge_roughness: r.random_range(0.01..0.05),
        }
    }
}

impl Look {
    /// How much of the road ahead this light shows, 0..1: all of it by day,
    /// about 0.5-0.7 at dusk (darker dusks less), and at night only what the
    /// headlight cone reaches (about 0.3). The expert drives by it, as a
    /// person would, so the speed it sets is something the frames show.
    pub fn visibility(&self) -> f32 {
        match self.condition {
            Condition::Day => 1.0,
            // light[0] = 1.1 s for a dusk level s in 0.35..0.55.
            Condition::Dusk => 0.5 + (self.light[0] / 1.1 - 0.35),
            Condition::Night | Condition::Flashlight => 0.25 + self.ambient,
        }
    }
}

/// Everything static about a run's world.
pub struct Scene {
    pub track: Track,
    pub look: Look,
    seed: u64,
    path_tex: Texture,
    ground_tex: Texture,
    region_tex: Texture,
    /// Tree-line height (rad above the horizon) per degree of world azimuth.
    treeline: Vec<f32>,
}

impl Scene {
    pub fn new(track: Track, look: Look, seed: u64) -> Self {
        let mut r = ChaCha8Rng::seed_from_u64(seed ^ 0x7472_6565);
        let phases: Vec<(f32, f32, f32)> = (1..14).map(|k| (k as f32 * 2.0 + 1.0, r.random_range(0.0..6.3), r.random_range(0.3..1.0) / (k as f32).sqrt())).collect();
        let treeline = (0..360)
            .map(|d| {
                let a = (d as f32).to_radians();
                let v: f32 = phases.iter().map(|(k, p, amp)| amp * (k * a + p).sin()).sum();
                (0.05 + 0.02 * v).max(0.0)
            })
            .collect();
        Self {
            track,
            look,
            seed,
            path_tex: Texture::fbm(seed ^ 1, 256, 0.012, 6),
            ground_tex: Texture::fbm(seed ^ 2, 256, 0.02, 7),
            region_tex: Texture::fbm(seed ^ 3, 64, 0.6, 4),
            treeline,
        }
    }

    /// Which pixels of one camera's view show a path edge: the ground
    /// within one and a half pixel footprints of the rendered edge (its
    /// roughness included), widened by the edge tape's half-width, 2.5 cm,
    /// whether the run has tape or not. What a saliency map should find.
    pub fn edge_mask(&self, rays: &Rays, car: &Car) -> Vec<bool> {
        let (s, c) = car.yaw.sin_cos();
        let half = self.track.width / 2.0;
        rays.rays
            .iter()
            .map(|ray| match *ray {
                Ray::Ground { x, y, footprint, .. } => {
                    let (wx, wy) = (car.x + c * x - s * y, car.y + s * x + c * y);
                    let fp = footprint.max(0.004);
                    let edge = (self.ground_tex.sample(wx * 0.37, wy * 0.37, fp) - 0.5) * 2.0 * self.look.edge_roughness;
                    let d = self.track.distance(wx, wy) + edge;
                    (d - half).abs() < 1.5 * fp + 0.025
                }
                Ray::Sky { .. } => false,
            })
            .collect()
    }

    /// Renders one camera's view into `out` (RGB8, `width * height * 3`).
    /// `t` is the time in seconds (moves the flashlight), `frame` seeds sensor noise.
    // The colour channels index four arrays at once.
    #[allow(clippy::needless_range_loop)]
    pub fn render(&self, rays: &Rays, car: &Car, t: f32, frame: u64, out: &mut [u8]) {
        let l = &self.look;
        let (s, c) = car.yaw.sin_cos();
        let half = self.track.width / 2.0;
        let flash = (l.condition == Condition::Flashlight).then(|| {
            let fx = 1.6 + 0.9 * (0.7 * t).sin();
            let fy = 0.8 * (1.3 * t + 0.5).sin();
            (car.x + c * fx - s * fy, car.y + s * fx + c * fy)
        });
        let mut noise = ChaCha8Rng::seed_from_u64(self.seed.wrapping_mul(0x9e37_79b9).wrapping_add(frame));
        for (ray, px) in rays.rays.iter().zip(out.chunks_exact_mut(3)) {
            let rgb = match *ray {
                Ray::Ground { x, y, footprint, dist, headlight } => {
                    let wx = car.x + c * x - s * y;
                    let wy = car.y + s * x + c * y;
                    let fp = footprint.max(0.004);
                    let edge = (self.ground_tex.sample(wx * 0.37, wy * 0.37, fp) - 0.5) * 2.0 * l.edge_roughness;
                    let d = self.track.distance(wx, wy) + edge;
                    let on = ((half - d) / fp + 0.5).clamp(0.0, 1.0);
                    let pt = self.path_tex.sample(wx, wy, fp);
                    let gt = self.ground_tex.sample(wx, wy, fp);
                    let bark = ((self.region_tex.sample(wx, wy, fp) - (1.0 - l.bark_share)) * 6.0 + 0.5).clamp(0.0, 1.0);
                    let mut col = [0f32; 3];
                    for k in 0..3 {
                        let path = l.path[k] * (1.0 + (pt - 0.5) * 0.9);
                        let off = (l.grass[k] + (l.bark[k] - l.grass[k]) * bark) * (1.0 + (gt - 0.5) * 2.4).max(0.2);
                        col[k] = off + (path - off) * on;
                    }
                    if let Some(tape) = l.tape {
                        let band = ((0.025 - (d - half).abs()) / fp + 0.5).clamp(0.0, 1.0);
                        for k in 0..3 {
                            col[k] += (tape[k] - col[k]) * band;
                        }
                    }
                    let mut light = l.ambient + l.headlight * headlight;
                    if let Some((sx, sy)) = flash {
                        let r2 = (wx - sx).powi(2) + (wy - sy).powi(2);
                        light += 2.5 * (-r2 / 0.09).exp();
                    }
                    let haze = 1.0 - (-dist / 30.0).exp();
                    std::array::from_fn(|k| {
                        let lit = col[k] * (l.light[k] + light);
                        lit + (l.sky_horizon[k] - lit) * haze
                    })
                }
                Ray::Sky { azimuth, elevation } => {
                    let deg = (car.yaw + azimuth).to_degrees().rem_euclid(360.0);
                    let (i, f) = (deg as usize % 360, deg.fract());
                    let tree = self.treeline[i] + (self.treeline[(i + 1) % 360] - self.treeline[i]) * f;
                    let e = (elevation / 0.6).clamp(0.0, 1.0);
                    let sky: [f32; 3] = std::array::from_fn(|k| l.sky_horizon[k] + (l.sky_top[k] - l.sky_horizon[k]) * e);
                    if elevation < tree {
                        let dark = l.light[1].max(0.02) * 0.35 + 0.02;
                        std::array::from_fn(|k| sky[k] * 0.25 + [0.08, 0.14, 0.07][k] * dark)
                    } else {
                        sky
                    }
                }
            };
            for k in 0..3 {
                let n = if l.noise > 0.0 { (noise.random::<f32>() + noise.random::<f32>() - 1.0) * l.noise * 2.0 } else { 0.0 };
                px[k] = ((rgb[k] + n).clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            }
        }
    }
}
