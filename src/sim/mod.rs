//! The built-in world: a procedural track, a car, an
//! expert driver and a stereo camera. It records runs in the same MCAP
//! layout a real car produces, so training works on a fresh machine with no
//! download, and later lets a trained net drive in closed loop.

pub mod cache;
pub mod car;
pub mod closed_loop;
pub mod expert;
pub mod pilot;
pub mod preview;
pub mod record;
pub mod render;
pub mod ros_car;
pub mod stereo;
pub mod synth;
pub mod texture;
pub mod track;

pub use render::{Condition, Rig};
pub use cache::default_dataset;
pub use preview::preview;
pub use synth::{RunSpec, SynthOptions, synth};
