//! The operands of the matrix products (`gemm.rs`, `sgemm.rs`, `amx/`): a product's sizes
//! ([`GemmShape`]), an f32 matrix read from a slice ([`Matrix`]), one written through a slice
//! ([`MatrixMut`]) or through a raw block that parallel tasks share ([`DstBlock`]).

/// The sizes of one product `dst (m x n) = lhs (m x k) * rhs (k x n)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GemmShape {
    /// Rows of the destination and of the left operand.
    pub m: usize,
    /// Columns of the destination and of the right operand.
    pub n: usize,
    /// The reduction: columns of the left operand, rows of the right one.
    pub k: usize,
}

/// An f32 matrix a product reads: element (i, j) at `values[i * row_stride + j * col_stride]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Matrix<'a> {
    /// The values, from element (0, 0) on.
    pub(crate) values: &'a [f32],
    /// Elements from one row to the next.
    pub(crate) row_stride: usize,
    /// Elements from one column to the next.
    pub(crate) col_stride: usize,
}

impl<'a> Matrix<'a> {
    /// A row-major matrix: row `i` at `values[i * row_stride..]`, its columns contiguous.
    #[inline]
    pub(crate) fn rows(values: &'a [f32], row_stride: usize) -> Self {
        Self { values, row_stride, col_stride: 1 }
    }
}

/// A row-major f32 matrix a product writes: element (i, j) at `values[i * row_stride + j]`.
#[derive(Debug)]
pub(crate) struct MatrixMut<'a> {
    /// The values, from element (0, 0) on.
    pub(crate) values: &'a mut [f32],
    /// Elements from one row to the next.
    pub(crate) row_stride: usize,
}

/// Where a GEMM writes: element (i, j) at `ptr + i * row_stride + j`. Raw, so that threads can
/// write disjoint column blocks of one output matrix.
#[derive(Clone, Copy)]
pub(crate) struct DstBlock {
    /// Element (0, 0).
    pub(crate) ptr: *mut f32,
    /// Elements from one row to the next.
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
