//! A trained net as a closed-loop [`Policy`]: every third 30 Hz tick (10 Hz)
//! it takes the newest stereo frame, and once it holds six (0.5 s) it sends
//! its step-0 prediction as the command. It is [`crate::pilot::Pilot`], the
//! type a car's control loop uses, so the simulator drives the nets exactly
//! as a car would (F-RFCN streaming).

use anyhow::Result;

use super::car::Car;
use super::closed_loop::{Frames, Policy};
use super::track::Track;
use crate::pilot::Pilot;
use crate::topics::TopicMap;

/// Ticks between the frames a net sees: the windows' stride (30 Hz / 3 = 10 FPS).
pub const STRIDE: u64 = 3;

pub struct NetPilot {
    name: String,
    pilot: Pilot,
}

impl NetPilot {
    /// `pilot` must give commands on the simulator's 0..99 scale: the built-in topic map's.
    pub fn new(name: &str, pilot: Pilot) -> Self {
        Self { name: name.to_string(), pilot }
    }

    /// The built-in topic map, whose units are the simulator's.
    pub fn units() -> TopicMap {
        TopicMap::default()
    }
}

impl Policy for NetPilot {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn looks(&self, k: u64) -> bool {
        k % STRIDE == 0
    }

    fn act(&mut self, k: u64, _: &Car, _: &Track, frames: Option<&Frames>) -> Result<Option<(f32, f32)>> {
        let Some(f) = frames.filter(|_| self.looks(k)) else { return Ok(None) };
        let cmd = self.pilot.push_rgb(&f.left, &f.right, f.width, f.height)?;
        Ok(cmd.map(|c| (c.steering as f32, c.motor as f32)))
    }

    fn reset(&mut self) {
        self.pilot.reset();
    }
}
