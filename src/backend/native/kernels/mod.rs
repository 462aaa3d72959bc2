//! The kernels room of the native backend: the linear algebra every layer is built from, and
//! nothing that knows a layer. Which instruction set they run is one kernel table per process
//! (`isa.rs`: [`isa::kernel_table`]), read by every hot loop. The SIMD lanes per instruction set (`simd/`: AVX-512 and AVX2
//! in `x86_64.rs`, the portable loops in `fallback.rs`), the AMX bf16 tiles and their packed
//! operands (`amx.rs`), the f32 GEMM over the `gemm` crate and the bf16 one over AMX
//! (`gemm.rs`, `sgemm.rs`) and their operands (`operands.rs`), im2col (`im2col.rs`), one group's input to a planar kernel (`group.rs`), the fused epilogues (bias, activation,
//! residual: `epilogue.rs`) and Winograd's F(4x4, 3x3) transforms (`winograd.rs`).
//!
//! May import: the runtime room (`super::runtime`: threads, scratch), `crate::ops`,
//! `crate::tensor`, external crates; never the layers, the channels-last path or the planner.

pub mod amx;
pub(crate) mod epilogue;
pub(crate) mod gemm;
pub(crate) mod group;
pub(crate) mod im2col;
pub mod isa;
pub(crate) mod operands;
pub(crate) mod sgemm;
pub(crate) mod simd;
pub(crate) mod winograd;
