//! The wgpu backend: the WGSL kernels (`shaders/`) on a wgpu device, a hardware GPU or Mesa's
//! software adapter. One place owns the instance, adapter, device and queue ([`GpuContext`]);
//! device tensors ([`GpuTensor`], [`Readback`], [`Gather`], each stored in a [`GpuPrecision`]),
//! compiled pipelines ([`PipelineCache`], one module per family and precision), dispatch
//! geometry ([`Dispatch`]) and prepared kernel launches ([`PreparedDispatch`]) sit on it; `ops`
//! builds each kernel family's dispatches, `plan` a whole plan's, `detect` the detector's path
//! through a plan (peaks and heads at them on the device), `profile` times them with timestamp
//! queries and [`PlanTraffic`] counts what a forward moves.

mod buffer;
mod context;
mod conv_kernel;
mod detect;
mod dispatch;
mod error;
mod kernel;
pub mod ops;
mod params;
mod pipeline;
mod plan;
mod precision;
mod profile;
mod tiling;
mod traffic;
mod weights;

pub use buffer::{
    buffer_init, words_buffer, zeroed_words, Gather, GpuTensor, Readback, WordReadback,
};
pub use context::{AdapterPreference, AdapterSummary, GpuContext, GpuOptions, TimestampSupport};
pub use conv_kernel::{ConvKernel, ConvMode, CONV_MODE_ENV, GEMM_MIN_SPATIAL_INPUTS};
pub use detect::MAX_DEVICE_TOP_K;
pub use dispatch::{Dispatch, WORKGROUP_SIZE};
pub use error::GpuError;
pub use kernel::{submit, PreparedDispatch};
pub use pipeline::{header, PipelineCache, PipelineConstants, ShaderFamily};
pub use precision::{common_precision, GpuPrecision};
pub use tiling::{GemmTiling, TilingLimits, REGISTER_BLOCK};
pub use traffic::PlanTraffic;

use std::sync::Arc;

use super::{Backend, BackendError, LoadedModel, PrecisionError, PreparedPlan};
use crate::model::{Model, Plan};

/// How the wgpu backend runs a model.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WgpuOptions {
    /// The type weights and activations are stored in (f32 unless asked for).
    pub precision: GpuPrecision,
    /// How dense convolutions choose their kernel ([`ConvKernel::of`]; `Auto` defers to
    /// `TRIGRASP_GPU_CONV` when it is set).
    pub conv: ConvMode,
}

/// WGSL kernels on one wgpu device.
#[derive(Clone)]
pub struct WgpuBackend {
    ctx: Arc<GpuContext>,
    options: WgpuOptions,
}

impl WgpuBackend {
    /// The backend on `ctx`'s device, in f32.
    pub fn new(ctx: Arc<GpuContext>) -> Self {
        Self { ctx, options: WgpuOptions::default() }
    }

    /// The backend on `ctx`'s device with `options`, or the reason the device cannot run them
    /// (f16 without `SHADER_F16`).
    pub fn with_options(
        ctx: Arc<GpuContext>,
        options: WgpuOptions,
    ) -> Result<Self, PrecisionError> {
        if !ctx.supports(options.precision) {
            return Err(PrecisionError::NoShaderF16 { adapter: ctx.adapter.to_string() });
        }
        Ok(Self { ctx, options })
    }

    /// The backend on `ctx`'s device in f32, shared.
    pub fn arc(ctx: Arc<GpuContext>) -> Arc<dyn Backend> {
        Arc::new(Self::new(ctx))
    }

    /// The device context.
    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// The options the backend runs with.
    pub fn options(&self) -> WgpuOptions {
        self.options
    }
}

impl Backend for WgpuBackend {
    fn describe(&self) -> String {
        format!("wgpu ({}): {}", self.options.precision, self.ctx.adapter)
    }

    fn precision(&self) -> &'static str {
        self.options.precision.name()
    }

    fn load(&self, model: Arc<Model>) -> Result<Box<dyn LoadedModel>, BackendError> {
        let precision = self.options.precision;
        let conv = self.options.conv.resolve()?;
        let weights = weights::GpuWeights::upload(&self.ctx, model.network(), precision, conv)?;
        Ok(Box::new(WgpuModel { ctx: Arc::clone(&self.ctx), model, weights }))
    }

    fn adapter(&self) -> Option<AdapterSummary> {
        Some(self.ctx.adapter.clone())
    }
}

/// A model's weights on the device, shared by its prepared plans.
struct WgpuModel {
    ctx: Arc<GpuContext>,
    model: Arc<Model>,
    weights: weights::GpuWeights,
}

impl LoadedModel for WgpuModel {
    fn prepare(&self, plan: Plan) -> Result<Box<dyn PreparedPlan>, BackendError> {
        let gpu_plan =
            plan::GpuPlan::new(Arc::clone(&self.ctx), &self.weights, self.model.network(), &plan)?;
        Ok(Box::new(gpu_plan))
    }
}
