//! The native CPU backend's kernels: convolution as GEMM (im2col where needed) on the `gemm`
//! crate (AVX-512 / AVX2 micro-kernels, multithreaded), direct depthwise convolution, fused
//! epilogues, a separable bilinear resize (bitwise equal to its twin), and the channels-last
//! bf16 layout of the backbone and ASPP on AMX hosts. Results equal the CPU twins of the
//! reference backend up to summation order; pooling and broadcasts are cheap and run on the
//! twins' `_into` forms. [`NativePlan`] (`plan.rs`) runs a whole plan, [`peak_heads`] the heads
//! at chosen pixels.
//!
//! One file per concept:
//! - which kernel runs a layer: `strategy.rs` ([`ConvStrategy::of`] for planar f32,
//!   [`ChannelsLastKind::of`] for channels-last bf16);
//! - the planar convolution, "check, pick the strategy, run it": `conv.rs`
//!   ([`conv2d_native_into`]); its kernels `depthwise.rs`, `few_outputs.rs`, `per_tap.rs`,
//!   `winograd.rs` (f32 3x3 by F(4x4, 3x3)),
//!   `pixel_chunks.rs` (1x1 and im2col in pixel chunks, over `im2col.rs`), on the products of
//!   `gemm.rs` (f32 `gemm` crate, bf16 [`amx`] tiles), finished by `epilogue.rs`; layers of
//!   one input run as one Winograd layer: `siblings.rs`;
//! - the packed weights both layouts multiply: `packing.rs` ([`PackedConv`], [`LayerWeights`]);
//! - every buffer reused between calls: `scratch.rs` ([`ConvScratch`], one per caller, and
//!   the per-thread buffers);
//! - the SIMD chosen at run time: `simd/` ([`has_wide_simd`], [`has_avx2`], `wide_simd!`,
//!   AVX-512 lanes);
//! - the channels-last image and its kernels: [`channels_last`]; fused inverted-residual
//!   blocks: [`block`]; the planar resize: `resize.rs`.

#![deny(clippy::undocumented_unsafe_blocks)]

pub mod amx;
pub mod block;
pub mod channels_last;
mod conv;
mod depthwise;
mod epilogue;
mod few_outputs;
mod gemm;
mod group;
mod im2col;
mod packing;
pub mod peak_heads;
mod per_tap;
mod pixel_chunks;
mod plan;
mod resize;
mod scratch;
mod sgemm;
mod siblings;
mod simd;
mod strategy;
mod tasks;
pub mod team;
#[cfg(test)]
mod test_values;
mod valid_taps;
mod winograd;

use std::sync::Arc;

pub use conv::conv2d_native_into;
pub use packing::{LayerWeights, PackedConv};
pub use plan::NativePlan;
pub use resize::{resize_bilinear_native, resize_bilinear_native_into};
pub use scratch::ConvScratch;
pub use sgemm::{sgemm, SgemmKernels};
pub(crate) use simd::wide_simd;
pub use simd::{has_avx2, has_wide_simd, narrow_simd_forced, SIMD_ENV};
pub use strategy::{runs_in_bf16, ChannelsLastKind, ConvStrategy};
pub use winograd::{winograd_enabled, WINOGRAD_ENV};

use super::{Backend, BackendError, LoadedModel, PreparedPlan};
/// The user's choice and its errors live in `backend::precision` (they span the backends);
/// re-exported here, where they were first.
pub use super::{PrecisionChoice, PrecisionError};
use crate::model::{Model, Plan};

/// The native CPU kernels as a backend.
#[derive(Clone, Copy, Debug, Default)]
pub struct NativeBackend {
    /// Threads and precision.
    pub options: NativeOptions,
}

impl NativeBackend {
    /// The backend with `options`.
    pub fn new(options: NativeOptions) -> Self {
        Self { options }
    }

    /// The backend with `options`, shared.
    pub fn arc(options: NativeOptions) -> Arc<dyn Backend> {
        Arc::new(Self::new(options))
    }
}

impl Backend for NativeBackend {
    fn describe(&self) -> String {
        format!("cpu ({} threads, {})", self.options.threads, self.options.precision.name())
    }

    fn precision(&self) -> &'static str {
        self.options.precision.name()
    }

    fn load(&self, model: Arc<Model>) -> Result<Box<dyn LoadedModel>, BackendError> {
        Ok(Box::new(NativeModel { model, options: self.options }))
    }

    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
}

struct NativeModel {
    model: Arc<Model>,
    options: NativeOptions,
}

impl LoadedModel for NativeModel {
    /// A batch of several in bf16 on AMX runs item by item on the batch-1 plan
    /// ([`plan::ItemByItem`]): the channels-last bf16 layout serves batches of one only, and the
    /// planar bf16 kernels round differently, so a batch would not give each item its batch-1
    /// answer.
    fn prepare(&self, plan: Plan) -> Result<Box<dyn PreparedPlan>, BackendError> {
        let input = plan.values[plan.input.0];
        if input.n > 1 && self.options.precision == Precision::Bf16 && amx::available() {
            let single = self.model.plan(crate::tensor::Shape { n: 1, ..input })?;
            let single = plan::NativePrepared::new(Arc::clone(&self.model), single, self.options);
            return Ok(Box::new(plan::ItemByItem::new(single, input.n)));
        }
        Ok(Box::new(plan::NativePrepared::new(Arc::clone(&self.model), plan, self.options)))
    }
}

/// `f((index, chunk))` for each `chunk_len`-long piece of `data`: spread over the threads where
/// `parallel` ([`team::for_each_chunk_mut`]: the team inside [`team::scope`], else rayon), else
/// in order on the calling thread.
pub(crate) fn for_each_chunk<T: Send>(
    data: &mut [T],
    chunk_len: usize,
    parallel: bool,
    f: impl Fn((usize, &mut [T])) + Sync + Send,
) {
    if parallel {
        team::for_each_chunk_mut(data, chunk_len, f);
    } else {
        data.chunks_mut(chunk_len).enumerate().for_each(f);
    }
}

/// `f(i)` for each `i < count`: spread over the threads where `parallel` (as
/// [`for_each_chunk`] spreads its pieces), else in order on the calling thread.
pub(crate) fn for_each_index(count: usize, parallel: bool, f: impl Fn(usize) + Sync + Send) {
    if parallel {
        team::for_each_index(count, f);
    } else {
        (0..count).for_each(f);
    }
}

/// The arithmetic of the native convolutions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Precision {
    /// f32 products and sums: equal to the CPU twins up to summation order.
    #[default]
    F32,
    /// Inputs and weights rounded to bf16, products summed in f32, on AMX tiles (the dense
    /// layers with 16 or more output channels; the rest stays f32). Needs an AMX CPU.
    Bf16,
}

impl Precision {
    /// The fastest precision this host runs: bf16 where AMX is available, else f32.
    pub fn fastest() -> Self {
        if amx::available() {
            Self::Bf16
        } else {
            Self::F32
        }
    }

    /// Checks that this host runs the precision.
    pub fn check_supported(self) -> Result<Self, PrecisionError> {
        match self {
            Self::Bf16 if !amx::available() => Err(PrecisionError::NoAmx),
            p => Ok(p),
        }
    }

    /// Lower-case name (`f32`, `bf16`).
    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
        }
    }
}

/// Threads and arithmetic of the native kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NativeOptions {
    /// Worker threads for GEMM and depthwise convolution.
    pub threads: usize,
    /// The convolutions' arithmetic.
    pub precision: Precision,
}

impl Default for NativeOptions {
    /// One thread per available core, f32.
    fn default() -> Self {
        Self {
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            precision: Precision::F32,
        }
    }
}
