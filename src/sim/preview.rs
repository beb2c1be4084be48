//! `drive synth --preview`: a contact sheet of what the cameras see under
//! each condition, for a person to judge the renderer.

use image::RgbImage;

use super::render::Condition;
use super::stereo::StereoRenderer;
use super::synth::{SynthOptions, simulate};

/// A contact sheet: one row per condition, left and right camera at two
/// moments of a run, scaled up `zoom` times so a person can judge it.
pub fn preview(conditions: &[Condition], seed: u64, width: usize, height: usize, zoom: u32) -> RgbImage {
    let cols = 4u32;
    let (w, h) = (width as u32, height as u32);
    let gap = 4;
    let mut sheet = RgbImage::from_pixel(cols * (w * zoom + gap), conditions.len() as u32 * (h * zoom + gap), image::Rgb([30, 30, 30]));
    let opts = SynthOptions { conditions: conditions.to_vec(), seed, width, height, seconds: 10.0, ..SynthOptions::default() };
    for (row, _) in conditions.iter().enumerate() {
        let spec = opts.run(row);
        let scene = spec.scene();
        let ticks = simulate(&spec, &scene);
        let renderer = StereoRenderer::new(spec.rig);
        for (m, k) in [(0u32, 4 * 30), (1, 9 * 30)] {
            let tick = &ticks[k.min(ticks.len() - 1)];
            let [l, r] = renderer.render(&scene, &tick.car, tick.t, k as u64);
            for (c, rgb) in [(2 * m, l), (2 * m + 1, r)] {
                let img = RgbImage::from_raw(w, h, rgb).expect("buffer of the rig's size");
                let x0 = c * (w * zoom + gap);
                let y0 = row as u32 * (h * zoom + gap);
                for (x, y, p) in img.enumerate_pixels() {
                    for dy in 0..zoom {
                        for dx in 0..zoom {
                            sheet.put_pixel(x0 + x * zoom + dx, y0 + y * zoom + dy, *p);
                        }
                    }
                }
            }
        }
    }
    sheet
}

