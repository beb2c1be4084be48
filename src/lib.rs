//! drive: end-to-end driving nets for RC cars, after Hou, Hornauer and
//! Zipser's "Fast Recurrent Fully Convolutional Networks for Direct
//! Perception in Autonomous Driving". The data flow is the module list:
//! recorded runs -> windows -> [`models`] -> training -> evaluation.

pub mod bench;
pub mod checkpoint;
pub mod device;
pub mod eval;
pub mod export;
pub mod fast;
pub mod fsutil;
pub mod kernels;
pub mod models;
pub mod pilot;
pub mod plan;
pub mod predict;
pub mod ros;
pub mod runs;
pub mod sim;
pub mod topics;
pub mod train;
