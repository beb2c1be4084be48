//! A trained net as a closed-loop [`Policy`]: every third 30 Hz tick (10 Hz)
//! it takes the newest stereo frame (with `drive sim --fps`, the camera
//! frames its pilot's 0.1 s spacing keeps), and once it holds six (0.5 s)
//! it sends its step-0 prediction as the command. It is [`crate::pilot::Pilot`], the
//! type a car's control loop uses, so the simulator drives the nets exactly
//! as a car would (F-RFCN streaming).

use std::path::Path;

use anyhow::Result;

use super::car::Car;
use super::closed_loop::{self, Frames, Policy, Trial, TrialResult};
use super::track::Track;
use crate::device::DeviceKind;
use crate::models::Net;
use crate::pilot::Pilot;
use crate::plan::Plan;
use crate::topics::TopicMap;

/// Ticks between the frames a net sees: the windows' stride (30 Hz / 3 = 10 FPS).
const STRIDE: u64 = 3;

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
        k.is_multiple_of(STRIDE)
    }

    fn looks_at(&mut self, t_ns: u64) -> bool {
        self.pilot.takes(t_ns)
    }

    // The loop renders frames only on the ticks it looks (or the frames it takes).
    fn act(&mut self, _: u64, _: &Car, _: &Track, frames: Option<&Frames>) -> Result<Option<(f32, f32)>> {
        let Some(f) = frames else { return Ok(None) };
        let cmd = self.pilot.push_rgb(&f.left, &f.right, f.width, f.height)?;
        Ok(cmd.map(|c| (c.steering as f32, c.motor as f32)))
    }

    fn reset(&mut self) {
        self.pilot.reset();
    }
}

/// One single-threaded pilot per trial for a net: on flex a fork of one
/// compiled inference plan, else burn's ops.
pub struct Pilots<'a> {
    net: &'a Net,
    proto: Option<Plan>,
    dev: burn::tensor::Device,
}

impl<'a> Pilots<'a> {
    pub fn new(net: &'a Net, device: DeviceKind) -> Result<Self> {
        let proto = match device {
            DeviceKind::Flex => Some(Plan::new(net, 1)?),
            _ => None,
        };
        Ok(Self { net, proto, dev: device.device() })
    }

    /// A pilot in the simulator's units, named `name`.
    pub fn make(&self, name: &str) -> NetPilot {
        let pilot = match &self.proto {
            Some(p) => Pilot::with_plan(p.fork(1), NetPilot::units()),
            None => Pilot::burn(self.net, NetPilot::units(), &self.dev),
        };
        NetPilot::new(name, pilot)
    }
}

/// Drives `trials` with `net`, trials in parallel, one thread each.
pub fn drive_net(net: &Net, name: &str, trials: &[Trial], device: DeviceKind, record: Option<&Path>, progress: bool) -> Result<Vec<TrialResult>> {
    let pilots = Pilots::new(net, device)?;
    closed_loop::drive_all(&|_: &Trial| pilots.make(name), name, trials, record, progress)
}
