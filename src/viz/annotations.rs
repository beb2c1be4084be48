//! foxglove_msgs/ImageAnnotations for a camera frame: the path the
//! recorded and the predicted steering would drive, as arcs projected into
//! the image, and both commands as text. Foxglove's Image panel draws them
//! over the overlay image on the same clock.
//!
//! The arcs use the built-in world's camera (mount, pitch, field of view)
//! and its car's steering geometry, scaled to the image's size: exact on
//! `drive sim`'s frames, indicative on another car's.

use crate::ros::cdr::CdrWriter;
use crate::ros::msgs::Time;
use crate::sim::car::{MAX_STEER_RAD, WHEELBASE};
use crate::sim::render::Rig;

pub const IMAGE_ANNOTATIONS: &str = "foxglove_msgs/msg/ImageAnnotations";
pub const IMAGE_ANNOTATIONS_SCHEMA: &str = include_str!("../ros/schemas/ImageAnnotations.msg");

type Rgba = [f64; 4];
pub const RECORDED: Rgba = [0.2, 0.9, 0.3, 1.0];
pub const PREDICTED: Rgba = [1.0, 0.45, 0.1, 1.0];

/// One drawn path: image points and a colour.
#[derive(Clone, Debug, PartialEq)]
pub struct Arc {
    pub points: Vec<[f64; 2]>,
    pub color: Rgba,
}

/// Where the car's rear axle goes over the next metres with the front
/// wheels at `steer` (-1 full right .. 1 full left), seen by the left
/// camera of the built-in rig scaled to `w x h`: image coordinates with
/// the origin at the top-left pixel's top-left corner, as Foxglove takes them.
pub fn arc(steer: f64, (w, h): (usize, usize), color: Rgba) -> Arc {
    let rig = Rig::new(w, h);
    let k = (steer.clamp(-1.0, 1.0) * MAX_STEER_RAD as f64).tan() / WHEELBASE as f64;
    let f = (w as f64 / 2.0) / ((rig.hfov_deg as f64).to_radians() / 2.0).tan();
    let (sp, cp) = (rig.pitch_deg as f64).to_radians().sin_cos();
    let cam = [rig.forward as f64, rig.baseline as f64 / 2.0, rig.mount_height as f64];
    let points = (0..=40)
        .filter_map(|i| {
            let s = 0.4 + i as f64 * 0.1; // metres along the path
            let (x, y) = if k.abs() < 1e-6 { (s, 0.0) } else { ((k * s).sin() / k, (1.0 - (k * s).cos()) / k) };
            // Camera frame: z forward along the pitched axis, x right, y down.
            let d = [x - cam[0], y - cam[1], -cam[2]];
            let zc = d[0] * cp - d[2] * sp;
            (zc > 0.05).then(|| {
                let (xc, yc) = (-d[1] / zc, (-d[0] * sp - d[2] * cp) / zc);
                [xc * f + w as f64 / 2.0, yc * f + h as f64 / 2.0]
            })
        })
        .filter(|p| p[0] >= 0.0 && p[0] <= w as f64 && p[1] >= 0.0 && p[1] <= h as f64)
        .collect();
    Arc { points, color }
}

fn time(w: &mut CdrWriter, t: Time) {
    w.i32(t.sec);
    w.u32(t.nanosec);
}

fn color(w: &mut CdrWriter, c: Rgba) {
    c.iter().for_each(|v| w.f64(*v));
}

/// The message: `arcs` as line strips, `text` at the top left.
pub fn encode(stamp: Time, arcs: &[Arc], text: &str, (_w, h): (usize, usize)) -> Vec<u8> {
    let mut w = CdrWriter::with_capacity(1024);
    w.u32(0); // circles
    w.u32(arcs.len() as u32);
    for a in arcs {
        time(&mut w, stamp);
        w.u8(3); // LINE_STRIP
        w.u32(a.points.len() as u32);
        for p in &a.points {
            w.f64(p[0]);
            w.f64(p[1]);
        }
        color(&mut w, a.color);
        w.u32(0); // outline_colors
        color(&mut w, [0.0; 4]);
        w.f64(2.0);
    }
    w.u32(1);
    time(&mut w, stamp);
    let size = (h as f64 / 14.0).max(8.0);
    w.f64(4.0);
    w.f64(size + 2.0);
    w.string(text);
    w.f64(size);
    color(&mut w, [1.0; 4]);
    color(&mut w, [0.0, 0.0, 0.0, 0.6]);
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_ahead_runs_up_the_middle_and_turns_bend_to_their_side() {
        let (w, h) = (168, 94);
        let s = arc(0.0, (w, h), RECORDED);
        assert!(s.points.len() > 10);
        // The left camera sits left of the car's axis: straight ahead is right of its centre, closing in.
        assert!(s.points.iter().all(|p| p[0] > w as f64 / 2.0 && p[0] < w as f64 / 2.0 + 30.0), "{:?}", s.points);
        assert!(s.points.windows(2).all(|p| p[1][1] < p[0][1]), "farther is higher in the image");
        let left = arc(0.8, (w, h), RECORDED);
        let right = arc(-0.8, (w, h), RECORDED);
        assert!(left.points.last().unwrap()[0] < s.points.last().unwrap()[0]);
        assert!(right.points.last().unwrap()[0] > s.points.last().unwrap()[0]);
        // The same path in a frame twice the size: twice the coordinates.
        let big = arc(0.3, (2 * w, 2 * h), RECORDED);
        let small = arc(0.3, (w, h), RECORDED);
        let (a, b) = (big.points[5], small.points[5]);
        assert!((a[0] - 2.0 * b[0]).abs() < 1e-6 && (a[1] - 2.0 * b[1]).abs() < 1e-6, "{a:?} {b:?}");
    }
}
