//! Validation: the loss and step-0 errors of the net on the fixed
//! validation sample, and the loss of the baseline every net must beat.

use std::sync::Arc;

use anyhow::{Context, Result, bail};

use crate::device::DeviceKind;
use crate::models::Net;
use crate::plan::batch::Inference;
use crate::runs::dataset::{Dataset, Sample};
use crate::runs::loader::Loader;
use crate::runs::split::Split;

/// Validation loss (MSE over all outputs) and step-0 RMSE of steering and
/// motor. On flex the windows go through
/// the inference plan, burn's forward elsewhere: the same outputs to about
/// 1e-6, and on 2 cores several times faster (validation was half of an
/// F-RFCN epoch of 339 samples against 942 validation windows).
pub(super) fn validate(net: &Net, loader: &Arc<Loader>, val: &[Sample], batch: usize, device: DeviceKind) -> Result<(f64, f64, f64)> {
    let (mut se, mut se_s, mut se_m, mut n, mut rows) = (0f64, 0f64, 0f64, 0usize, 0usize);
    let steps = loader.steps();
    let mut inference = Inference::new(net, device, crate::device::init_threads(None))?;
    for b in loader.batches(val.to_vec(), batch) {
        if b.is_empty() {
            continue;
        }
        let k = b.len();
        let pred = inference.forward(b.x).context("validation")?;
        let want = b.y;
        for (i, (p, w)) in pred.iter().zip(&want).enumerate() {
            let d = (*p - *w) as f64;
            se += d * d;
            if i % (steps * 2) == 0 {
                se_s += d * d;
            } else if i % (steps * 2) == 1 {
                se_m += d * d;
            }
        }
        n += pred.len();
        rows += k;
    }
    if rows == 0 {
        bail!("no validation sample could be read");
    }
    Ok((se / n as f64, (se_s / rows as f64).sqrt(), (se_m / rows as f64).sqrt()))
}

/// MSE on the validation sample of predicting the mean training target, per output.
pub(super) fn mean_baseline(ds: &Dataset, split: &Split) -> f64 {
    let steps = ds.cfg.steps_out;
    let mean = ds.mean_targets(&split.train_pool);
    let mut se = 0.0;
    for s in &split.val {
        se += ds.targets(*s).iter().zip(&mean).map(|(v, m)| (*v as f64 - m).powi(2)).sum::<f64>();
    }
    se / (split.val.len().max(1) * steps * 2) as f64
}

