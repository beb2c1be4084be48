//! What a net sees, drawn: saliency blended into a camera frame (for
//! Foxglove and videos).

pub mod annotations;
pub mod video;

/// `map` (`mh x mw`, values in `[0, 1]`) scaled bilinearly to `w x h`.
pub fn upsample(map: &[f32], (mh, mw): (usize, usize), (h, w): (usize, usize)) -> Vec<f32> {
    let mut out = vec![0f32; h * w];
    for y in 0..h {
        let fy = ((y as f32 + 0.5) * mh as f32 / h as f32 - 0.5).clamp(0.0, (mh - 1) as f32);
        let (y0, ty) = (fy.floor() as usize, fy.fract());
        let y1 = (y0 + 1).min(mh - 1);
        for x in 0..w {
            let fx = ((x as f32 + 0.5) * mw as f32 / w as f32 - 0.5).clamp(0.0, (mw - 1) as f32);
            let (x0, tx) = (fx.floor() as usize, fx.fract());
            let x1 = (x0 + 1).min(mw - 1);
            let a = map[y0 * mw + x0] * (1.0 - tx) + map[y0 * mw + x1] * tx;
            let b = map[y1 * mw + x0] * (1.0 - tx) + map[y1 * mw + x1] * tx;
            out[y * w + x] = a * (1.0 - ty) + b * ty;
        }
    }
    out
}

/// A heat colour for `v` in `[0, 1]`: black-red-yellow-white ("hot").
fn heat(v: f32) -> [f32; 3] {
    let v = v.clamp(0.0, 1.0) * 3.0;
    [v.min(1.0), (v - 1.0).clamp(0.0, 1.0), (v - 2.0).clamp(0.0, 1.0)]
}

/// The RGB8 frame `rgb` (`w x h`) with the saliency `map` (the nets'
/// `[94][168]`, scaled to the frame) blended in: the frame darkened to
/// half, the heat colour added in proportion to the saliency.
pub fn overlay(rgb: &[u8], (w, h): (usize, usize), map: &[f32], map_hw: (usize, usize)) -> Vec<u8> {
    let m = upsample(map, map_hw, (h, w));
    let mut out = vec![0u8; w * h * 3];
    for (i, (px, o)) in rgb.chunks_exact(3).zip(out.chunks_exact_mut(3)).enumerate() {
        let s = m[i];
        let c = heat(s);
        for k in 0..3 {
            let base = px[k] as f32 / 255.0 * (1.0 - 0.5 * s.sqrt());
            o[k] = ((base + 0.8 * s.sqrt() * c[k]).clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
        }
    }
    out
}

/// One predicted frame drawn for Foxglove: the left camera with its
/// saliency (JPEG) and the annotations over it, at the frame's size.
pub struct Overlay {
    pub stamp_ns: u64,
    pub jpeg: Vec<u8>,
    pub annotations: Vec<u8>,
}

/// Steering in the nets' [0, 1] scale as -1 (full right) .. 1 (full left)
/// around the map's neutral (mid-range where it names none).
pub fn steer_norm(steering: &crate::topics::ControlTopic, scaled: f64) -> f64 {
    let n = steering.neutral.map_or(0.5, |v| steering.scale(v));
    ((scaled - n) / n.max(1.0 - n).max(1e-6)).clamp(-1.0, 1.0)
}

/// The Foxglove messages of one frame: `shown` (the [`overlay`] of the
/// left camera, RGB8 at `w x h`), the reference and predicted steering
/// (-1..1, see [`steer_norm`]) as paths, and a line of text.
pub fn frame_overlay(stamp_ns: u64, shown: &[u8], (w, h): (usize, usize), steer: (f64, f64), text: &str) -> Overlay {
    let arcs = [annotations::arc(steer.0, (w, h), annotations::RECORDED), annotations::arc(steer.1, (w, h), annotations::PREDICTED)];
    let stamp = crate::ros::msgs::Time::from_nanos(stamp_ns);
    Overlay { stamp_ns, jpeg: crate::sim::stereo::encode_jpeg(shown, w, h, 85), annotations: annotations::encode(stamp, &arcs, text, (w, h)) }
}

/// The left camera with the saliency of the nets' `[94][168]` map blended in.
pub fn shown(left: &[u8], size: (usize, usize), saliency: &crate::plan::saliency::Saliency) -> Vec<u8> {
    overlay(left, size, &saliency.cameras[0], (crate::facts::HEIGHT, crate::facts::WIDTH))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upsampling_keeps_a_constant_map_and_the_corners() {
        assert!(upsample(&[0.25; 6], (2, 3), (5, 7)).iter().all(|v| (v - 0.25).abs() < 1e-6));
        let m = upsample(&[0.0, 1.0, 0.0, 1.0], (2, 2), (4, 4));
        assert_eq!((m[0], m[3]), (0.0, 1.0));
    }

    #[test]
    fn no_saliency_darkens_nothing_and_full_saliency_shows_heat() {
        let rgb = vec![100u8; 2 * 2 * 3];
        assert_eq!(overlay(&rgb, (2, 2), &[0.0; 4], (2, 2)), rgb);
        let hot = overlay(&rgb, (2, 2), &[1.0; 4], (2, 2));
        assert!(hot.chunks(3).all(|p| p[0] > 240 && p[1] > 240), "{hot:?}");
    }
}
