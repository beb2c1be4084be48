//! The car's two cameras for one tick: both rendered in parallel, raw or
//! JPEG-encoded as a ROS 2 camera driver would publish them.

use image::ExtendedColorType;
use image::codecs::jpeg::JpegEncoder;

use super::car::Car;
use super::render::{Rays, Rig, Scene};

pub fn encode_jpeg(rgb: &[u8], width: usize, height: usize, quality: u8) -> Vec<u8> {
    let mut out = Vec::with_capacity(width * height / 2);
    JpegEncoder::new_with_quality(&mut out, quality)
        .encode(rgb, width as u32, height as u32, ExtendedColorType::Rgb8)
        .expect("encoding an in-memory RGB buffer of the declared size");
    out
}

/// The stereo pair for one tick, JPEG-encoded.
pub struct StereoRenderer {
    rig: Rig,
    left: Rays,
    right: Rays,
}

impl StereoRenderer {
    pub fn new(rig: Rig) -> Self {
        Self { rig, left: Rays::new(&rig, 1.0), right: Rays::new(&rig, -1.0) }
    }

    /// Raw RGB8 of both cameras.
    pub fn render(&self, scene: &Scene, car: &Car, t: f32, frame: u64) -> [Vec<u8>; 2] {
        let n = self.rig.width * self.rig.height * 3;
        let cam = |rays: &Rays, k: u64| {
            let mut out = vec![0u8; n];
            scene.render(rays, car, t, frame * 2 + k, &mut out);
            out
        };
        // The two cameras in parallel: closed-loop driving renders one tick at a time.
        let (l, r) = rayon::join(|| cam(&self.left, 0), || cam(&self.right, 1));
        [l, r]
    }

    /// Both cameras' [`Scene::edge_mask`] (left, right).
    pub fn edge_masks(&self, scene: &Scene, car: &Car) -> [Vec<bool>; 2] {
        [scene.edge_mask(&self.left, car), scene.edge_mask(&self.right, car)]
    }

    pub fn render_jpeg(&self, scene: &Scene, car: &Car, t: f32, frame: u64, quality: u8) -> [Vec<u8>; 2] {
        let (w, h) = (self.rig.width, self.rig.height);
        let n = w * h * 3;
        let cam = |rays: &Rays, k: u64| {
            let mut out = vec![0u8; n];
            scene.render(rays, car, t, frame * 2 + k, &mut out);
            encode_jpeg(&out, w, h, quality)
        };
        let (l, r) = rayon::join(|| cam(&self.left, 0), || cam(&self.right, 1));
        [l, r]
    }
}

