//! Channels-last dense stride-1 layers on wide maps, one AMX product per kernel tap: the
//! input copied once inside a zero border, so that a tap's rows are the output rows shifted
//! (no im2col), every tap summed in the tiles.

use super::layer::Layer;
use super::pointwise::finish_pixel;
use super::{Bordered, ChannelsLast, SLACK_PIXELS, TASK_PIXELS};
use crate::backend::native::for_each_chunk;
use crate::backend::native::kernels::amx::{self, ActivationRows, RowTap, WeightBlocks};
use crate::backend::native::kernels::operands::{DstBlock, GemmShape};
use crate::backend::native::runtime::scratch::ThreadScratch;
use crate::backend::native::runtime::team;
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
    /// `image` inside a border of `spec.padding` zero pixels, for `spec`'s taps: the image's
    /// own bordered copy where it has one for this padding or none yet (then made and kept
    /// there for the next layer that reads the image with this padding), else a copy in
    /// `buffer`.
    fn of(spec: &Conv2dSpec, image: &'a ChannelsLast, buffer: &'a mut Vec<u16>) -> Self {
        let kept = image.bordered.get_or_init(|| {
            let mut pixels = image.take_spare();
            fill_bordered(spec.padding, image, &mut pixels);
            Bordered { padding: spec.padding, pixels }
        });
        let pixels: &'a [u16] = if kept.padding == spec.padding {
            &kept.pixels
        } else {
            fill_bordered(spec.padding, image, buffer)
        };
        let ((kh, kw), (py, px), (dy, dx)) = (spec.kernel, spec.padding, spec.dilation);
        let width = image.width + 2 * px;
        debug_assert!(pixels.len() >= (image.height + 2 * py) * width * image.stride);
        let taps = (0..kh * kw)
            .map(|t| RowTap { row_shift: (t / kw) * dy * width + (t % kw) * dx, weight_tap: t })
            .collect();
        Self { pixels, stride: image.stride, width, taps }
    }
}

/// Copies `image` into `buffer` inside a border of `(py, px)` zero pixels (plus zero slack for
/// the last tile rows); returns the copy.
fn fill_bordered<'b>(
    (py, px): (usize, usize),
    image: &ChannelsLast,
    buffer: &'b mut Vec<u16>,
) -> &'b [u16] {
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
    grid
}

/// A checked per-tap layer on `image` into `out`: the image inside its zero border (kept with
/// the image, see [`Grid::of`]), then the products in tasks of whole output rows.
pub(super) fn per_tap(layer: &Layer, image: &ChannelsLast, out: &mut ChannelsLast, threads: usize) {
    ThreadScratch::with(|scratch| {
        let mut bordered = scratch.bordered.borrow_mut();
        let grid = Grid::of(layer.spec, image, &mut bordered);
        grid_rows(layer, &grid, out, threads);
    })
}

/// A per-tap layer over `grid` into `out`, in tasks of whole output rows.
fn grid_rows(layer: &Layer, grid: &Grid, out: &mut ChannelsLast, threads: usize) {
    let (height, width, out_stride) = (out.height, out.width, out.stride);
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
        &mut out.values_to_write()[..height * width * out_stride],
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
            GemmShape { m, n: w.stride, k: w.k / grid.taps.len() },
            ActivationRows { ptr: a, row_stride: grid.stride },
            &grid.taps,
            WeightBlocks { ptr: w.pairs.as_ptr(), taps: grid.taps.len() },
            DstBlock { ptr: sums.as_mut_ptr(), row_stride: w.stride },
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

#[cfg(test)]
mod tests {
    use super::super::{broadcast, conv, ChannelsLastCall, ConvInput};
    use super::*;
    use crate::backend::native::channels_last::ChannelsLastKind;
    use crate::backend::native::channels_last::LayerWeights;
    use crate::backend::native::kernels::amx;
    use crate::backend::native::test_values::values;
    use crate::ops::conv2d::Conv2dWeights;
    use crate::tensor::{Shape, Tensor};

    /// The layer's output on `image`, as bits.
    fn run(spec: &Conv2dSpec, weights: &LayerWeights, image: &ChannelsLast) -> Vec<u16> {
        let shape = spec.output_shape(image.shape()).unwrap();
        let mut out = ChannelsLast::zeros(shape);
        let input = ConvInput::ChannelsLast(image);
        let call =
            ChannelsLastCall { input, spec, weights, residual: None, out: &mut out, offset: 0 };
        conv(call, 2).unwrap();
        out.data
    }

    /// A per-tap layer keeps its input's bordered copy for the next layer with that padding;
    /// a layer with another padding makes its own, and a write to the image drops the copy.
    #[test]
    fn a_kept_border_follows_its_image() {
        if !amx::available() {
            let why = "this CPU has no AMX, so no channels-last layers to run";
            return crate::backend::HardwarePath::Amx
                .not_run("a kept border follows its image", why);
        }
        let shape = Shape::new(1, 32, 40, 40);
        let planar = |seed| Tensor::from_vec(shape, values(shape.len(), seed)).unwrap();
        let layer = |spec: Conv2dSpec, seed| {
            let w = Conv2dWeights { weight: values(32 * 32 * 9, seed), bias: values(32, seed + 1) };
            assert_eq!(ChannelsLastKind::of(&spec, shape, true), Some(ChannelsLastKind::PerTap));
            let packed = LayerWeights::new(&spec, &w, ChannelsLastKind::PerTap);
            (spec, packed)
        };
        let (near, near_w) = layer(Conv2dSpec::new(32, 32, 3).padding(1), 7);
        let (wide, wide_w) = layer(Conv2dSpec::new(32, 32, 3).padding(2).dilation(2), 9);
        let mut image = ChannelsLast::from_planar(&planar(1)).unwrap();
        let fresh = || ChannelsLast::from_planar(&planar(1)).unwrap();
        let first = run(&near, &near_w, &image);
        assert!(image.bordered.get().is_some_and(|b| b.padding == (1, 1)), "the copy is kept");
        assert_eq!(run(&near, &near_w, &image), first, "the kept copy gives the same output");
        assert_eq!(run(&wide, &wide_w, &image), run(&wide, &wide_w, &fresh()));
        // A broadcast over the image's channels rewrites every pixel: the copy must go with it.
        let pixel = Tensor::from_vec(Shape::new(1, 32, 1, 1), values(32, 5)).unwrap();
        broadcast(&pixel, &mut image, 0).unwrap();
        assert!(image.bordered.get().is_none(), "a write drops the copy");
        assert!(!image.take_spare().is_empty(), "and keeps its allocation for the next one");
        let mut rewritten = fresh();
        broadcast(&pixel, &mut rewritten, 0).unwrap();
        let after = run(&near, &near_w, &image);
        assert_ne!(after, first);
        assert_eq!(after, run(&near, &near_w, &rewritten));
    }
}
