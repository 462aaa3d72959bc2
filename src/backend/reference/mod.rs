//! The reference backend: the CPU twins of the kernels, plain Rust computed from each op's
//! definition (slow, obviously correct). Every other backend is tested against it.
//!
//! | module      | twins |
//! |-------------|-------|
//! | `conv2d`    | conv with stride, padding, dilation, groups; bias, ReLU/ReLU6, residual |
//! | `resize`    | bilinear resize, both `align_corners` |
//! | `pool`      | global average pool, broadcast, max pool |
//! | `pointwise` | softmax over channels, sigmoid, add |
//! | `concat`    | copy into a channel offset |
//! | `peaks`     | peak search over the confidence logits (`ops::peaks`) |

pub mod concat;
pub mod conv2d;
pub mod peaks;
mod plan;
pub mod pointwise;
pub mod pool;
pub mod resize;

use std::sync::Arc;

use super::{Backend, BackendError, LoadedModel, PreparedPlan};
use crate::model::{MapOutputs, Model, Plan};
use crate::tensor::Tensor;

/// The CPU twins as a backend.
#[derive(Clone, Copy, Debug, Default)]
pub struct ReferenceBackend;

impl Backend for ReferenceBackend {
    fn describe(&self) -> String {
        "cpu-reference (f32)".into()
    }

    fn precision(&self) -> &'static str {
        "f32"
    }

    fn load(&self, model: Arc<Model>) -> Result<Box<dyn LoadedModel>, BackendError> {
        Ok(Box::new(ReferenceModel(model)))
    }
}

struct ReferenceModel(Arc<Model>);

impl LoadedModel for ReferenceModel {
    fn prepare(&self, plan: Plan) -> Result<Box<dyn PreparedPlan>, BackendError> {
        Ok(Box::new(ReferencePlan { model: Arc::clone(&self.0), plan }))
    }
}

struct ReferencePlan {
    model: Arc<Model>,
    plan: Plan,
}

impl PreparedPlan for ReferencePlan {
    fn run(&mut self, input: &Tensor) -> Result<MapOutputs, BackendError> {
        plan::run(self.model.network(), &self.plan, input)
    }
}
