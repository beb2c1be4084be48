//! The compute device is a run-time choice so that later backends (GPU) slot
//! in without touching the nets. Both CPU backends must agree to 1e-4 on the
//! same weights; `tests/models.rs` checks it.

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    /// burn's pure-Rust CPU backend with SIMD kernels: the fast default.
    #[default]
    Flex,
    /// burn's ndarray CPU backend (deprecated upstream; kept as a cross-check).
    Ndarray,
    /// burn's wgpu backend (Vulkan, Metal, DX12): the default adapter, or the
    /// N-th that wgpu lists (`wgpu:N`). Needs a build with the `wgpu`
    /// feature; the nets run on burn's stock operations there (drive's own
    /// kernels are CPU code).
    Wgpu(Option<usize>),
}

impl std::str::FromStr for DeviceKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "flex" => Ok(DeviceKind::Flex),
            "ndarray" => Ok(DeviceKind::Ndarray),
            "wgpu" => Ok(DeviceKind::Wgpu(None)),
            _ => match s.strip_prefix("wgpu:") {
                Some(n) => n.parse().map(|n| DeviceKind::Wgpu(Some(n))).map_err(|_| format!("'{s}': the adapter after wgpu: is a number (wgpu:0, wgpu:1, ...)")),
                None => Err(format!("'{s}' is not a device: flex, ndarray, wgpu or wgpu:N")),
            },
        }
    }
}

impl std::fmt::Display for DeviceKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DeviceKind::Wgpu(Some(n)) => write!(f, "wgpu:{n}"),
            other => f.write_str(other.name()),
        }
    }
}

/// The wgpu device of this process, opened once: burn's wgpu runtime can be
/// initialised only once per adapter.
#[cfg(feature = "wgpu")]
static WGPU: std::sync::OnceLock<Result<Device, String>> = std::sync::OnceLock::new();

#[cfg(feature = "wgpu")]
fn open_wgpu(adapter: Option<usize>) -> Result<Device, String> {
    let hint = "install a GPU driver with Vulkan (or Metal, DX12); on Debian, mesa-vulkan-drivers gives a Vulkan device on the CPU (lavapipe) for checks";
    let got = std::panic::catch_unwind(|| match adapter {
        None => Device::wgpu_options().init().map_err(|e| format!("no wgpu adapter could be opened ({e}); {hint}")),
        Some(i) => {
            let all = Device::enumerate(burn::tensor::DeviceType::Wgpu);
            all.get(i).cloned().ok_or_else(|| format!("--device wgpu:{i}: wgpu lists {} adapter(s) (wgpu:0 to wgpu:{}); {hint}", all.len(), all.len().saturating_sub(1)))
        }
    });
    got.unwrap_or_else(|_| Err(format!("opening the wgpu adapter failed; {hint}")))
}

impl DeviceKind {
    /// Whether the device can be used here, opening it where it must be
    /// (wgpu). Every command checks this first, so that a missing adapter
    /// or a build without GPU support is an error saying what to do, not a
    /// panic in the middle of a run.
    pub fn check(self) -> anyhow::Result<()> {
        match self {
            DeviceKind::Flex | DeviceKind::Ndarray => Ok(()),
            #[cfg(feature = "wgpu")]
            DeviceKind::Wgpu(adapter) => WGPU.get_or_init(|| open_wgpu(adapter)).clone().map(|_| ()).map_err(anyhow::Error::msg),
            #[cfg(not(feature = "wgpu"))]
            DeviceKind::Wgpu(_) => anyhow::bail!(
                "--device {self}: this drive was built without GPU support; rebuild it with `cargo build --release --features wgpu` \
                 (docs/gpu.md), and install a GPU driver with Vulkan"
            ),
        }
    }

    /// The inference device (no autodiff). For wgpu, [`DeviceKind::check`]
    /// must have succeeded first (the commands do it); otherwise this panics
    /// with its error.
    pub fn device(self) -> Device {
        match self {
            DeviceKind::Flex => Device::flex(),
            #[allow(deprecated)]
            DeviceKind::Ndarray => Device::ndarray(),
            #[cfg(feature = "wgpu")]
            DeviceKind::Wgpu(adapter) => WGPU.get_or_init(|| open_wgpu(adapter)).clone().unwrap_or_else(|e| panic!("{e}")),
            #[cfg(not(feature = "wgpu"))]
            DeviceKind::Wgpu(_) => panic!("this drive was built without the wgpu feature"),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            DeviceKind::Flex => "flex",
            DeviceKind::Ndarray => "ndarray",
            DeviceKind::Wgpu(_) => "wgpu",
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
