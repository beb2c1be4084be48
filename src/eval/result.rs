//! What one training of a comparison gave: its convergence figures, cut to
//! the plan's epochs. Its own module so that the tables (`compare`), Table 3
//! (`closed`), the claims and the report all read it without importing
//! each other.

use serde::Serialize;

use crate::train::metrics::{self, Convergence};

/// One finished training run, cut to the plan's epochs.
#[derive(Clone, Debug, Serialize)]
pub struct TrainingResult {
    pub model: String,
    pub seed: u64,
    pub dir: String,
    pub reused: bool,
    pub conv: Convergence,
    pub authors: Convergence,
    pub params: usize,
    pub mean_baseline_loss: f64,
    pub samples_per_s: f64,
    pub wall_s: f64,
    pub train_runs: usize,
    pub val_runs: usize,
    pub train_pool: usize,
    pub val_samples: usize,
    pub val_losses: Vec<f64>,
    /// Epochs trained, and why training ended there.
    #[serde(default)]
    pub epochs_trained: usize,
    #[serde(default)]
    pub stopped: String,
}

impl TrainingResult {
    /// Whether this training beat predicting the training mean ([`metrics::beat_the_mean`]).
    pub fn learned(&self) -> bool {
        metrics::beat_the_mean(self.conv.min_loss, self.mean_baseline_loss)
    }
}

