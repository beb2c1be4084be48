//! drive: end-to-end driving nets for RC cars, after Hou, Hornauer and
//! Zipser's "Fast Recurrent Fully Convolutional Networks for Direct
//! Perception in Autonomous Driving". The data flow is the module list:
//! recorded runs -> windows -> [`models`] -> training -> evaluation, with
//! the simulator beside evaluation and the car-side modules last.

// Shared facts and plumbing, used by every layer.
pub mod device;
pub mod facts;
pub mod fsutil;
pub mod plot;
// Recordings: ROS 2 messages, the topic map, runs and their windows.
pub mod ros;
pub mod topics;
pub mod runs;
// The nets, and the kernels and operations they run on.
pub mod kernels;
pub mod fast;
pub mod models;
pub mod experiment;
pub mod checkpoint;
// Training, then evaluation and the simulated track it drives.
pub mod train;
pub mod sim;
pub mod eval;
// On the car: the inference plan, the pilot, predictions, export, speed.
pub mod plan;
pub mod pilot;
pub mod predict;
pub mod dagger;
pub mod export;
pub mod bench;
pub mod viz;
