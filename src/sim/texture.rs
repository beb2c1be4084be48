//! Procedural textures: tiling fractal value noise, prefiltered into a few
//! mip levels so that distant ground (many texels per pixel) is averaged
//! instead of shimmering. Built once per scene; sampling is a bilinear
//! lookup.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub struct Texture {
    /// Level 0 is `size` x `size`; each further level halves it.
    levels: Vec<Vec<f32>>,
    size: usize,
    /// World metres per level-0 texel.
    texel: f32,
}

impl Texture {
    /// Fractal noise in [0, 1] with `octaves` octaves, tiling every `size * texel` metres.
    pub fn fbm(seed: u64, size: usize, texel: f32, octaves: u32) -> Self {
        assert!(size.is_power_of_two() && size >= 16);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut base = vec![0f32; size * size];
        let mut amp = 0.5;
        let mut total = 0.0;
        for o in 0..octaves {
            let cells = (4usize << o).min(size);
            let lattice: Vec<f32> = (0..cells * cells).map(|_| rng.random::<f32>()).collect();
            let scale = cells as f32 / size as f32;
            for y in 0..size {
                for x in 0..size {
                    let (fx, fy) = (x as f32 * scale, y as f32 * scale);
                    let (ix, iy) = (fx as usize, fy as usize);
                    let (tx, ty) = (smooth(fx - ix as f32), smooth(fy - iy as f32));
                    let at = |i: usize, j: usize| lattice[(j % cells) * cells + (i % cells)];
                    let a = at(ix, iy) + (at(ix + 1, iy) - at(ix, iy)) * tx;
                    let b = at(ix, iy + 1) + (at(ix + 1, iy + 1) - at(ix, iy + 1)) * tx;
                    base[y * size + x] += amp * (a + (b - a) * ty);
                }
            }
            total += amp;
            amp *= 0.5;
        }
        for v in &mut base {
            *v /= total;
        }
        let mut levels = vec![base];
        let mut n = size;
        while n > 8 && levels.len() < 5 {
            let prev = levels.last().unwrap();
            let h = n / 2;
            let next: Vec<f32> = (0..h * h)
                .map(|k| {
                    let (x, y) = (2 * (k % h), 2 * (k / h));
                    (prev[y * n + x] + prev[y * n + x + 1] + prev[(y + 1) * n + x] + prev[(y + 1) * n + x + 1]) / 4.0
                })
                .collect();
            levels.push(next);
            n = h;
        }
        Self { levels, size, texel }
    }

    /// Value at world (x, y) for a pixel covering `footprint` metres.
    #[inline]
    pub fn sample(&self, x: f32, y: f32, footprint: f32) -> f32 {
        let ratio = footprint / self.texel;
        let level = if ratio <= 1.0 { 0 } else { (ratio.log2().ceil() as usize).min(self.levels.len() - 1) };
        let n = self.size >> level;
        let t = self.texel * (1 << level) as f32;
        let (fx, fy) = (x / t, y / t);
        let (x0, y0) = (fx.floor(), fy.floor());
        let (tx, ty) = (fx - x0, fy - y0);
        let m = n as i64 - 1;
        let (i, j) = ((x0 as i64 & m) as usize, (y0 as i64 & m) as usize);
        let (i1, j1) = ((i + 1) & m as usize, (j + 1) & m as usize);
        let l = &self.levels[level];
        let a = l[j * n + i] + (l[j * n + i1] - l[j * n + i]) * tx;
        let b = l[j1 * n + i] + (l[j1 * n + i1] - l[j1 * n + i]) * tx;
        a + (b - a) * ty
    }
}

#[inline]
fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_in_range_tiles_and_mips_average() {
        let t = Texture::fbm(1, 64, 0.02, 4);
        let mut lo = f32::MAX;
        let mut hi = f32::MIN;
        for k in 0..1000 {
            let (x, y) = (k as f32 * 0.0137, k as f32 * 0.0071);
            let v = t.sample(x, y, 0.01);
            lo = lo.min(v);
            hi = hi.max(v);
            // Tiles every 64 * 0.02 = 1.28 m.
            assert!((v - t.sample(x + 1.28, y - 1.28, 0.01)).abs() < 1e-4);
        }
        assert!(lo >= 0.0 && hi <= 1.0 && hi - lo > 0.3, "{lo}..{hi}");
        // A huge footprint reads the coarsest level: nearly constant.
        let far: Vec<f32> = (0..50).map(|k| t.sample(k as f32 * 0.3, 0.0, 10.0)).collect();
        let spread = far.iter().cloned().fold(f32::MIN, f32::max) - far.iter().cloned().fold(f32::MAX, f32::min);
        assert!(spread < hi - lo);
    }
}
