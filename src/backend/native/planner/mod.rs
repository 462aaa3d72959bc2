//! The planner room of the native backend: a whole [`crate::model::Plan`] made runnable once
//! (which layout and kernel each layer takes, what is fused, which buffers are reused) and run
//! on every call (`plan.rs`: [`plan::NativePlan`], the prepared plan behind the backend trait).
//!
//! May import every other room (layers, channels-last path, kernels, runtime); nothing imports
//! the planner but the backend's own `mod.rs`.

mod layout;
pub(crate) mod plan;
pub(crate) mod prepared;
mod steps;
