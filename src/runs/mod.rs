//! Recorded runs -> training windows: MCAP reading, message decoding,
//! frame alignment, segments and windows, splits, and the batch loader.

pub mod decode;
pub mod draft;
pub mod mcap_read;
pub mod mcap_records;
pub mod recording;
pub mod config;
pub mod index;
pub mod dataset;
pub mod loader;
pub mod split;
pub mod inspect;
