//! The kernel families' GPU halves: each module packs its parameters (the mirror of its WGSL
//! `Params` struct) and prepares its dispatch. One WGSL file per family under `shaders/`.
//!
//! | module      | shader                 |
//! |-------------|------------------------|
//! | `conv2d`    | `shaders/conv2d.wgsl`  |
//! | `conv_gemm` | `shaders/conv_gemm.wgsl` |
//! | `resize`    | `shaders/resize.wgsl`  |
//! | `pool`      | `shaders/pool.wgsl`    |
//! | `pointwise` | `shaders/pointwise.wgsl` |
//! | `concat`    | `shaders/concat.wgsl`  |
//! | `peaks`     | `shaders/peaks.wgsl`   |
//! | `peak_heads` | `shaders/peak_heads.wgsl` |

pub mod concat;
pub mod conv2d;
pub mod conv_gemm;
pub mod peak_heads;
pub mod peaks;
pub mod pointwise;
pub mod pool;
pub mod resize;
