//! The matrix products under the planar kernels: f32 through the `gemm` crate (`sgemm.rs`; [`gemm_into`],
//! [`gemm_accumulate`]), bf16 on AMX tiles for one pixel chunk ([`chunk_bf16`]), and either,
//! finished, for one block ([`finished_product`], the fused blocks' 1x1 layers). [`DstBlock`]
//! lets parallel tasks write disjoint column blocks of one output matrix.

use crate::backend::native::kernels::amx::{self, PackedA};
use crate::backend::native::kernels::epilogue::Finish;
use crate::backend::native::kernels::sgemm::{sgemm, Parallelism};
use crate::backend::native::runtime::scratch::ThreadScratch;
use crate::backend::native::runtime::team;
use crate::ops::conv2d::Conv2dWeights;

/// Where a GEMM writes: element (i, j) at `ptr + i * row_stride + j`. Raw, so that threads can
/// write disjoint column blocks of one output matrix.
#[derive(Clone, Copy)]
pub(crate) struct DstBlock {
    pub(crate) ptr: *mut f32,
    pub(crate) row_stride: usize,
}

// SAFETY: a DstBlock is only used to write the block its creator reserved for one task.
unsafe impl Send for DstBlock {}
// SAFETY: as for Send: tasks sharing one only write their own disjoint blocks through it.
unsafe impl Sync for DstBlock {}

impl DstBlock {
    /// The block starting `columns` further right.
    ///
    /// # Safety
    /// The result must stay inside the allocation `ptr` points into.
    pub(crate) unsafe fn shifted(self, columns: usize) -> Self {
        // SAFETY: the caller's (the shifted pointer stays inside the allocation).
        Self { ptr: unsafe { self.ptr.add(columns) }, row_stride: self.row_stride }
    }
}

/// Columns of the pieces a product is split into on the team: whole register blocks.
const TEAM_COLUMNS: usize = 64;

/// `dst (m x n) += lhs (m x k) * rhs (k x n)`; `lhs` element (i, j) at
/// `i * lhs_strides.0 + j * lhs_strides.1`, `rhs` row-major with `rhs_row_stride`.
///
/// # Safety
/// `dst` must be valid for writes of its `m x n` block, and no other thread may touch that
/// block meanwhile.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm_into(
    m: usize,
    n: usize,
    k: usize,
    dst: DstBlock,
    lhs: &[f32],
    lhs_strides: (usize, usize),
    rhs: &[f32],
    rhs_row_stride: usize,
    threads: usize,
) {
    assert!(
        lhs.len() > (m - 1) * lhs_strides.0 + (k - 1) * lhs_strides.1
            && rhs.len() >= (k - 1) * rhs_row_stride + n
    );
    let parallel = threads > 1 && m * n * k > 1 << 16;
    // Columns `first..first + columns` of the product, accumulated into the block's.
    let columns_of = |first: usize, columns: usize, parallelism: Parallelism| {
        // SAFETY: lhs and rhs cover their strided extents (asserted), the columns lie inside the
        // caller's block, and each caller below hands a column range to one product only.
        unsafe {
            let part = dst.shifted(first);
            sgemm(
                m,
                columns,
                k,
                part.ptr,
                1,
                part.row_stride as isize,
                true,
                lhs.as_ptr(),
                lhs_strides.1 as isize,
                lhs_strides.0 as isize,
                rhs.as_ptr().add(first),
                1,
                rhs_row_stride as isize,
                1.0f32,
                1.0f32,
                parallelism,
            )
        }
    };
    match team::size_here().filter(|_| parallel) {
        Some(team) => {
            // On the team: two pieces of whole column blocks per thread, each one product
            // (each index runs once, so the pieces are disjoint).
            let per = n.div_ceil(2 * team).div_ceil(TEAM_COLUMNS) * TEAM_COLUMNS;
            team::for_each_index(n.div_ceil(per), |piece| {
                let first = piece * per;
                columns_of(first, per.min(n - first), Parallelism::None)
            });
        }
        None if parallel => columns_of(0, n, Parallelism::Rayon(threads)),
        None => columns_of(0, n, Parallelism::None),
    }
}

/// [`gemm_into`] on a slice holding the whole `m x n` block (row stride `dst_row_stride`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_accumulate(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    dst_row_stride: usize,
    lhs: &[f32],
    lhs_strides: (usize, usize),
    rhs: &[f32],
    rhs_row_stride: usize,
    threads: usize,
) {
    assert!(dst.len() >= (m - 1) * dst_row_stride + n);
    // SAFETY: the exclusive borrow covers the block.
    unsafe {
        gemm_into(
            m,
            n,
            k,
            DstBlock { ptr: dst.as_mut_ptr(), row_stride: dst_row_stride },
            lhs,
            lhs_strides,
            rhs,
            rhs_row_stride,
            threads,
        )
    }
}

/// `dst = a * B`, finished, on AMX tiles for one pixel chunk (pixels `first..first + n` of
/// output channels `first_out..`), B's row `kk` being `row(kk)[..n]`: packs B into this thread's
/// pairs buffer first.
///
/// # Safety
/// As [`gemm_into`] for `dst`; AMX must be available.
pub(crate) unsafe fn chunk_bf16<'a>(
    a: &PackedA,
    (first_out, first, n): (usize, usize, usize),
    row: impl Fn(usize) -> &'a [f32],
    dst: DstBlock,
    finish: &Finish,
) {
    ThreadScratch::with(|scratch| {
        let mut pairs = scratch.chunk_pairs.borrow_mut();
        let stride = amx::pair_columns(n);
        let len = a.pair_rows() * stride;
        if pairs.len() < len {
            pairs.resize(len, 0);
        }
        amx::pack_pairs(a.k(), n, stride, row, &mut pairs[..len]);
        // SAFETY: the pairs cover A's k in whole tiles and `stride` columns; dst as promised.
        unsafe {
            amx::gemm_bf16(
                a.m(),
                n,
                std::slice::from_ref(a),
                pairs.as_ptr(),
                &[0],
                stride,
                dst.ptr,
                dst.row_stride,
            )
        }
        // Finished row by row while the chunk is in cache (whole rows vectorise better than blocks).
        for i in 0..a.m() {
            // SAFETY: row i of the chunk's block, inside dst (the caller's promise).
            let row = unsafe { std::slice::from_raw_parts_mut(dst.ptr.add(i * dst.row_stride), n) };
            finish.apply(first_out + i, first, row);
        }
    })
}

/// `dst (m x n) = finish(weights * B)` on the calling thread, B row `kk` at `rhs[kk * rhs_stride..][..n]`,
/// in bf16 when `packed` is given (else f32 through the `gemm` crate): output channels
/// `first_out..`, pixels `first..` for the finishing step.
///
/// # Safety
/// As [`gemm_into`] for `dst`; with `packed`, AMX must be available.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn finished_product(
    weights: &Conv2dWeights,
    packed: Option<&PackedA>,
    (m, k, n): (usize, usize, usize),
    rhs: &[f32],
    rhs_stride: usize,
    dst: DstBlock,
    finish: &Finish,
    (first_out, first): (usize, usize),
) {
    let row = |kk: usize| &rhs[kk * rhs_stride..][..n];
    match packed {
        // SAFETY: the caller's.
        Some(a) => unsafe { chunk_bf16(a, (first_out, first, n), row, dst, finish) },
        None => {
            for i in 0..m {
                // SAFETY: row i of dst's block.
                let out =
                    unsafe { std::slice::from_raw_parts_mut(dst.ptr.add(i * dst.row_stride), n) };
                out.fill(0.0);
            }
            let lhs = &weights.weight[first_out * k..(first_out + m) * k];
            // SAFETY: the caller's.
            unsafe { gemm_into(m, n, k, dst, lhs, (k, 1), rhs, rhs_stride, 1) };
            for i in 0..m {
                // SAFETY: row i of dst's block; the GEMM is done with it.
                let out =
                    unsafe { std::slice::from_raw_parts_mut(dst.ptr.add(i * dst.row_stride), n) };
                finish.apply(first_out + i, first, out);
            }
        }
    }
}
