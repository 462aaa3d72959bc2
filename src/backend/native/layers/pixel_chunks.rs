//! 1x1 and im2col planar convolutions as GEMMs over chunks of output pixels, in f32 through
//! the `gemm` crate (accumulating) or on AMX tiles (finished): the chunks run in parallel, each
//! with single-threaded products writing its own columns. Which layers run so:
//! [`crate::backend::native::ConvStrategy::of`].

use crate::backend::native::kernels::amx::PackedA;
use crate::backend::native::kernels::epilogue::Finish;
use crate::backend::native::kernels::gemm::{chunk_bf16, gemm_into};
use crate::backend::native::kernels::group::GroupInput;
use crate::backend::native::kernels::im2col::im2col;
use crate::backend::native::kernels::operands::{DstBlock, GemmShape, Matrix};
use crate::backend::native::runtime::scratch::ConvScratch;
use crate::backend::native::runtime::tasks::balanced_tasks;
use crate::backend::native::{for_each_chunk, for_each_index};

/// Output pixels per GEMM: the `gemm` crate runs a 64 x 6400 x 2736 product (a GNAC head at
/// 320x320) at 52 GFLOP/s here but 120 GFLOP/s in pieces of 400-800 columns, and the im2col piece of a
/// chunk stays in cache.
const PIXEL_CHUNK: usize = 256;

/// Pixels a balanced 1x1 chunk's size is a multiple of (but the last): one AVX-512 register.
const PIXEL_STEP: usize = 16;

/// One group's weights for [`pixel_chunks`]: the f32 rows, and in bf16 the same packed for
/// the AMX tiles, which the chunks then multiply instead.
#[derive(Clone, Copy)]
pub(crate) struct GroupWeights<'a> {
    /// The group's `opg x k` weights, row-major (`k = ipg x kh x kw`).
    pub(crate) rows: &'a [f32],
    /// The layer's whole packed weights (bf16), or `None` for f32 products.
    pub(crate) packed: Option<&'a PackedA>,
}

/// The group of `group` into `group_dst` (the group's `opg` output planes), chunk by chunk: a
/// 1x1 layer (`pointwise`) reads its input planes in place, any other goes through the im2col
/// columns in `scratch`. With `weights.packed` the chunks multiply on AMX tiles and write
/// finished values; without, the f32 GEMMs of `weights.rows` add onto `group_dst`
/// ([`Finish::seed`]) and `finish` is not applied.
pub(crate) fn pixel_chunks(
    group: GroupInput,
    weights: GroupWeights,
    pointwise: bool,
    group_dst: &mut [f32],
    finish: &Finish,
    scratch: &mut ConvScratch,
    threads: usize,
) {
    let GroupInput { image, is, os, spec, first_channel } = group;
    let GroupWeights { rows: lhs, packed: whole } = weights;
    let plane = os.h * os.w;
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    let first_out = first_channel / ipg * opg;
    let k = ipg * spec.kernel.0 * spec.kernel.1;
    // Pixel chunks run in parallel, each with single-threaded GEMMs writing its own
    // columns (a chunk's GEMM is too small to share); one chunk uses all threads. The 1x1
    // layers' chunks are balanced across the threads (a 20x20 map as 208 + 192, not 256 +
    // 144); the im2col chunks keep the fixed size their column buffers are cut in.
    let tasks = if pointwise {
        balanced_tasks(plane, threads, PIXEL_CHUNK, PIXEL_STEP)
    } else {
        (0..plane.div_ceil(PIXEL_CHUNK))
            .map(|i| (i * PIXEL_CHUNK, PIXEL_CHUNK.min(plane - i * PIXEL_CHUNK)))
            .collect()
    };
    let chunks = tasks.len();
    let inner_threads = if chunks > 1 { 1 } else { threads };
    let block = DstBlock { ptr: group_dst.as_mut_ptr(), row_stride: plane };
    let run = |index: usize, columns: Option<&mut [f32]>| {
        let (first, n) = tasks[index];
        let pixels = first..first + n;
        let (start, n) = (pixels.start, pixels.len());
        // SAFETY: chunk `index` writes only columns `pixels` of the group's
        // opg x plane output, which it borrows exclusively (`group_dst`).
        let dst = unsafe { block.shifted(start) };
        match (columns, whole) {
            // SAFETY: AMX checked by the strategy (`runs_in_bf16`); dst as above.
            (None, Some(a)) => unsafe {
                chunk_bf16(
                    a,
                    (first_out, start, n),
                    |kk| &image[(first_channel + kk) * plane + start..][..n],
                    dst,
                    finish,
                )
            },
            (None, None) => {
                let rhs = &image[first_channel * plane + start..(first_channel + ipg) * plane];
                let (lhs, rhs) = (Matrix::rows(lhs, k), Matrix::rows(rhs, plane));
                // SAFETY: dst as above.
                unsafe { gemm_into(GemmShape { m: opg, n, k }, dst, lhs, rhs, inner_threads) }
            }
            (Some(columns), whole) => {
                im2col(image, is, os, spec, first_channel, pixels, columns);
                match whole {
                    // SAFETY: AMX checked by the strategy (`runs_in_bf16`); dst as above.
                    Some(a) => unsafe {
                        chunk_bf16(
                            a,
                            (first_out, start, n),
                            |kk| &columns[kk * n..][..n],
                            dst,
                            finish,
                        )
                    },
                    None => {
                        let (lhs, rhs) = (Matrix::rows(lhs, k), Matrix::rows(columns, n));
                        // SAFETY: dst as above.
                        unsafe {
                            gemm_into(GemmShape { m: opg, n, k }, dst, lhs, rhs, inner_threads)
                        }
                    }
                }
            }
        }
    };
    let parallel = threads > 1 && chunks > 1;
    if pointwise {
        for_each_index(chunks, parallel, |i| run(i, None));
    } else {
        scratch.columns.resize(scratch.columns.len().max(k * plane), 0.0);
        let columns = &mut scratch.columns[..k * plane];
        for_each_chunk(columns, k * PIXEL_CHUNK, parallel, |(i, c)| run(i, Some(c)));
    }
}
