//! The one door to the `gemm` crate's f32 product. The crate picks its AVX-512 kernels by CPUID
//! alone, so under `TRIGRASP_SIMD=narrow` ([`crate::backend::native::narrow_simd_forced`]) this calls its FMA
//! (AVX2) kernels directly instead: the narrow switch then runs every f32 product as an
//! AVX2-only CPU would, not only our own loops.

pub use gemm::Parallelism;

use super::operands::GemmShape;

/// Which kernels an f32 product runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SgemmKernels {
    /// The `gemm` crate's own choice (AVX-512 where the CPU has it).
    Native,
    /// The crate's FMA (AVX2, 8-lane) kernels, as on an AVX2-only CPU.
    Avx2,
}

impl SgemmKernels {
    /// The kernels this process uses: [`SgemmKernels::Avx2`] where `TRIGRASP_SIMD` narrows the
    /// kernel table to AVX2 (the crate would pick AVX-512 by CPUID alone), else
    /// [`SgemmKernels::Native`] (the crate's own choice).
    pub fn current() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            // The kernel table is read once per process; this is only a comparison on it.
            let table = super::isa::kernel_table();
            if table.row == super::isa::KernelRow::Avx2 && table.limit.is_some() {
                return SgemmKernels::Avx2;
            }
        }
        SgemmKernels::Native
    }

    /// A short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            SgemmKernels::Native => "native",
            SgemmKernels::Avx2 => "avx2 (fma)",
        }
    }
}

/// An f32 matrix operand of [`sgemm`]: element (i, j) at `ptr + i * row_stride + j *
/// col_stride` (strides in elements, non-negative); `P` is `*const f32` for the factors and
/// `*mut f32` for the destination.
#[derive(Clone, Copy, Debug)]
pub struct Strided<P> {
    /// Element (0, 0).
    pub ptr: P,
    /// Elements from one row to the next.
    pub row_stride: isize,
    /// Elements from one column to the next.
    pub col_stride: isize,
}

impl<P> Strided<P> {
    /// A row-major operand: its columns contiguous, rows `row_stride` apart.
    #[inline]
    pub fn row_major(ptr: P, row_stride: usize) -> Self {
        Self { ptr, row_stride: row_stride as isize, col_stride: 1 }
    }
}

/// How [`sgemm`] combines the product with its destination: `dst := alpha * dst + beta * lhs *
/// rhs` where `read_dst`, else `dst := beta * lhs * rhs` (`alpha` ignored, `dst` not read).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SgemmUpdate {
    /// Whether the destination's values are read (and scaled by `alpha`).
    pub read_dst: bool,
    /// The destination's factor (where `read_dst`).
    pub alpha: f32,
    /// The product's factor.
    pub beta: f32,
}

impl SgemmUpdate {
    /// `dst += lhs * rhs`.
    pub const ADD: Self = Self { read_dst: true, alpha: 1.0, beta: 1.0 };
    /// `dst = lhs * rhs`, the destination not read.
    pub const WRITE: Self = Self { read_dst: false, alpha: 0.0, beta: 1.0 };
}

/// `dst (m x n)` updated with `lhs (m x k) * rhs (k x n)` as `update` says (the arguments of
/// `gemm::gemm`, grouped), on the kernels of [`SgemmKernels::current`].
///
/// # Safety
/// As `gemm::gemm`: each operand's `ptr` valid for its strided extent (`lhs` m x k, `rhs`
/// k x n, `dst` m x n, every stride non-negative), `dst` not aliasing `lhs` or `rhs`, and no
/// other thread touching `dst`'s block meanwhile.
pub unsafe fn sgemm(
    shape: GemmShape,
    dst: Strided<*mut f32>,
    lhs: Strided<*const f32>,
    rhs: Strided<*const f32>,
    update: SgemmUpdate,
    parallelism: Parallelism,
) {
    debug_assert!([
        dst.col_stride,
        dst.row_stride,
        lhs.col_stride,
        lhs.row_stride,
        rhs.col_stride,
        rhs.row_stride
    ]
    .iter()
    .all(|&s| s >= 0));
    #[cfg(target_arch = "x86_64")]
    if SgemmKernels::current() == SgemmKernels::Avx2 {
        // SAFETY: the caller's (the operands' extents), and AVX2 + FMA were detected
        // (SgemmKernels::current).
        unsafe { avx2_sgemm(shape, dst, lhs, rhs, update, parallelism) };
        return;
    }
    let GemmShape { m, n, k } = shape;
    // SAFETY: the caller's (each operand's ptr valid for its strided extent, no aliasing).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.ptr,
            dst.col_stride,
            dst.row_stride,
            update.read_dst,
            lhs.ptr,
            lhs.col_stride,
            lhs.row_stride,
            rhs.ptr,
            rhs.col_stride,
            rhs.row_stride,
            update.alpha,
            update.beta,
            false,
            false,
            false,
            parallelism,
        )
    };
}

/// What `gemm::gemm` does for f32 once it has chosen the FMA kernels: the same transposition to a
/// column-oriented destination (the microkernels' preference), then the generic driver with the
/// FMA microkernels of `gemm-f32` (8 lanes, `gemm_common::simd::V3`).
///
/// # Safety
/// As [`sgemm`], and the CPU has AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
unsafe fn avx2_sgemm(
    shape: GemmShape,
    dst: Strided<*mut f32>,
    lhs: Strided<*const f32>,
    rhs: Strided<*const f32>,
    update: SgemmUpdate,
    parallelism: Parallelism,
) {
    use gemm_common::simd::{MixedSimd, V3};
    use gemm_f32::microkernel::fma::f32 as fma;
    /// f32 lanes of one AVX2 register: the `N` gemm-f32 instantiates its FMA driver with.
    const LANES: usize = 8;

    let GemmShape { m, n, k } = shape;
    let SgemmUpdate { read_dst, alpha, beta } = update;
    let (dst, dst_cs, dst_rs) = (dst.ptr, dst.col_stride, dst.row_stride);
    let (lhs, lhs_cs, lhs_rs) = (lhs.ptr, lhs.col_stride, lhs.row_stride);
    let (rhs, rhs_cs, rhs_rs) = (rhs.ptr, rhs.col_stride, rhs.row_stride);
    let (m, n, dst_cs, dst_rs, lhs, lhs_cs, lhs_rs, rhs, rhs_cs, rhs_rs) = if dst_cs < dst_rs {
        (n, m, dst_rs, dst_cs, rhs, rhs_rs, rhs_cs, lhs, lhs_rs, lhs_cs)
    } else {
        (m, n, dst_cs, dst_rs, lhs, lhs_cs, lhs_rs, rhs, rhs_cs, rhs_rs)
    };
    let Some(simd) = <V3 as MixedSimd<f32, f32, f32, f32>>::try_new() else {
        unreachable!("SgemmKernels::Avx2 is chosen only where AVX2 and FMA were detected");
    };
    // SAFETY: the caller's (valid extents, no aliasing, AVX2 + FMA present); the dispatch
    // tables are gemm-f32's own for these const parameters, as its gemm_def! pairs them.
    unsafe {
        gemm_common::gemm::gemm_basic_generic::<
            V3,
            f32,
            LANES,
            { fma::MR_DIV_N * LANES },
            { fma::NR },
            { fma::MR_DIV_N },
            { fma::H_M },
            { fma::H_N },
        >(
            simd,
            m,
            n,
            k,
            dst,
            dst_cs,
            dst_rs,
            read_dst,
            lhs,
            lhs_cs,
            lhs_rs,
            rhs,
            rhs_cs,
            rhs_rs,
            alpha,
            beta,
            false,
            false,
            false,
            |a, b, c| a * b + c,
            &fma::UKR,
            &fma::H_UKR,
            false,
            parallelism,
        )
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 path against a plain triple loop, on awkward sizes and both destination
    /// orientations (the narrow switch cannot be set per test, so this calls it directly).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_kernels_multiply_like_the_definition() {
        if !(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")) {
            eprintln!("no AVX2 + FMA on this CPU: the AVX2 sgemm path was NOT tested");
            return;
        }
        for &(m, n, k) in &[(1, 1, 1), (7, 13, 5), (64, 33, 70), (130, 9, 257)] {
            let lhs: Vec<f32> = (0..m * k).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.25).collect();
            let rhs: Vec<f32> = (0..k * n).map(|i| ((i * 5 % 13) as f32 - 6.0) * 0.5).collect();
            let start: Vec<f32> = (0..m * n).map(|i| (i % 3) as f32).collect();
            let mut want = start.clone();
            for i in 0..m {
                for j in 0..n {
                    let dot: f32 = (0..k).map(|p| lhs[i * k + p] * rhs[p * n + j]).sum();
                    want[i * n + j] += 2.0 * dot;
                }
            }
            for parallelism in [Parallelism::None, Parallelism::Rayon(2)] {
                let mut dst = start.clone();
                // SAFETY: row-major m x k, k x n, m x n buffers of exactly those sizes.
                unsafe {
                    avx2_sgemm(
                        GemmShape { m, n, k },
                        Strided::row_major(dst.as_mut_ptr(), n),
                        Strided::row_major(lhs.as_ptr(), k),
                        Strided::row_major(rhs.as_ptr(), n),
                        SgemmUpdate { read_dst: true, alpha: 1.0, beta: 2.0 },
                        parallelism,
                    )
                };
                for (got, want) in dst.iter().zip(&want) {
                    assert!(
                        (got - want).abs() <= 1e-3 * want.abs().max(1.0),
                        "{m}x{n}x{k}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_default_kernels_are_the_crates_own() {
        if !crate::backend::native::narrow_simd_forced() {
            assert_eq!(SgemmKernels::current(), SgemmKernels::Native);
        }
    }
}
