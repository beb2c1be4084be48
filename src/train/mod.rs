//! `drive train`: the paper's optimiser and epochs (`trainer`: the epoch
//! loop), the data and its split (`data`), validation (`validate`), the
//! state that resumes exactly (`state`), convergence metrics, configs.

pub mod config;
mod data;
pub mod metrics;
mod options;
mod state;
pub mod trainer;
mod validate;
