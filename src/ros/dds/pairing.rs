//! Stereo pairs from two camera topics that arrive independently: each
//! left image with the right image nearest its header stamp, within
//! `max_stereo_offset` of a frame period, the loader's rule
//! (`runs::index`), so the node sees the pairs training saw.

use std::collections::VecDeque;
use std::time::Instant;

/// One camera image as it came off the wire.
#[derive(Clone, Debug)]
pub enum Picture {
    /// `sensor_msgs/CompressedImage` (JPEG or PNG).
    Compressed(Vec<u8>),
    /// `sensor_msgs/Image`.
    Raw { width: u32, height: u32, encoding: String, step: u32, data: Vec<u8> },
}

#[derive(Clone, Debug)]
pub struct Received {
    /// The header stamp.
    pub stamp_ns: u64,
    /// When it arrived here: the start of the frame-to-command latency.
    pub at: Instant,
    pub picture: Picture,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

pub struct Pairing {
    left: VecDeque<Received>,
    right: VecDeque<Received>,
    /// One camera feeds both inputs (a mono car's map names one topic).
    mono: bool,
    max_offset: f64,
    /// Recent left frame intervals, for the period.
    intervals: VecDeque<u64>,
    last_left: Option<u64>,
    /// Left images no right image came near enough to.
    pub unpaired: usize,
    /// Left frames missing between two that came (a stamp gap of k periods is k - 1 lost).
    pub lost: usize,
}

/// Images held per side while their partner may still come.
const HOLD: usize = 8;

impl Pairing {
    pub fn new(mono: bool, max_offset: f64) -> Self {
        Self { left: VecDeque::new(), right: VecDeque::new(), mono, max_offset, intervals: VecDeque::new(), last_left: None, unpaired: 0, lost: 0 }
    }

    /// The median left frame period seen so far (30 Hz until there are three).
    pub fn period_ns(&self) -> u64 {
        if self.intervals.len() < 3 {
            return 33_333_333;
        }
        let mut v: Vec<u64> = self.intervals.iter().copied().collect();
        v.sort_unstable();
        v[v.len() / 2].max(1)
    }

    fn max_pair_ns(&self) -> u64 {
        (self.period_ns() as f64 * self.max_offset) as u64
    }

    /// Takes one image; returns a (left, right) pair once one is complete.
    pub fn push(&mut self, side: Side, r: Received) -> Option<(Received, Received)> {
        if side == Side::Left || self.mono {
            if let Some(prev) = self.last_left.filter(|&p| r.stamp_ns > p) {
                let gap = r.stamp_ns - prev;
                if self.intervals.len() >= 3 && gap > self.period_ns() * 3 / 2 {
                    self.lost += (gap as f64 / self.period_ns() as f64).round() as usize - 1;
                }
                self.intervals.push_back(gap);
                if self.intervals.len() > 30 {
                    self.intervals.pop_front();
                }
            }
            self.last_left = Some(r.stamp_ns);
        }
        if self.mono {
            return Some((r.clone(), r));
        }
        let q = if side == Side::Left { &mut self.left } else { &mut self.right };
        q.push_back(r);
        if q.len() > HOLD {
            q.pop_front();
            if side == Side::Left {
                self.unpaired += 1;
            }
        }
        self.pair()
    }

    fn pair(&mut self) -> Option<(Received, Received)> {
        let max = self.max_pair_ns();
        while let Some(l) = self.left.front() {
            let t = l.stamp_ns;
            let near = self
                .right
                .iter()
                .enumerate()
                .filter(|(_, r)| r.stamp_ns.abs_diff(t) <= max)
                .min_by_key(|(i, r)| (r.stamp_ns.abs_diff(t), *i))
                .map(|(i, _)| i);
            if let Some(i) = near {
                let l = self.left.pop_front().expect("front exists");
                let r = self.right.remove(i).expect("index from the queue");
                // Right images older than the one taken can pair with nothing newer.
                self.right.retain(|x| x.stamp_ns > r.stamp_ns);
                return Some((l, r));
            }
            // A right image already later than this left's window: it never pairs.
            if self.right.iter().any(|r| r.stamp_ns > t + max) {
                self.left.pop_front();
                self.unpaired += 1;
                continue;
            }
            return None;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(t_ms: u64) -> Received {
        Received { stamp_ns: t_ms * 1_000_000, at: Instant::now(), picture: Picture::Compressed(vec![t_ms as u8]) }
    }

    #[test]
    fn pairs_each_left_with_the_nearest_right_within_half_a_period() {
        let mut p = Pairing::new(false, 0.5);
        let mut pairs = Vec::new();
        // 25 Hz; the right camera 3 ms late, one right frame lost (at 120 ms).
        for k in 0..8u64 {
            if let Some(x) = p.push(Side::Left, img(40 * k)) {
                pairs.push(x);
            }
            if k != 3
                && let Some(x) = p.push(Side::Right, img(40 * k + 3))
            {
                pairs.push(x);
            }
        }
        let got: Vec<(u64, u64)> = pairs.iter().map(|(l, r)| (l.stamp_ns / 1_000_000, r.stamp_ns / 1_000_000)).collect();
        assert_eq!(got, vec![(0, 3), (40, 43), (80, 83), (160, 163), (200, 203), (240, 243), (280, 283)]);
        assert_eq!(p.unpaired, 1, "the left frame at 120 ms had no partner");
    }

    #[test]
    fn one_camera_is_both() {
        let mut p = Pairing::new(true, 0.5);
        let (l, r) = p.push(Side::Left, img(5)).unwrap();
        assert_eq!((l.stamp_ns, r.stamp_ns), (5_000_000, 5_000_000));
    }
}
