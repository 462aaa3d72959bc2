//! The matrix products under the planar kernels: f32 through the `gemm` crate (`sgemm.rs`; [`gemm_into`],
//! [`gemm_accumulate`]), bf16 on AMX tiles for one pixel chunk ([`chunk_bf16`]), and either,
//! finished, for one block ([`finished_product`], the fused blocks' 1x1 layers). Their operands
//! are `operands.rs`'s ([`DstBlock`] lets parallel tasks write disjoint column blocks of one
//! output matrix).

use crate::backend::native::kernels::amx::{self, PackedA, PairsB};
use crate::backend::native::kernels::epilogue::Finish;
use crate::backend::native::kernels::operands::{DstBlock, GemmShape, Matrix, MatrixMut};
use crate::backend::native::kernels::sgemm::{sgemm, Parallelism, SgemmUpdate, Strided};
use crate::backend::native::runtime::scratch::ThreadScratch;
use crate::backend::native::runtime::team;
use crate::ops::conv2d::Conv2dWeights;

/// Columns of the pieces a product is split into on the team: whole register blocks.
const TEAM_COLUMNS: usize = 64;

/// `dst (m x n) += lhs (m x k) * rhs (k x n)` for `shape`'s sizes; `rhs` row-major (column
/// stride 1).
///
/// # Safety
/// `dst` must be valid for writes of its `m x n` block, and no other thread may touch that
/// block meanwhile.
pub(crate) unsafe fn gemm_into(
    shape: GemmShape,
    dst: DstBlock,
    lhs: Matrix,
    rhs: Matrix,
    threads: usize,
) {
    let GemmShape { m, n, k } = shape;
    assert!(
        lhs.values.len() > (m - 1) * lhs.row_stride + (k - 1) * lhs.col_stride
            && rhs.col_stride == 1
            && rhs.values.len() >= (k - 1) * rhs.row_stride + n
    );
    let parallel = threads > 1 && m * n * k > 1 << 16;
    // Columns `first..first + columns` of the product, accumulated into the block's.
    let columns_of = |first: usize, columns: usize, parallelism: Parallelism| {
        // SAFETY: lhs.values and rhs.values cover their strided extents (asserted), the columns
        // lie inside the caller's block `dst`, and each caller below hands a column range to
        // one product only.
        unsafe {
            let part = dst.shifted(first);
            sgemm(
                GemmShape { m, n: columns, k },
                Strided::row_major(part.ptr, part.row_stride),
                Strided {
                    ptr: lhs.values.as_ptr(),
                    row_stride: lhs.row_stride as isize,
                    col_stride: lhs.col_stride as isize,
                },
                Strided::row_major(rhs.values.as_ptr().add(first), rhs.row_stride),
                SgemmUpdate::ADD,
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

/// [`gemm_into`] on a slice holding the whole `m x n` block of `dst`.
pub(crate) fn gemm_accumulate(
    shape: GemmShape,
    dst: MatrixMut,
    lhs: Matrix,
    rhs: Matrix,
    threads: usize,
) {
    let GemmShape { m, n, .. } = shape;
    assert!(dst.values.len() >= (m - 1) * dst.row_stride + n);
    let block = DstBlock { ptr: dst.values.as_mut_ptr(), row_stride: dst.row_stride };
    // SAFETY: the exclusive borrow of dst.values covers the block (asserted).
    unsafe { gemm_into(shape, block, lhs, rhs, threads) }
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
                PairsB { ptr: pairs.as_ptr(), offsets: &[0], row_stride: stride },
                dst,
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

/// `dst (m x n) = finish(weights * rhs)` on the calling thread for `shape`'s sizes, `rhs` row
/// major (row `kk` at `rhs.values[kk * rhs.row_stride..][..n]`), in bf16 when `packed` is given
/// (else f32 through the `gemm` crate): output channels `first_out..`, pixels `first..` for the
/// finishing step.
///
/// # Safety
/// As [`gemm_into`] for `dst`; with `packed`, AMX must be available.
pub(crate) unsafe fn finished_product(
    weights: &Conv2dWeights,
    packed: Option<&PackedA>,
    shape: GemmShape,
    rhs: Matrix,
    dst: DstBlock,
    finish: &Finish,
    (first_out, first): (usize, usize),
) {
    let GemmShape { m, n, k } = shape;
    debug_assert_eq!(rhs.col_stride, 1, "a row-major rhs");
    let row = |kk: usize| &rhs.values[kk * rhs.row_stride..][..n];
    match packed {
        // SAFETY: the caller's (dst, AMX).
        Some(a) => unsafe { chunk_bf16(a, (first_out, first, n), row, dst, finish) },
        None => {
            for i in 0..m {
                // SAFETY: row i of dst's block.
                let out =
                    unsafe { std::slice::from_raw_parts_mut(dst.ptr.add(i * dst.row_stride), n) };
                out.fill(0.0);
            }
            let lhs = Matrix::rows(&weights.weight[first_out * k..(first_out + m) * k], k);
            // SAFETY: the caller's (dst).
            unsafe { gemm_into(shape, dst, lhs, rhs, 1) };
            for i in 0..m {
                // SAFETY: row i of dst's block; the GEMM is done with it.
                let out =
                    unsafe { std::slice::from_raw_parts_mut(dst.ptr.add(i * dst.row_stride), n) };
                finish.apply(first_out + i, first, out);
            }
        }
    }
}
