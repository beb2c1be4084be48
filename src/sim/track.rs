//! A closed track: a smooth random loop with a path about 1 m wide (a campus
//! sidewalk at 1:10 scale), and a distance field of it so that both the
//! renderer (per pixel) and the car (per wheel) ask "how far from the
//! centre line is this point?" in constant time.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Centre-line sample spacing.
const DS: f32 = 0.05;
/// Distance-field cell size.
const CELL: f32 = 0.04;
/// Distances beyond this are stored as this: everything there is off the path.
const FIELD_CAP: f32 = 2.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Shape {
    /// Sum of a few random harmonics on a circle: varied curves, never self-crossing.
    Random,
    /// A stadium: two straights and two half circles.
    Oval,
}

pub struct Track {
    /// Centre line in driving order, every `DS` metres.
    pub pts: Vec<[f32; 2]>,
    /// Unit tangent at each point.
    pub tangent: Vec<[f32; 2]>,
    /// Signed curvature (1/m, positive = left turn) at each point.
    pub curvature: Vec<f32>,
    pub width: f32,
    pub length: f32,
    field: DistanceField,
}

struct DistanceField {
    x0: f32,
    y0: f32,
    nx: usize,
    ny: usize,
    d: Vec<f32>,
}

impl DistanceField {
    fn build(pts: &[[f32; 2]]) -> Self {
        let (mut xmin, mut ymin, mut xmax, mut ymax) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for p in pts {
            xmin = xmin.min(p[0]);
            ymin = ymin.min(p[1]);
            xmax = xmax.max(p[0]);
            ymax = ymax.max(p[1]);
        }
        let m = FIELD_CAP + 2.0 * CELL;
        let (x0, y0) = (xmin - m, ymin - m);
        let nx = ((xmax + m - x0) / CELL).ceil() as usize + 1;
        let ny = ((ymax + m - y0) / CELL).ceil() as usize + 1;
        let mut d = vec![FIELD_CAP; nx * ny];
        let r = (FIELD_CAP / CELL).ceil() as isize;
        for p in pts {
            let cx = ((p[0] - x0) / CELL).round() as isize;
            let cy = ((p[1] - y0) / CELL).round() as isize;
            for j in (cy - r).max(0)..=(cy + r).min(ny as isize - 1) {
                let y = y0 + j as f32 * CELL - p[1];
                let row = j as usize * nx;
                for i in (cx - r).max(0)..=(cx + r).min(nx as isize - 1) {
                    let x = x0 + i as f32 * CELL - p[0];
                    let v = (x * x + y * y).sqrt();
                    let c = &mut d[row + i as usize];
                    if v < *c {
                        *c = v;
                    }
                }
            }
        }
        Self { x0, y0, nx, ny, d }
    }

    /// Bilinear lookup; outside the grid everything is far away.
    #[inline]
    fn at(&self, x: f32, y: f32) -> f32 {
        let fx = (x - self.x0) / CELL;
        let fy = (y - self.y0) / CELL;
        if !(fx >= 0.0 && fy >= 0.0) {
            return FIELD_CAP;
        }
        let (i, j) = (fx as usize, fy as usize);
        if i + 1 >= self.nx || j + 1 >= self.ny {
            return FIELD_CAP;
        }
        let (tx, ty) = (fx - i as f32, fy - j as f32);
        let k = j * self.nx + i;
        let d = &self.d;
        let a = d[k] + (d[k + 1] - d[k]) * tx;
        let b = d[k + self.nx] + (d[k + self.nx + 1] - d[k + self.nx]) * tx;
        a + (b - a) * ty
    }
}

impl Track {
    /// A loop from `seed`; `reverse` drives it clockwise (the paper's runs went both ways).
    pub fn generate(seed: u64, shape: Shape, reverse: bool) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7261_636b);
        // Retry until the loop's tightest curve is one a 1:10 car takes at
        // walking pace (radius >= 1.6 m; the car's minimum is ~0.65 m).
        loop {
            let raw = match shape {
                Shape::Random => random_loop(&mut rng),
                Shape::Oval => oval(&mut rng),
            };
            let mut pts = resample(&raw, DS);
            if reverse {
                pts.reverse();
            }
            let (tangent, curvature) = differentials(&pts);
            let kmax = curvature.iter().fold(0f32, |m, k| m.max(k.abs()));
            if kmax < 1.0 / 1.6 && pts.len() > 100 {
                let width = rng.random_range(0.9..1.2);
                let length = pts.len() as f32 * DS;
                let field = DistanceField::build(&pts);
                return Self { pts, tangent, curvature, width, length, field };
            }
        }
    }

    /// Distance from the centre line, capped at 2 m.
    #[inline]
    pub fn distance(&self, x: f32, y: f32) -> f32 {
        self.field.at(x, y)
    }

    pub fn on_path(&self, x: f32, y: f32) -> bool {
        self.distance(x, y) <= self.width / 2.0
    }

    /// Index of the centre-line point nearest to (x, y), searching `window`
    /// points either side of `hint` (the car moves a few points per tick), or
    /// the whole loop when `hint` is `None`.
    pub fn nearest(&self, x: f32, y: f32, hint: Option<usize>, window: usize) -> usize {
        let n = self.pts.len();
        let d2 = |i: usize| {
            let p = self.pts[i];
            (p[0] - x).powi(2) + (p[1] - y).powi(2)
        };
        let candidates: Box<dyn Iterator<Item = usize>> = match hint {
            Some(h) if window * 2 < n => Box::new((0..=2 * window).map(move |k| (h + n + k - window) % n)),
            _ => Box::new(0..n),
        };
        candidates.min_by(|&a, &b| d2(a).total_cmp(&d2(b))).unwrap_or(0)
    }

    /// Signed lateral offset of (x, y) from centre-line point `i` (positive = left of the tangent).
    pub fn lateral(&self, i: usize, x: f32, y: f32) -> f32 {
        let p = self.pts[i];
        let t = self.tangent[i];
        -(x - p[0]) * t[1] + (y - p[1]) * t[0]
    }

    /// Point `i + k` around the loop (k may be negative).
    pub fn wrap(&self, i: usize, k: isize) -> usize {
        let n = self.pts.len() as isize;
        ((i as isize + k).rem_euclid(n)) as usize
    }

    pub fn points_per_metre(&self) -> f32 {
        1.0 / DS
    }
}

fn random_loop(rng: &mut ChaCha8Rng) -> Vec<[f32; 2]> {
    let r0: f32 = rng.random_range(5.0..16.0);
    let harmonics: Vec<(f32, f32, f32)> = (2..=5)
        .map(|k| (k as f32, rng.random_range(-0.22..0.22) / (k as f32 - 1.0).sqrt(), rng.random_range(0.0..std::f32::consts::TAU)))
        .collect();
    (0..2000)
        .map(|i| {
            let th = i as f32 / 2000.0 * std::f32::consts::TAU;
            let r = r0 * (1.0 + harmonics.iter().map(|(k, a, p)| a * (k * th + p).cos()).sum::<f32>());
            [r * th.cos(), r * th.sin()]
        })
        .collect()
}

fn oval(rng: &mut ChaCha8Rng) -> Vec<[f32; 2]> {
    let half = rng.random_range(4.0f32..14.0);
    let r: f32 = rng.random_range(2.5..6.0);
    let mut pts = Vec::new();
    let n = 1000;
    for i in 0..n {
        // Straight along +x at y = -r, half circle at +half, straight back, half circle at -half.
        let u = i as f32 / n as f32 * 4.0;
        let p = match u as usize {
            0 => [-half + 2.0 * half * u.fract(), -r],
            1 => {
                let a = -std::f32::consts::FRAC_PI_2 + std::f32::consts::PI * u.fract();
                [half + r * a.cos(), r * a.sin()]
            }
            2 => [half - 2.0 * half * u.fract(), r],
            _ => {
                let a = std::f32::consts::FRAC_PI_2 + std::f32::consts::PI * u.fract();
                [-half + r * a.cos(), r * a.sin()]
            }
        };
        pts.push(p);
    }
    pts
}

/// Resamples a closed polyline at equal arc length.
fn resample(raw: &[[f32; 2]], ds: f32) -> Vec<[f32; 2]> {
    let n = raw.len();
    let seg = |i: usize| {
        let (a, b) = (raw[i], raw[(i + 1) % n]);
        ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt()
    };
    let total: f32 = (0..n).map(seg).sum();
    let m = (total / ds).round() as usize;
    let step = total / m as f32;
    let mut out = Vec::with_capacity(m);
    let (mut i, mut acc) = (0usize, 0f32);
    for k in 0..m {
        let s = k as f32 * step;
        while acc + seg(i) < s && i < n - 1 {
            acc += seg(i);
            i += 1;
        }
        let t = ((s - acc) / seg(i).max(1e-9)).clamp(0.0, 1.0);
        let (a, b) = (raw[i], raw[(i + 1) % n]);
        out.push([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]);
    }
    out
}

fn differentials(pts: &[[f32; 2]]) -> (Vec<[f32; 2]>, Vec<f32>) {
    let n = pts.len();
    let mut tangent = Vec::with_capacity(n);
    let mut heading = Vec::with_capacity(n);
    for i in 0..n {
        let (a, b) = (pts[(i + n - 1) % n], pts[(i + 1) % n]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l = (dx * dx + dy * dy).sqrt().max(1e-9);
        tangent.push([dx / l, dy / l]);
        heading.push(dy.atan2(dx));
    }
    // Curvature from the heading change over +-4 points (20 cm), smoothing the polyline's kinks.
    let k = 4;
    let curvature = (0..n)
        .map(|i| {
            let mut dh = heading[(i + k) % n] - heading[(i + n - k) % n];
            while dh > std::f32::consts::PI {
                dh -= std::f32::consts::TAU;
            }
            while dh < -std::f32::consts::PI {
                dh += std::f32::consts::TAU;
            }
            dh / (2 * k) as f32 / DS
        })
        .collect();
    (tangent, curvature)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracks_are_closed_smooth_and_deterministic() {
        for seed in 0..6 {
            for shape in [Shape::Random, Shape::Oval] {
                let t = Track::generate(seed, shape, false);
                assert!((20.0..160.0).contains(&t.length), "length {}", t.length);
                let (a, b) = (t.pts[0], *t.pts.last().unwrap());
                let gap = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
                assert!(gap < 2.0 * DS, "loop not closed: {gap}");
                let again = Track::generate(seed, shape, false);
                assert_eq!(t.pts, again.pts);
                let rev = Track::generate(seed, shape, true);
                let turn_rev: f32 = rev.curvature.iter().sum::<f32>() * DS;
                assert!((turn_rev + std::f32::consts::TAU).abs() < 0.1, "reversed loop turns {turn_rev}");
                // Counter-clockwise: the mean curvature is positive and integrates to one turn.
                let turn: f32 = t.curvature.iter().sum::<f32>() * DS;
                assert!((turn - std::f32::consts::TAU).abs() < 0.1, "total turning {turn}");
            }
        }
    }

    #[test]
    fn distance_field_matches_brute_force() {
        let t = Track::generate(3, Shape::Random, false);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..200 {
            let i = rng.random_range(0..t.pts.len());
            let off = rng.random_range(-1.5f32..1.5);
            let p = t.pts[i];
            let n = t.tangent[i];
            let (x, y) = (p[0] - n[1] * off, p[1] + n[0] * off);
            let brute = t.pts.iter().map(|q| ((q[0] - x).powi(2) + (q[1] - y).powi(2)).sqrt()).fold(f32::MAX, f32::min);
            assert!((t.distance(x, y) - brute).abs() < 0.02, "field {} vs {brute}", t.distance(x, y));
            let j = t.nearest(x, y, None, 0);
            assert!((t.lateral(j, x, y) - off).abs() < 0.05 || brute < off.abs() - 0.05);
        }
    }
}
