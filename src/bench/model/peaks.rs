//! The machine's peaks the forward pass is measured against: one large sgemm through the `gemm`
//! crate ([`gemm_peak`]) and one bf16 product on AMX tiles ([`amx_gemm_peak`]).

use super::report::GemmPeak;
use crate::backend::native::{sgemm, GemmShape, SgemmKernels, SgemmUpdate, Strided};
use crate::bench::{filled, gflops, Spread};
use crate::tensor::Shape;

/// Times one `size x size x size` sgemm (`C = A B`, row-major, fixed fills) on `threads`
/// threads: one untimed call, then `runs` timed ones.
pub fn gemm_peak(size: usize, threads: usize, runs: usize) -> GemmPeak {
    let a = filled(Shape::new(1, 1, size, size)).into_vec();
    let b = filled(Shape::new(1, 1, size, size)).into_vec();
    let mut c = vec![0.0f32; size * size];
    let parallelism =
        if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    let mut product = || -> Result<(), std::convert::Infallible> {
        // SAFETY: a, b and c each hold size * size f32 in row-major order (each operand's
        // row_stride size, col_stride 1); c does not alias a or b; SgemmUpdate::WRITE does not
        // read dst, so c's contents are not read.
        unsafe {
            sgemm(
                GemmShape { m: size, n: size, k: size },
                Strided::row_major(c.as_mut_ptr(), size),
                Strided::row_major(a.as_ptr(), size),
                Strided::row_major(b.as_ptr(), size),
                SgemmUpdate::WRITE,
                parallelism,
            );
        }
        Ok(())
    };
    let _ = product();
    let Ok(spread) = Spread::measure(runs, product);
    let flops = 2 * (size as u64).pow(3);
    GemmPeak {
        size,
        threads,
        kernels: SgemmKernels::current().name(),
        spread,
        gflops: gflops(flops, spread.median_ms),
    }
}

/// Times one `size x size x size` bf16 product on AMX tiles (`amx::product_bf16`, the kernel of
/// the channels-last layers), its rows split across `threads` threads: the AMX peak as trigrasp's
/// own kernel reaches it. `None` without AMX or when `size` is not a positive multiple of 32.
pub fn amx_gemm_peak(size: usize, threads: usize, runs: usize) -> Option<GemmPeak> {
    use crate::backend::native::kernels::amx;
    use rayon::prelude::*;
    if !amx::available() || size == 0 || !size.is_multiple_of(32) {
        return None;
    }
    let fill = filled(Shape::new(1, 1, size, size)).into_vec();
    let a: Vec<u16> = fill.iter().copied().map(amx::to_bf16).collect();
    let w = amx::pack_weight_blocks(size, size, |r, c| fill[r * size + c]);
    let mut c = vec![0.0f32; size * size];
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build().ok()?;
    // Whole 32-row blocks per thread.
    let rows = size.div_ceil(32 * threads.max(1)) * 32;
    let mut product = || -> Result<(), ()> {
        pool.install(|| {
            c.par_chunks_mut(rows * size).zip(a.par_chunks(rows * size)).try_for_each(|(dst, a)| {
                amx::product_bf16(dst.len() / size, size, size, a, &w, dst).ok_or(())
            })
        })
    };
    product().ok()?;
    let spread = Spread::measure(runs, product).ok()?;
    let flops = 2 * (size as u64).pow(3);
    Some(GemmPeak {
        size,
        threads,
        kernels: "amx bf16 (trigrasp's tile kernel)",
        spread,
        gflops: gflops(flops, spread.median_ms),
    })
}
