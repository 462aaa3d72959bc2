//! The native CPU backend's kernels: convolution as GEMM (im2col where needed) on the `gemm`
//! crate (AVX-512 / AVX2 micro-kernels, multithreaded), direct depthwise convolution, fused
//! epilogues. Results equal the CPU twins in `ops` up to summation order; the other layer
//! kinds are cheap and run on the twins' `_into` forms.

mod conv;

pub use conv::{conv2d_native_into, ConvScratch};

/// Threads for the native kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NativeOptions {
    /// Worker threads for GEMM and depthwise convolution.
    pub threads: usize,
}

impl Default for NativeOptions {
    /// One thread per available core.
    fn default() -> Self {
        Self { threads: std::thread::available_parallelism().map_or(1, |n| n.get()) }
    }
}
