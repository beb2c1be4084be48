//! `drive train`: the paper's optimiser and epochs, validation, convergence
//! metrics, checkpoints that resume exactly.

pub mod config;
pub mod metrics;
pub mod trainer;
