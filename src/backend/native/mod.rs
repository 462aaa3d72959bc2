//! The native CPU backend: the network run by our own kernels on the host's cores, results
//! equal to the reference backend's CPU twins up to summation order (f32) or within the bf16
//! tolerance (AMX). Five rooms, each a folder whose module doc says what it holds and may import;
//! imports point one way, down this list (checked by `tests/imports.rs`):
//! - `planner/`: a whole plan made runnable and run ([`NativePlan`]), the only room that sees
//!   the model's graph;
//! - `layers/`: one planar layer at a time (the convolution's dispatcher and its strategies,
//!   depthwise, grouped, fused blocks, resize, the heads at chosen pixels, packed weights);
//! - `channels_last/`: the channels-last bf16 image and its layers (AMX hosts);
//! - `kernels/`: the linear algebra (SIMD lanes per instruction set, AMX tiles, GEMM f32 and
//!   bf16, im2col, epilogues, Winograd transforms);
//! - `runtime/`: the thread team, the scratch buffers, task splitting; used by every room.
//!
//! This file holds the backend's face ([`NativeBackend`], [`NativeOptions`], [`Precision`]) and
//! re-exports what the rest of the crate calls.

#![deny(clippy::undocumented_unsafe_blocks)]

pub mod channels_last;
pub mod kernels;
pub mod layers;
mod planner;
pub mod runtime;
#[cfg(test)]
mod test_values;

use std::sync::Arc;

pub use channels_last::{ChannelsLastKind, LayerWeights};
pub use kernels::isa::{kernel_table, KernelRow, KernelTable, SIMD_ENV};
pub use kernels::operands::GemmShape;
pub use kernels::sgemm::{sgemm, SgemmKernels, SgemmUpdate, Strided};
pub(crate) use kernels::simd::wide_simd;
pub use kernels::simd::{has_avx2, has_wide_simd, narrow_simd_forced};
pub use kernels::winograd::{winograd_enabled, WINOGRAD_ENV};
pub use layers::conv::{conv2d_native_into, ConvCall};
pub use layers::packing::PackedConv;
pub use layers::resize::{resize_bilinear_native, resize_bilinear_native_into};
pub use layers::strategy::{runs_in_bf16, ConvStrategy};
pub use planner::plan::NativePlan;
pub use runtime::scratch::ConvScratch;
pub(crate) use runtime::{for_each_chunk, for_each_index};

use super::{Backend, BackendError, ConvLayerInput, ConvLayerRun, LoadedModel, PreparedPlan};
use crate::model::graph::ConvLayer;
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

    fn runs_host_kernels(&self) -> bool {
        true
    }

    fn conv_layer_run<'a>(
        &self,
        layer: &'a ConvLayer,
        tensors: ConvLayerInput,
    ) -> Option<ConvLayerRun<'a>> {
        let ConvLayerInput { input, residual, mut output, offset } = tensors;
        let (options, packed) = (self.options, PackedConv::default());
        let mut scratch = ConvScratch::default();
        Some(Box::new(move || {
            let residual = residual.as_ref();
            let call = ConvCall {
                input: &input,
                weights: &layer.weights,
                spec: &layer.spec,
                residual,
                out: &mut output,
                offset,
            };
            Ok(conv2d_native_into(call, &mut scratch, options, Some(&packed))?)
        }))
    }
}

struct NativeModel {
    model: Arc<Model>,
    options: NativeOptions,
}

impl LoadedModel for NativeModel {
    /// A batch of several in bf16 on AMX runs item by item on the batch-1 plan
    /// ([`planner::prepared::ItemByItem`]): the channels-last bf16 layout serves batches of one only, and the
    /// planar bf16 kernels round differently, so a batch would not give each item its batch-1
    /// answer.
    fn prepare(&self, plan: Plan) -> Result<Box<dyn PreparedPlan>, BackendError> {
        let input = plan.values[plan.input.0];
        if input.n > 1 && self.options.precision == Precision::Bf16 && kernels::amx::available() {
            let single = self.model.plan(crate::tensor::Shape { n: 1, ..input })?;
            let single = planner::prepared::NativePrepared::new(
                Arc::clone(&self.model),
                single,
                self.options,
            );
            return Ok(Box::new(planner::prepared::ItemByItem::new(single, input.n)));
        }
        Ok(Box::new(planner::prepared::NativePrepared::new(
            Arc::clone(&self.model),
            plan,
            self.options,
        )))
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
        if kernels::amx::available() {
            Self::Bf16
        } else {
            Self::F32
        }
    }

    /// Whether this host runs the precision (bf16 needs AMX). The user-facing check, with its
    /// error, is [`crate::backend::PrecisionChoice::native`].
    pub fn runs_here(self) -> bool {
        self != Self::Bf16 || kernels::amx::available()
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
