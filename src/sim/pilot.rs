//! A trained net as a closed-loop [`Policy`]: every third 30 Hz tick (10 Hz)
//! it takes the newest stereo frame, and once it holds six (0.5 s) it sends
//! its step-0 prediction as the command. With `drive sim --fps` it gets
//! every camera frame with its stamp and commands as a car's pilot does
//! (ten a second, each from the frames nearest its window's steps). It is [`crate::pilot::Pilot`], the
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
    /// Whether a recorded drive gets the saliency overlays.
    overlay: bool,
}

impl NetPilot {
    /// `pilot` must give commands on the simulator's 0..99 scale: the built-in topic map's.
    pub fn new(name: &str, pilot: Pilot) -> Self {
        Self { name: name.to_string(), pilot, overlay: false }
    }

    /// The built-in topic map, whose units are the simulator's.
    pub fn units() -> TopicMap {
        TopicMap::default()
    }

    /// A map that takes a net trained under `trained` (its [0, 1] scale of
    /// that map's units) straight to the simulator's 0..99 commands, for a
    /// car that records in `car`'s units (`drive synth --topics`): both
    /// scalings are linear, so the composite is one. With `trained` ==
    /// `car` == the built-in map it is the built-in map exactly. An error
    /// if the two maps command through different topics or fields.
    pub fn commands_for(trained: &TopicMap, car: &TopicMap) -> Result<TopicMap> {
        let mut out = trained.clone();
        for (name, t, c, o) in [("steering", &trained.steering, &car.steering, &mut out.steering), ("motor", &trained.motor, &car.motor, &mut out.motor)] {
            anyhow::ensure!(
                (t.topic.as_str(), t.field.as_str()) == (c.topic.as_str(), c.field.as_str()),
                "the net was trained to command {name} as {} {} but the simulated car takes {} {}: give `drive sim --topics` the \
                 map its training recordings were synthesized with",
                t.topic,
                t.field,
                c.topic,
                c.field
            );
            let to_cmd = |v: f64| crate::facts::COMMAND_MAX as f64 * (v - c.min) / (c.max - c.min);
            (o.min, o.max) = (to_cmd(t.min), to_cmd(t.max));
        }
        Ok(out)
    }
}

impl Policy for NetPilot {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn looks(&self, k: u64) -> bool {
        k.is_multiple_of(STRIDE)
    }

    /// Every frame of a camera off the tick rate: the pilot keeps them and
    /// picks each command's window by stamp, as on a car.
    fn looks_at(&mut self, _: u64) -> bool {
        true
    }

    // The loop renders frames only on the ticks it looks (or at a camera's own rate).
    fn act(&mut self, _: u64, _: &Car, _: &Track, frames: Option<&Frames>) -> Result<Option<(f32, f32)>> {
        let Some(f) = frames else { return Ok(None) };
        let cmd = match f.stamp_ns {
            Some(t) => self.pilot.push_rgb_at(t, &f.left, &f.right, f.width, f.height)?,
            None => self.pilot.push_rgb(&f.left, &f.right, f.width, f.height)?,
        };
        Ok(cmd.map(|c| (c.steering as f32, c.motor as f32)))
    }

    fn reset(&mut self) {
        self.pilot.reset();
    }

    fn saliency(&self) -> Option<crate::plan::saliency::Saliency> {
        self.overlay.then(|| self.pilot.saliency()).flatten()
    }
}

/// One single-threaded pilot per trial for a net: on flex a fork of one
/// compiled inference plan, else burn's ops.
pub struct Pilots<'a> {
    net: &'a Net,
    proto: Option<Plan>,
    dev: burn::tensor::Device,
    /// Unscales the net's outputs into the simulator's commands.
    commands: TopicMap,
    overlay: bool,
}

impl<'a> Pilots<'a> {
    /// Pilots for a net trained on the built-in units.
    pub fn new(net: &'a Net, device: DeviceKind) -> Result<Self> {
        Self::commanding(net, device, NetPilot::units())
    }

    /// Pilots whose commands come out through `commands` ([`NetPilot::commands_for`]).
    pub fn commanding(net: &'a Net, device: DeviceKind, commands: TopicMap) -> Result<Self> {
        let proto = match device {
            DeviceKind::Flex => Some(Plan::new(net, 1)?),
            _ => None,
        };
        Ok(Self { net, proto, dev: device.device(), commands, overlay: false })
    }

    /// Pilots whose recorded drives carry saliency overlays (on flex).
    pub fn with_overlay(mut self, on: bool) -> Self {
        self.overlay = on;
        self
    }

    /// A pilot in the simulator's units, named `name`.
    pub fn make(&self, name: &str) -> NetPilot {
        let pilot = match &self.proto {
            Some(p) => Pilot::with_plan(p.fork(1), self.commands.clone()),
            None => Pilot::burn(self.net, self.commands.clone(), &self.dev),
        };
        let mut p = NetPilot::new(name, pilot);
        p.overlay = self.overlay;
        p
    }
}

/// Drives `trials` with `net` (trained on the built-in units), trials in parallel, one thread each.
pub fn drive_net(net: &Net, name: &str, trials: &[Trial], device: DeviceKind, record: Option<&Path>, progress: bool) -> Result<Vec<TrialResult>> {
    drive_pilots(&Pilots::new(net, device)?, name, trials, record, progress)
}

/// Drives `trials` with one of `pilots` each, in parallel.
pub fn drive_pilots(pilots: &Pilots, name: &str, trials: &[Trial], record: Option<&Path>, progress: bool) -> Result<Vec<TrialResult>> {
    closed_loop::drive_all(&|_: &Trial| pilots.make(name), name, trials, record, progress)
}

/// [`drive_pilots`] with a drive's other outputs (overlays, videos).
pub fn drive_pilots_to(pilots: &Pilots, name: &str, trials: &[Trial], out: &closed_loop::Outputs, progress: bool) -> Result<Vec<TrialResult>> {
    closed_loop::drive_all_to(&|_: &Trial| pilots.make(name), name, trials, out, progress)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_for_the_built_in_units_are_the_built_in_map_and_other_units_convert() {
        let builtin = NetPilot::units();
        assert_eq!(NetPilot::commands_for(&builtin, &builtin).unwrap(), builtin, "exactly the built-in map");
        // A car recording in radians and m/s (configs/topics-f1tenth.toml), a net trained on a drafted map of a narrower range.
        let car = TopicMap::parse(include_str!("../../configs/topics-f1tenth.toml"), "f1tenth").unwrap();
        let mut trained = car.clone();
        (trained.steering.min, trained.steering.max) = (-0.3, 0.3);
        (trained.motor.min, trained.motor.max) = (1.98, 2.77);
        let m = NetPilot::commands_for(&trained, &car).unwrap();
        for s in [0.0, 0.25, 0.5, 1.0] {
            // The net's s in the trained units, then into the car's 0..99 commands as synth wrote them.
            let want = |t: &crate::topics::ControlTopic, c: &crate::topics::ControlTopic| 99.0 * (t.unscale(s) - c.min) / (c.max - c.min);
            assert!((m.steering.unscale(s) - want(&trained.steering, &car.steering)).abs() < 1e-9);
            assert!((m.motor.unscale(s) - want(&trained.motor, &car.motor)).abs() < 1e-9);
        }
        // Straight ahead in radians is the car's centre command.
        assert!((m.steering.unscale(0.5) - 49.5).abs() < 1e-9);
        let err = NetPilot::commands_for(&trained, &builtin).unwrap_err().to_string();
        assert!(err.contains("drive sim --topics"), "{err}");
    }
}
