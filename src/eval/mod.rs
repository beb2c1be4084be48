//! Comparing nets: training them under one protocol over seeds
//! (`compare`), the figures' statistics (`stats`), the tables written out
//! (`report`), the nets driving closed loop for Table 3 (`closed`, on
//! `sim::closed_loop`), the paper's claims checked (`claims`), and offline
//! errors of one checkpoint on held-out runs (`offline`). `result` is one
//! training's figures, which all of them read.

pub mod claims;
pub mod closed;
pub mod compare;
pub mod gradient;
pub mod offline;
pub mod report;
pub mod result;
pub mod saliency;
pub mod stats;
