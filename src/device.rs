//! The compute device is a run-time choice so that later backends (GPU) slot
//! in without touching the nets. Both CPU backends must agree to 1e-4 on the
//! same weights; `tests/models.rs` checks it.

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    /// burn's pure-Rust CPU backend with SIMD kernels: the fast default.
    #[default]
    Flex,
    /// burn's ndarray CPU backend (deprecated upstream; kept as a cross-check).
    Ndarray,
}

impl DeviceKind {
    /// The inference device (no autodiff).
    pub fn device(self) -> Device {
        match self {
            DeviceKind::Flex => Device::flex(),
            #[allow(deprecated)]
            DeviceKind::Ndarray => Device::ndarray(),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            DeviceKind::Flex => "flex",
            DeviceKind::Ndarray => "ndarray",
        }
    }
}

/// Sizes rayon's global pool, which both CPU backends run their kernels on.
/// Must run before the first tensor operation; later calls are ignored
/// (rayon's global pool can be built once per process), which is why the
/// function returns the count actually in force.
pub fn init_threads(threads: Option<usize>) -> usize {
    if let Some(n) = threads {
        let _ = rayon::ThreadPoolBuilder::new().num_threads(n.max(1)).build_global();
    }
    rayon::current_num_threads()
}

/// Training frees and reallocates tensors of tens of megabytes every step.
/// glibc serves allocations that large with mmap and returns them to the
/// kernel on free, so each step pays for fresh zeroed pages: on 2 cores this
/// was a third of a training step's time in system calls. Raising the mmap
/// and trim thresholds keeps freed memory for reuse. (Measured with
/// `drive bench --train --threads 2`: system time from 95 s to 1.3 s over
/// the four nets; squeezefcn 19.5 -> 25.1 samples/s, frfcn 3.1 -> 3.4.)
/// Not mapping large blocks at all (`M_MMAP_MAX = 0`) then took F-RFCN from
/// 2.4 to 3.4 samples/s in back-to-back runs (system time 18.8 -> 5.7 s),
/// for a peak RSS of 3.2 instead of 2.8 GB.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator tunables; called before training allocates.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        // Blocks above the mmap threshold's cap (32 MiB) would still be
        // mapped and unmapped every step; F-RFCN's activations are ~200 MB.
        libc::mallopt(libc::M_MMAP_MAX, 0);
    }
}
