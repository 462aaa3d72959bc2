//! trigrasp: three-finger grasp detection (GNAC, DeepLab V3+ with ASPP) on WGSL compute kernels
//! and a native CPU path. Layers, each depending only on those before it:
//! `tensor` -> `gpu` -> `ops` -> `model` -> `grasp` -> CLI / server.

pub mod api;
pub mod bench;
pub mod eval;
pub mod gpu;
pub mod grasp;
pub mod model;
pub mod native;
pub mod ops;
pub mod server;
pub mod tensor;
