//! The wgpu backend: the WGSL kernels (`shaders/`) on a wgpu device, a hardware GPU or Mesa's
//! software adapter. One place owns the instance, adapter, device and queue ([`GpuContext`]);
//! device tensors ([`GpuTensor`], [`Readback`]), compiled pipelines ([`PipelineCache`]),
//! dispatch geometry ([`Dispatch`]) and prepared kernel launches ([`PreparedDispatch`]) sit on
//! it; `ops` builds each kernel family's dispatches, `plan` a whole plan's.

mod buffer;
mod context;
mod dispatch;
mod kernel;
pub mod ops;
mod params;
mod pipeline;
mod plan;

pub use buffer::{buffer_init, GpuTensor, Readback};
pub use context::{AdapterPreference, AdapterSummary, GpuContext, GpuError, GpuOptions};
pub use dispatch::{Dispatch, WORKGROUP_SIZE};
pub use kernel::{submit, PreparedDispatch};
pub use pipeline::{PipelineCache, ShaderFamily};

use std::sync::Arc;

use super::{Backend, BackendError, LoadedModel, PreparedPlan};
use crate::model::{Model, Plan};

/// WGSL kernels on one wgpu device.
#[derive(Clone)]
pub struct WgpuBackend {
    ctx: Arc<GpuContext>,
}

impl WgpuBackend {
    /// The backend on `ctx`'s device.
    pub fn new(ctx: Arc<GpuContext>) -> Self {
        Self { ctx }
    }

    /// The backend on `ctx`'s device, shared.
    pub fn arc(ctx: Arc<GpuContext>) -> Arc<dyn Backend> {
        Arc::new(Self::new(ctx))
    }

    /// The device context.
    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }
}

impl Backend for WgpuBackend {
    fn describe(&self) -> String {
        format!("wgpu: {}", self.ctx.adapter)
    }

    fn load(&self, model: Arc<Model>) -> Result<Box<dyn LoadedModel>, BackendError> {
        let weights = plan::GpuWeights::upload(&self.ctx, model.network())?;
        Ok(Box::new(WgpuModel { ctx: Arc::clone(&self.ctx), model, weights }))
    }

    fn adapter(&self) -> Option<AdapterSummary> {
        Some(self.ctx.adapter.clone())
    }

    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
}

/// A model's weights on the device, shared by its prepared plans.
struct WgpuModel {
    ctx: Arc<GpuContext>,
    model: Arc<Model>,
    weights: plan::GpuWeights,
}

impl LoadedModel for WgpuModel {
    fn prepare(&self, plan: Plan) -> Result<Box<dyn PreparedPlan>, BackendError> {
        let gpu_plan =
            plan::GpuPlan::new(Arc::clone(&self.ctx), &self.weights, self.model.network(), &plan)?;
        Ok(Box::new(gpu_plan))
    }
}
