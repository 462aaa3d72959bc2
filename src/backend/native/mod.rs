//! The native CPU backend's kernels: convolution as GEMM (im2col where needed) on the `gemm`
//! crate (AVX-512 / AVX2 micro-kernels, multithreaded), direct depthwise convolution, fused
//! epilogues, a separable bilinear resize (bitwise equal to its twin), and the channels-last
//! bf16 layout of the backbone and ASPP on AMX hosts. Results equal the CPU twins of the
//! reference backend up to summation order; pooling and broadcasts are cheap and run on the
//! twins' `_into` forms. [`plan`] runs a whole plan, [`peak_heads`] the heads at chosen pixels.

pub mod amx;
pub mod block;
pub mod channels_last;
mod conv;
pub mod peak_heads;
mod plan;
mod resize;

use std::sync::Arc;

pub use conv::{conv2d_native_into, runs_in_bf16, ConvScratch, PackedConv};
pub use plan::NativePlan;
pub use resize::resize_bilinear_native_into;

use super::{Backend, BackendError, LoadedModel, PreparedPlan};
use crate::model::{Model, Plan};

/// The native CPU kernels as a backend.
#[derive(Clone, Copy, Debug, Default)]
pub struct NativeBackend {
    /// Threads and precision.
    pub options: NativeOptions,
}

impl NativeBackend {
    /// The backend with `options`.
    pub fn new(options: NativeOptions) -> Self {
        Self { options }
    }

    /// The backend with `options`, shared.
    pub fn arc(options: NativeOptions) -> Arc<dyn Backend> {
        Arc::new(Self::new(options))
    }
}

impl Backend for NativeBackend {
    fn describe(&self) -> String {
        format!("cpu ({} threads, {})", self.options.threads, self.options.precision.name())
    }

    fn load(&self, model: Arc<Model>) -> Result<Box<dyn LoadedModel>, BackendError> {
        Ok(Box::new(NativeModel { model, options: self.options }))
    }

    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
}

struct NativeModel {
    model: Arc<Model>,
    options: NativeOptions,
}

impl LoadedModel for NativeModel {
    fn prepare(&self, plan: Plan) -> Result<Box<dyn PreparedPlan>, BackendError> {
        Ok(Box::new(plan::NativePrepared::new(Arc::clone(&self.model), plan, self.options)))
    }
}

/// The environment variable that forces the narrow SIMD paths: `TRIGRASP_SIMD=narrow` runs the
/// native kernels as they run on a CPU without AVX-512 (AVX2-only hosts), whatever this CPU has.
pub const SIMD_ENV: &str = "TRIGRASP_SIMD";

/// Whether [`SIMD_ENV`] asks for the narrow paths (no AVX-512, so no AMX either).
pub fn narrow_simd_forced() -> bool {
    std::env::var(SIMD_ENV).is_ok_and(|v| v.eq_ignore_ascii_case("narrow"))
}

/// Whether the `wide_simd!` copies of hot loops run: the CPU has the AVX-512 subset they are
/// compiled for, and [`SIMD_ENV`] does not ask for the narrow paths.
pub fn has_wide_simd() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static WIDE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *WIDE.get_or_init(|| {
            !narrow_simd_forced()
                && is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512bw")
                && is_x86_feature_detected!("avx512vl")
                && is_x86_feature_detected!("fma")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// `wide_simd!(fn name(args) => body_fn)` defines `name`, which runs the `#[inline(always)]`
/// function `body_fn` compiled for AVX-512 where the CPU has it (its loops then vectorise 16
/// lanes wide instead of the 4 of the x86-64 baseline this crate is built for), else as built.
macro_rules! wide_simd {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) => $body:path) => {
        $(#[$meta])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2,fma")]
            #[allow(clippy::too_many_arguments)]
            unsafe fn wide($($arg: $ty),*) {
                $body($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            if $crate::backend::native::has_wide_simd() {
                // SAFETY: the features were detected on this CPU.
                return unsafe { wide($($arg),*) };
            }
            $body($($arg),*)
        }
    };
}
pub(crate) use wide_simd;

/// `f((index, chunk))` for each `chunk_len`-long piece of `data`, in order: spread over rayon's
/// pool where `parallel`, else on the calling thread.
pub(crate) fn for_each_chunk<T: Send>(
    data: &mut [T],
    chunk_len: usize,
    parallel: bool,
    f: impl Fn((usize, &mut [T])) + Sync + Send,
) {
    use rayon::prelude::*;
    if parallel {
        data.par_chunks_mut(chunk_len).enumerate().for_each(f);
    } else {
        data.chunks_mut(chunk_len).enumerate().for_each(f);
    }
}

/// The arithmetic of the native convolutions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Precision {
    /// f32 products and sums: equal to the CPU twins up to summation order.
    #[default]
    F32,
    /// Inputs and weights rounded to bf16, products summed in f32, on AMX tiles (the dense
    /// layers with 16 or more output channels; the rest stays f32). Needs an AMX CPU.
    Bf16,
}

impl Precision {
    /// The fastest precision this host runs: bf16 where AMX is available, else f32.
    pub fn fastest() -> Self {
        if amx::available() {
            Self::Bf16
        } else {
            Self::F32
        }
    }

    /// Checks that this host runs the precision.
    pub fn check_supported(self) -> Result<Self, PrecisionError> {
        match self {
            Self::Bf16 if !amx::available() => Err(PrecisionError::NoAmx),
            p => Ok(p),
        }
    }

    /// Lower-case name (`f32`, `bf16`).
    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
        }
    }
}

/// The precision as a user picks it (`--precision`, `TRIGRASP_PRECISION`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PrecisionChoice {
    /// [`Precision::fastest`]: bf16 on AMX hosts, f32 elsewhere.
    Auto,
    /// Always f32.
    #[default]
    F32,
    /// bf16 (an error without AMX).
    Bf16,
}

impl PrecisionChoice {
    /// The precision this choice means on this host.
    pub fn resolve(self) -> Result<Precision, PrecisionError> {
        match self {
            Self::Auto => Ok(Precision::fastest()),
            Self::F32 => Ok(Precision::F32),
            Self::Bf16 => Precision::Bf16.check_supported(),
        }
    }
}

impl std::str::FromStr for PrecisionChoice {
    type Err = PrecisionError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "f32" | "fp32" => Ok(Self::F32),
            "bf16" => Ok(Self::Bf16),
            other => Err(PrecisionError::Unknown(other.to_string())),
        }
    }
}

/// Why a precision cannot be used.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum PrecisionError {
    /// bf16 asked for on a CPU (or kernel) without AMX.
    #[error("bf16 precision needs a CPU with AMX (amx-tile, amx-bf16) and a kernel that grants it; use f32 here")]
    NoAmx,
    /// Not a precision name.
    #[error("unknown precision {0:?}: use auto, f32 or bf16")]
    Unknown(String),
}

/// Threads and arithmetic of the native kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NativeOptions {
    /// Worker threads for GEMM and depthwise convolution.
    pub threads: usize,
    /// The convolutions' arithmetic.
    pub precision: Precision,
}

impl Default for NativeOptions {
    /// One thread per available core, f32.
    fn default() -> Self {
        Self {
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            precision: Precision::F32,
        }
    }
}
