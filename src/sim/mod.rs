//! The built-in world (shared/spec/sim.md): a procedural track, a car, an
//! expert driver and a stereo camera. It records runs in the same MCAP
//! layout a real car produces, so training works on a fresh machine with no
//! download, and later lets a trained net drive in closed loop.

pub mod car;
pub mod closed_loop;
pub mod expert;
pub mod pilot;
pub mod record;
pub mod render;
pub mod synth;
pub mod texture;
pub mod track;

pub use render::{Condition, Rig};
pub use synth::{RunSpec, SynthOptions, default_dataset, preview, synth};
