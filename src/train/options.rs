//! What one training is asked to do: the experiment, where it goes, how
//! it resumes and stops. Below both the trainer and its saved state, which
//! both read it.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use crate::device::DeviceKind;
use crate::experiment::Experiment;

pub struct Options {
    pub exp: Experiment,
    pub out: PathBuf,
    pub device: DeviceKind,
    pub resume: bool,
    /// With `resume`: a new epoch budget (otherwise the saved run's).
    pub resume_epochs: Option<usize>,
    /// With `resume`: a new patience (otherwise the saved run's).
    pub resume_patience: Option<usize>,
    /// Start over even if OUT already holds a training trainer.
    pub force: bool,
    pub progress: bool,
    /// Set by Ctrl-C: finish the batch, save, stop.
    pub interrupt: Arc<AtomicBool>,
    /// Tests: behave as if interrupted after this many batches in total.
    pub stop_after_batches: Option<usize>,
}

