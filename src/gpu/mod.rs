//! The wgpu runtime: one place that owns the instance, adapter, device and queue
//! ([`GpuContext`]), device tensors and their pool ([`GpuTensor`], [`BufferPool`]), compiled
//! pipelines ([`PipelineCache`]) and dispatch geometry ([`Dispatch`]).
//!
//! Nothing here knows about layers or models: the `ops` module builds kernels on top of it.

mod buffer;
mod context;
mod dispatch;
mod pipeline;

pub use buffer::{buffer_init, BufferPool, GpuTensor, Readback};
pub use context::{AdapterPreference, AdapterSummary, GpuContext, GpuError, GpuOptions};
pub use dispatch::{Dispatch, WORKGROUP_SIZE};
pub use pipeline::{PipelineCache, ShaderFamily};
