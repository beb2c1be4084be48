//! drive's kernels (flex) against burn's stock operations (ndarray) in
//! training: from one start, on the same batches and dropout masks, the
//! losses agree, so a backend that runs the stock operations (ndarray
//! here, wgpu in tests/wgpu.rs) trains the same net.
//!
//! Why three steps only for SqueezeFCN and F-RFCN: Adam's first step moves
//! every weight by the learning rate times the sign of its gradient,
//! whatever the gradient's size, so weights whose gradient is float noise
//! move in opposite directions on two backends (measured on Nvidia: 33 of
//! 372,022 weights 2e-3 apart after one step, the rest within 5e-4). Batch
//! normalization in training mode divides by the batch's standard
//! deviations, small for some of Nvidia's channels at batch 8, and the
//! next steps' losses part: after three steps, training loss 2e-2 and
//! validation 5e-3 relative on Nvidia, 2e-4 on FCN (2026-12-16).

#[path = "common/epoch.rs"]
mod epoch;

use drive::device::DeviceKind;
use drive::models::ModelKind;
use epoch::{BATCH, assert_agree, rows};

#[test]
fn one_adam_step_on_burns_stock_ops_trains_every_net_as_drives_kernels_do() {
    for kind in [ModelKind::Fcn, ModelKind::SqueezeFcn, ModelKind::Frfcn, ModelKind::Nvidia] {
        let dir = tempfile::tempdir().unwrap();
        let (f, n) = rows(kind, DeviceKind::Flex, DeviceKind::Ndarray, BATCH, dir.path());
        assert_agree(kind, (&f, &n), ("flex", "ndarray"), 1e-4);
    }
}

#[test]
fn three_adam_steps_agree_on_the_nets_whose_norms_do_not_amplify_noise() {
    for kind in [ModelKind::SqueezeFcn, ModelKind::Frfcn] {
        let dir = tempfile::tempdir().unwrap();
        let (f, n) = rows(kind, DeviceKind::Flex, DeviceKind::Ndarray, 3 * BATCH, dir.path());
        assert_agree(kind, (&f, &n), ("flex", "ndarray"), 1e-4);
    }
}
