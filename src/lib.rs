//! trigrasp: three-finger grasp detection (GNAC, DeepLab V3+ with ASPP) on WGSL compute kernels
//! and a native CPU path. Layers, each depending only on those before it:
//! `tensor` -> `ops` -> `model` -> `backend` -> `grasp` -> `eval` -> CLI / server / bench
//! (ARCHITECTURE.md).

pub mod api;
pub mod args;
pub mod backend;
pub mod bench;
pub mod eval;
pub mod grasp;
pub mod model;
pub mod ops;
pub mod server;
pub mod tensor;
