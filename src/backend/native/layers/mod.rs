//! The layers room of the native backend: one planar (NCHW f32, or bf16 on AMX) layer at a
//! time, each choosing and driving kernels of `super::kernels`. Which kernel runs a layer
//! (`strategy.rs`), the convolution's dispatcher (`conv.rs`: check, pick, run) and its
//! per-layer drivers (`depthwise.rs`, `few_outputs.rs`, `per_tap.rs`, `pixel_chunks.rs`,
//! `valid_taps.rs`), layers of one input run as one (`siblings.rs`), the weights
//! packed once per layer (`packing.rs`), fused inverted-residual blocks (`block.rs`), the
//! bilinear resize (`resize.rs`) and the heads at chosen pixels (`peak_heads.rs`).
//!
//! May import: the kernels, the channels-last path (`super::channels_last`, whose weights a
//! [`packing::PackedConv`] keeps) and the runtime; never the planner.

pub mod block;
pub(crate) mod conv;
pub(crate) mod depthwise;
pub(crate) mod few_outputs;
pub(crate) mod packing;
pub mod peak_heads;
pub(crate) mod per_tap;
pub(crate) mod pixel_chunks;
pub(crate) mod resize;
pub(crate) mod siblings;
pub(crate) mod strategy;
pub(crate) mod valid_taps;
