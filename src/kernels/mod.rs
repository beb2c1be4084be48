//! Fast CPU kernels for the nets' layers: f32 slices in, f32 slices out,
//! no burn types. Written once over the [`simd::Simd`] trait and compiled
//! for AVX-512, AVX2 and portable Rust, chosen at run time
//! ([`simd::Isa::detect`]). The inference plan (`crate::plan`) runs the
//! nets on them.

pub mod conv;
pub mod conv_grad;
pub mod dropout;
pub mod layout;
pub mod lstm;
pub mod norm;
pub mod peak;
pub mod pool;
pub mod simd;
pub mod winograd;

pub use conv::{Act, ConvIo, ConvShape, PackedConv};
pub use layout::{Block, Layout};
pub use pool::{Pool, PoolKind};
pub use simd::Isa;
pub use winograd::WinoConv;
