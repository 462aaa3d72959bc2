//! Channels-last dense stride-1 layers on wide maps, one AMX product per kernel tap: the
//! input copied once inside a zero border, so that a tap's rows are the output rows shifted
//! (no im2col), every tap summed in the tiles.

use super::conv::Layer;
use super::pointwise::finish_pixel;
use super::{ChannelsLast, SLACK_PIXELS, TASK_PIXELS};
use crate::backend::native::amx::{self, RowTap};
use crate::backend::native::for_each_chunk;
use crate::backend::native::scratch::ThreadScratch;
use crate::backend::native::team;
use crate::ops::conv2d::Conv2dSpec;

/// A per-tap layer's input with its zero border, as a grid: output pixel `(y, x)` is grid
/// position `y * width + x`, and tap `t` reads grid row `q + taps[t].row_shift` of `pixels`
/// (grid positions past the output width are computed and dropped).
struct Grid<'a> {
    pixels: &'a [u16],
    stride: usize,
    width: usize,
    taps: Vec<RowTap>,
}

impl<'a> Grid<'a> {
    /// Copies `image` into `buffer` inside a border of `spec.padding` zero pixels (plus zero
    /// slack for the last tile rows).
    fn new(spec: &Conv2dSpec, image: &ChannelsLast, buffer: &'a mut Vec<u16>) -> Self {
        let ((kh, kw), (py, px), (dy, dx)) = (spec.kernel, spec.padding, spec.dilation);
        let (stride, width) = (image.stride, image.width + 2 * px);
        let rows = image.height + 2 * py;
        let len = (rows * width + width + 2 * SLACK_PIXELS) * stride;
        buffer.resize(buffer.len().max(len), 0);
        let grid = &mut buffer[..len];
        let row_len = width * stride;
        grid[..py * row_len].fill(0);
        grid[(py + image.height) * row_len..].fill(0);
        let interior = image.width * stride;
        let rows = &mut grid[py * row_len..(py + image.height) * row_len];
        team::for_each_chunk_mut(rows, row_len, |(y, row)| {
            row[..px * stride].fill(0);
            row[px * stride..px * stride + interior]
                .copy_from_slice(&image.data[y * interior..(y + 1) * interior]);
            row[px * stride + interior..].fill(0);
        });
        let taps = (0..kh * kw)
            .map(|t| RowTap { row_shift: (t / kw) * dy * width + (t % kw) * dx, weight_tap: t })
            .collect();
        Self { pixels: grid, stride, width, taps }
    }
}

/// A checked per-tap layer on `image` into `out`: the image copied inside its zero border into
/// the calling thread's buffer, then the products in tasks of whole output rows.
pub(super) fn per_tap(layer: &Layer, image: &ChannelsLast, out: &mut ChannelsLast, threads: usize) {
    ThreadScratch::with(|scratch| {
        let mut bordered = scratch.bordered.borrow_mut();
        let grid = Grid::new(layer.spec, image, &mut bordered);
        grid_rows(layer, &grid, out, threads);
    })
}

/// A per-tap layer over `grid` into `out`, in tasks of whole output rows.
fn grid_rows(layer: &Layer, grid: &Grid, out: &mut ChannelsLast, threads: usize) {
    let (height, width) = (out.height, out.width);
    let rows_per_task =
        (TASK_PIXELS / grid.width).clamp(1, height.div_ceil(2 * threads.max(1)).max(1));
    let task = |(index, chunk): (usize, &mut [u16])| {
        ThreadScratch::with(|scratch| {
            let sums = &mut *scratch.task_sums.borrow_mut();
            // SAFETY: AMX checked by the caller; the grid covers every row a tap reads.
            unsafe { per_tap_task(layer, grid, index * rows_per_task, sums, chunk) }
        })
    };
    for_each_chunk(
        &mut out.data[..height * width * out.stride],
        rows_per_task * width * layer.out_stride,
        threads > 1,
        task,
    );
}

/// Output rows `first_row..` (as many as `out` holds) of a per-tap layer.
///
/// # Safety
/// AMX available; `grid` made for this layer.
#[cfg_attr(
    target_arch = "x86_64",
    target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bf16,avx2,fma")
)]
unsafe fn per_tap_task(
    layer: &Layer,
    grid: &Grid,
    first_row: usize,
    sums: &mut Vec<f32>,
    out: &mut [u16],
) {
    let w = layer.weights;
    let rows = out.len() / (layer.out_stride * layer.out_width);
    let m = rows * grid.width;
    let len = m.div_ceil(32) * 32 * w.stride;
    if sums.len() < len {
        sums.resize(len, 0.0);
    }
    let a = grid.pixels[first_row * grid.width * grid.stride..].as_ptr();
    // SAFETY: every tap's rows, rounded up to whole blocks, lie inside the grid (its slack).
    // The weights hold every tap's rows (k in all); each tap sums the input's stride.
    unsafe {
        amx::gemm_bf16_rows(
            m,
            w.k / grid.taps.len(),
            w.stride,
            a,
            grid.stride,
            &grid.taps,
            w.pairs.as_ptr(),
            grid.taps.len(),
            sums.as_mut_ptr(),
            w.stride,
        )
    };
    for (r, out_row) in out.chunks_exact_mut(layer.out_width * layer.out_stride).enumerate() {
        for (x, out) in out_row.chunks_exact_mut(layer.out_stride).enumerate() {
            let q = r * grid.width + x;
            finish_pixel(
                layer,
                &sums[q * w.stride..][..w.stride],
                (first_row + r) * layer.out_width + x,
                out,
            );
        }
    }
}
