//! Channels-last dense stride-1 layers whose taps often read zero padding (the ASPP's atrous
//! 3x3 on small maps): each output pixel multiplied by the kernel taps that read inside the
//! input only.
//!
//! At rates 3, 6 and 9 on a 20x20 map (the shipped model's ASPP), 19%, 36% and 51% of the
//! gathered kernel's products (`gathered.rs`) multiply the zeros of taps outside the input (at
//! rates 6, 12 and 18, 36%, 64% and 84%). Along one axis, the taps that
//! read inside the input at an output coordinate are a contiguous range that changes at two
//! coordinates per tap at most, so the output map splits into a few rectangles, regions, inside
//! each of which every pixel has the same taps (at rate 18 on 20x20: rows and columns 0..2,
//! 2..18 and 18..20, nine regions of four, two or one taps). Each region, in chunks of whole
//! 32-row blocks, is one task: its pixels' inputs gathered tap after tap (plain copies of the
//! input's channel runs), then one AMX product summing exactly those taps in the tiles, each
//! term multiplied by its kernel tap's rows of W (packed tap-major, as for the gathered kernel),
//! and its pixels finished into the output (the tasks' pixels partition it, so each task writes
//! its own; a separate finishing pass over a shared sums buffer measured no faster). The
//! products are the gathered kernel's less the zero ones, summed in the same order. A region's rows are multiplied in whole 16-row tiles, so
//! small regions give back part of the saving: at rates 3, 6 and 9 on 20x20 the tiles'
//! products drop by 9%, 31% and 32% (at 18, by 79%).

use super::kind::MAX_AXIS_TAPS;
use super::layer::Layer;
use super::pointwise::finish_pixel;
use super::{ChannelsLast, TASK_PIXELS};
use crate::backend::native::for_each_index;
use crate::backend::native::kernels::amx::{self, ActivationRows, RowTap, WeightBlocks};
use crate::backend::native::kernels::operands::{DstBlock, GemmShape};
use crate::backend::native::runtime::scratch::ThreadScratch;
use crate::ops::conv2d::tap_axis_range as axis_range;
use crate::ops::conv2d::Conv2dSpec;

/// Intervals one axis splits into at most: two bounds per tap, and the map's ends.
const MAX_INTERVALS: usize = 2 * MAX_AXIS_TAPS + 1;
/// Rows of one AMX product block: a task's chunk of pixels is a whole number of them.
const BLOCK_ROWS: usize = 32;

/// Output coordinates `start..end` along one axis, at each of which the kernel taps
/// `first_tap..end_tap` along that axis, and only they, read inside the input.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Interval {
    start: usize,
    end: usize,
    first_tap: usize,
    end_tap: usize,
}

/// One axis's output coordinates `0..out`, split into intervals of the same taps, in order.
#[derive(Clone, Copy, Debug)]
struct Axis {
    intervals: [Interval; MAX_INTERVALS],
    len: usize,
}

impl Axis {
    /// The intervals of `out` output coordinates of a stride-1 kernel of `taps` taps
    /// (`MAX_AXIS_TAPS` at most), `dilation` apart, over `input` coordinates padded by
    /// `padding` on each side.
    fn new(out: usize, input: usize, taps: usize, dilation: usize, padding: usize) -> Self {
        assert!(taps <= MAX_AXIS_TAPS, "{taps} taps along an axis, {MAX_AXIS_TAPS} at most");
        let reach = |tap| axis_range(out, input, tap, dilation, padding);
        // Where a tap starts or stops reading inside the input, and the ends of the map.
        let mut bounds = [0; 2 * MAX_AXIS_TAPS + 2];
        for tap in 0..taps {
            (bounds[2 * tap], bounds[2 * tap + 1]) = reach(tap);
        }
        bounds[2 * taps + 1] = out;
        let bounds = &mut bounds[..2 * taps + 2];
        bounds.sort_unstable();
        let mut axis = Self { intervals: [Interval::default(); MAX_INTERVALS], len: 0 };
        for pair in bounds.windows(2).filter(|pair| pair[0] < pair[1]) {
            // Each tap reads inside for one range of coordinates whose ends are bounds, so the
            // taps read at `start` read throughout `start..end`; they are contiguous (tap
            // `t` reads coordinate `start + t * dilation - padding`, inside for a range of t).
            let reads = |tap| (reach(tap).0..reach(tap).1).contains(&pair[0]);
            let first_tap = (0..taps).find(|&t| reads(t)).unwrap_or(taps);
            let end_tap = (first_tap..taps).find(|&t| !reads(t)).unwrap_or(taps);
            axis.intervals[axis.len] =
                Interval { start: pair[0], end: pair[1], first_tap, end_tap };
            axis.len += 1;
        }
        axis
    }
}

/// The rectangle of one y interval and one x interval: its pixels row-major, each with the
/// kernel taps `(ky, kx)` of the intervals' ranges.
#[derive(Clone, Copy, Debug)]
struct Region {
    y: Interval,
    x: Interval,
}

impl Region {
    fn width(&self) -> usize {
        self.x.end - self.x.start
    }

    fn pixels(&self) -> usize {
        (self.y.end - self.y.start) * self.width()
    }

    /// The kernel taps `(ky, kx)` every pixel of the region reads inside the input, in the
    /// kernel's (and W's) order.
    fn taps(&self) -> impl Iterator<Item = (usize, usize)> {
        let (y, x) = (self.y, self.x);
        (y.first_tap..y.end_tap)
            .flat_map(move |ky| (x.first_tap..x.end_tap).map(move |kx| (ky, kx)))
    }
}

/// A layer's output map split into regions (row-major over the y and x intervals), and its
/// tasks: each region's pixels in chunks of `chunk` (a multiple of 32), one task a chunk.
struct Regions {
    ys: Axis,
    xs: Axis,
    chunk: usize,
    /// Region `r`'s first task; entry `regions` is the number of tasks.
    first_task: [usize; MAX_INTERVALS * MAX_INTERVALS + 1],
}

impl Regions {
    /// The regions of a stride-1 layer `spec` (at most `MAX_AXIS_TAPS` taps along either axis)
    /// from an input of `input` (height, width) to an output of `out`.
    fn new(spec: &Conv2dSpec, input: (usize, usize), out: (usize, usize), chunk: usize) -> Self {
        debug_assert!(spec.stride == (1, 1) && chunk.is_multiple_of(BLOCK_ROWS) && chunk > 0);
        let ((kh, kw), (py, px), (dy, dx)) = (spec.kernel, spec.padding, spec.dilation);
        let ys = Axis::new(out.0, input.0, kh, dy, py);
        let xs = Axis::new(out.1, input.1, kw, dx, px);
        let mut regions =
            Self { ys, xs, chunk, first_task: [0; MAX_INTERVALS * MAX_INTERVALS + 1] };
        for r in 0..regions.count() {
            regions.first_task[r + 1] =
                regions.first_task[r] + regions.region(r).pixels().div_ceil(chunk);
        }
        regions
    }

    fn count(&self) -> usize {
        self.ys.len * self.xs.len
    }

    fn tasks(&self) -> usize {
        self.first_task[self.count()]
    }

    fn region(&self, r: usize) -> Region {
        Region { y: self.ys.intervals[r / self.xs.len], x: self.xs.intervals[r % self.xs.len] }
    }

    /// Task `task`'s region and the index of its chunk there.
    fn task(&self, task: usize) -> (Region, usize) {
        let r = self.first_task[..=self.count()].partition_point(|&first| first <= task) - 1;
        (self.region(r), task - self.first_task[r])
    }

    /// The output pixels (row-major indices) of task `task`, in the order of its rows.
    fn task_pixels(&self, task: usize, out_width: usize) -> impl Iterator<Item = usize> {
        let (region, chunk) = self.task(task);
        let first = chunk * self.chunk;
        (first..region.pixels().min(first + self.chunk)).map(move |i| {
            (region.y.start + i / region.width()) * out_width + region.x.start + i % region.width()
        })
    }
}

/// An output image's pixels, shared by the tasks of one layer, each of which writes the pixels
/// of its own chunk of a region only ([`Regions::task_pixels`]).
struct OutputPixels {
    base: *mut u16,
    pixels: usize,
    stride: usize,
}

// SAFETY: the tasks sharing it write disjoint pixels (the regions' chunks partition the output
// map, as the tests check), and it lives only while `valid_regions` borrows the image mutably.
unsafe impl Sync for OutputPixels {}

/// A checked layer of this kind on `image` into `out`, in tasks of region chunks (each its
/// products, then its pixels finished into `out`), two per thread at least.
pub(super) fn valid_regions(
    layer: &Layer,
    image: &ChannelsLast,
    out: &mut ChannelsLast,
    threads: usize,
) {
    let (height, width) = (out.height, out.width);
    let pixels = height * width;
    let chunk =
        pixels.div_ceil(2 * threads.max(1)).div_ceil(BLOCK_ROWS).clamp(1, TASK_PIXELS / BLOCK_ROWS)
            * BLOCK_ROWS;
    let regions = Regions::new(layer.spec, (image.height, image.width), (height, width), chunk);
    let stride = out.stride;
    let out = OutputPixels { base: out.values_to_write().as_mut_ptr(), pixels, stride };
    let (regions, out) = (&regions, &out);
    let task = |task: usize| {
        ThreadScratch::with(|thread| {
            let rows = &mut *thread.task_rows.borrow_mut();
            let sums = &mut *thread.task_sums.borrow_mut();
            // SAFETY: AMX checked by the caller; `image` is the layer's checked input, `regions`
            // were made for it and `out` is its output, whose pixels of this task no other
            // task writes.
            unsafe { region_task(layer, image, regions, task, rows, sums, out) }
        })
    };
    for_each_index(regions.tasks(), threads > 1, task);
}

/// Task `task` of a layer: its chunk of a region's pixels gathered tap after tap into `rows`
/// (each tap's rows rounded up to whole blocks), one product of the region's taps into `sums`,
/// then each pixel finished into `out`.
///
/// # Safety
/// AMX available; `image` the layer's checked input; `regions` made for the layer and image;
/// `out` the layer's output, the task's pixels of which no other thread touches meanwhile.
#[cfg_attr(
    target_arch = "x86_64",
    target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bf16,avx2,fma")
)]
unsafe fn region_task(
    layer: &Layer,
    image: &ChannelsLast,
    regions: &Regions,
    task: usize,
    rows: &mut Vec<u16>,
    sums: &mut Vec<f32>,
    out: &OutputPixels,
) {
    let (spec, w) = (layer.spec, layer.weights);
    let ((kh, kw), (py, px), (dy, dx)) = (spec.kernel, spec.padding, spec.dilation);
    let run = image.stride;
    // W holds every tap's rows, the input's stride each (tap-major, as `packing` lays it out).
    assert!(w.k == kh * kw * run && out.stride == layer.out_stride);
    let (region, chunk) = regions.task(task);
    let first = chunk * regions.chunk;
    let n = regions.chunk.min(region.pixels() - first);
    let tap_rows = n.div_ceil(BLOCK_ROWS) * BLOCK_ROWS;
    let len = region.taps().count() * tap_rows * run;
    if rows.len() < len {
        rows.resize(len, 0);
    }
    if sums.len() < tap_rows * w.stride {
        sums.resize(tap_rows * w.stride, 0.0);
    }
    let mut terms = [RowTap::default(); MAX_AXIS_TAPS * MAX_AXIS_TAPS];
    let mut count = 0;
    for (ky, kx) in region.taps() {
        let gathered = &mut rows[count * tap_rows * run..][..n * run];
        // Region pixel i is output pixel (region.y.start + i / width, region.x.start + i %
        // width); the tap reads inside the input there (region.taps), a run of whole pixels
        // along each of the region's rows.
        let mut i = first;
        while i < first + n {
            let (ry, rx) = (i / region.width(), i % region.width());
            let pixels = (region.width() - rx).min(first + n - i);
            let iy = region.y.start + ry + ky * dy - py;
            let ix = region.x.start + rx + kx * dx - px;
            gathered[(i - first) * run..][..pixels * run]
                .copy_from_slice(&image.data[(iy * image.width + ix) * run..][..pixels * run]);
            i += pixels;
        }
        terms[count] = RowTap { row_shift: count * tap_rows, weight_tap: ky * kw + kx };
        count += 1;
    }
    // SAFETY: AMX available (the caller's); every term's rows, n rounded up to a whole block,
    // lie in `rows` (the rows past n stale but readable); W holds kh x kw taps of `run` rows
    // (checked above); `sums` holds n rounded up to a whole block of rows.
    unsafe {
        amx::gemm_bf16_rows(
            GemmShape { m: n, n: w.stride, k: run },
            ActivationRows { ptr: rows.as_ptr(), row_stride: run },
            &terms[..count],
            WeightBlocks { ptr: w.pairs.as_ptr(), taps: kh * kw },
            DstBlock { ptr: sums.as_mut_ptr(), row_stride: w.stride },
        )
    };
    for (sums, pixel) in sums.chunks_exact(w.stride).zip(regions.task_pixels(task, layer.out_width))
    {
        assert!(pixel < out.pixels);
        // SAFETY: inside the image (checked); this task's pixel, which no other task writes
        // (the caller's), and no reference to the image lives meanwhile.
        let out =
            unsafe { std::slice::from_raw_parts_mut(out.base.add(pixel * out.stride), out.stride) };
        finish_pixel(layer, sums, pixel, out);
    }
}

#[cfg(test)]
mod tests {
    use super::super::conv::run_tasks;
    use super::super::{conv, ChannelsLastCall, ConvInput};
    use super::*;
    use crate::backend::native::channels_last::ChannelsLastKind;
    use crate::backend::native::channels_last::LayerWeights;
    use crate::backend::native::test_values::values;
    use crate::ops::conv2d::Conv2dWeights;
    use crate::ops::Activation;
    use crate::tensor::{Shape, Tensor};

    fn aspp(rate: usize) -> Conv2dSpec {
        Conv2dSpec::new(80, 70, 3).dilation(rate).padding(rate).activation(Activation::Relu)
    }

    /// Dilations and paddings apart along the axes (an output wider than the input).
    fn uneven() -> Conv2dSpec {
        Conv2dSpec { dilation: (3, 5), padding: (2, 7), ..Conv2dSpec::new(40, 64, 3) }
    }

    /// A 1x3 kernel whose padding leaves the first and last output columns no tap inside.
    fn row() -> Conv2dSpec {
        Conv2dSpec {
            kernel: (1, 3),
            dilation: (1, 4),
            padding: (0, 9),
            ..Conv2dSpec::new(40, 64, 3)
        }
    }

    #[test]
    fn regions_split_the_output_into_rectangles_of_the_same_taps() {
        let cases = [
            (aspp(6), (20, 20)),
            (aspp(12), (20, 20)),
            (aspp(18), (20, 20)),
            (aspp(18), (14, 14)),
            (aspp(2), (13, 20)),
            (uneven(), (13, 20)),
            (row(), (3, 10)),
            (Conv2dSpec::new(8, 8, 5).dilation(2).padding(3), (9, 7)),
            (Conv2dSpec::new(8, 8, 7).padding(3), (6, 11)),
            (Conv2dSpec::new(8, 8, 3), (6, 11)),
        ];
        for (spec, (h, w)) in cases {
            let os = spec.output_shape(Shape::new(1, spec.in_channels, h, w)).unwrap();
            let ((kh, kw), (py, px), (dy, dx)) = (spec.kernel, spec.padding, spec.dilation);
            let inside = |y: usize, x: usize, t: usize| {
                let iy = (y + (t / kw) * dy) as isize - py as isize;
                let ix = (x + (t % kw) * dx) as isize - px as isize;
                (0..h as isize).contains(&iy) && (0..w as isize).contains(&ix)
            };
            for chunk in [32, 64] {
                let regions = Regions::new(&spec, (h, w), (os.h, os.w), chunk);
                let what = format!("{spec:?} on {h}x{w}, chunks of {chunk}");
                let mut covered = vec![0; os.h * os.w];
                for r in 0..regions.count() {
                    let region = regions.region(r);
                    assert!(region.pixels() > 0, "{what}: region {r} is empty");
                    let taps: Vec<usize> = region.taps().map(|(ky, kx)| ky * kw + kx).collect();
                    for y in region.y.start..region.y.end {
                        for x in region.x.start..region.x.end {
                            covered[y * os.w + x] += 1;
                            let valid: Vec<usize> =
                                (0..kh * kw).filter(|&t| inside(y, x, t)).collect();
                            assert_eq!(taps, valid, "{what}: the taps of pixel ({y}, {x})");
                        }
                    }
                }
                assert!(covered.iter().all(|&c| c == 1), "{what}: not a partition: {covered:?}");
                // The tasks' pixels partition the map too (each task writes its own): each in
                // one task, at most `chunk` a task, none empty.
                let mut written = vec![0; os.h * os.w];
                for task in 0..regions.tasks() {
                    let (region, index) = regions.task(task);
                    let pixels: Vec<usize> = regions.task_pixels(task, os.w).collect();
                    assert!(!pixels.is_empty() && pixels.len() <= chunk, "{what}: task {task}");
                    for &p in &pixels {
                        let (y, x) = (p / os.w, p % os.w);
                        let inside = (region.y.start..region.y.end).contains(&y)
                            && (region.x.start..region.x.end).contains(&x);
                        assert!(inside, "{what}: task {task} (chunk {index}) writes ({y}, {x})");
                        written[p] += 1;
                    }
                }
                assert!(written.iter().all(|&c| c == 1), "{what}: tasks overlap: {written:?}");
            }
        }
        // Rate 18 on 20x20: rows 0..2 read the centre and lower taps, 2..18 the centre only,
        // 18..20 the upper and centre ones; nine regions, a task each.
        let regions = Regions::new(&aspp(18), (20, 20), (20, 20), 256);
        let ys = &regions.ys.intervals[..regions.ys.len];
        let bounds: Vec<_> = ys.iter().map(|i| (i.start, i.end, i.first_tap, i.end_tap)).collect();
        assert_eq!(bounds, [(0, 2, 1, 3), (2, 18, 1, 2), (18, 20, 0, 2)]);
        assert_eq!((regions.count(), regions.tasks()), (9, 9));
    }

    /// The layer against the gathered kernel (`ChannelsLastKind::Dense`, itself checked against
    /// the twin in `tests/native.rs`) on the same weights and inputs.
    #[test]
    fn valid_regions_equal_the_gathered_kernel() {
        if !amx::available() {
            let why = "no AMX on this CPU (the channels-last kernels need amx-bf16)";
            return crate::backend::HardwarePath::Amx
                .not_run("valid regions against the gathered kernel", why);
        }
        // (spec, input height and width, with a residual, output channel offset)
        let cases = [
            (aspp(2), (20, 20), false, 0),
            (aspp(6), (20, 20), true, 32),
            (aspp(12), (20, 20), false, 0),
            (aspp(18), (20, 20), true, 64),
            (aspp(6), (13, 20), true, 32),
            (uneven(), (13, 20), false, 32),
            (row(), (3, 10), true, 0),
        ];
        for (case, (spec, (h, w), with_residual, offset)) in cases.into_iter().enumerate() {
            let is = Shape::new(1, spec.in_channels, h, w);
            let os = spec.output_shape(is).unwrap();
            let kind = ChannelsLastKind::of(&spec, is, true);
            assert_eq!(kind, Some(ChannelsLastKind::ValidRegions), "case {case}: {spec:?}");
            let taps = spec.kernel.0 * spec.kernel.1;
            let weights = Conv2dWeights {
                weight: values(spec.out_channels * spec.in_channels * taps, 3 + case as u32),
                bias: values(spec.out_channels, 5),
            };
            let image = |shape: Shape, seed| {
                ChannelsLast::from_planar(
                    &Tensor::from_vec(shape, values(shape.len(), seed)).unwrap(),
                )
                .unwrap()
            };
            let input = image(is, 7);
            let residual = with_residual.then(|| image(os, 11));
            // The layer's channels at `offset` of a wider image, whose other channels it must
            // leave as they are.
            let start = image(Shape::new(1, offset + os.c, os.h, os.w), 13);
            let regions = LayerWeights::new(&spec, &weights, ChannelsLastKind::ValidRegions);
            let gathered = LayerWeights::new(&spec, &weights, ChannelsLastKind::Dense);
            for threads in [1, 2] {
                let mut want = start.clone();
                let layer = Layer {
                    spec: &spec,
                    weights: &gathered,
                    residual: residual.as_ref(),
                    out_width: os.w,
                    out_stride: want.stride,
                    offset,
                    bordered: None,
                };
                run_tasks(&layer, ConvInput::ChannelsLast(&input), &mut want, threads);
                let mut got = start.clone();
                let call = ChannelsLastCall {
                    input: ConvInput::ChannelsLast(&input),
                    spec: &spec,
                    weights: &regions,
                    residual: residual.as_ref(),
                    out: &mut got,
                    offset,
                };
                conv(call, threads).unwrap();
                let what = format!("case {case} ({spec:?} on {h}x{w}, {threads} threads)");
                // The gathered kernel's products less its zero ones, summed in the same order
                // (a zero product leaves an f32 sum as it is): equal bit for bit.
                let differ = got.data.iter().zip(&want.data).filter(|(a, b)| a != b).count();
                assert_eq!(differ, 0, "{what}: values unlike the gathered kernel's");
                let stride = got.stride;
                for (pixel, (got, start)) in
                    got.data.chunks_exact(stride).zip(start.data.chunks_exact(stride)).enumerate()
                {
                    assert_eq!(got[..offset], start[..offset], "{what}: pixel {pixel}'s channels");
                }
                assert!(got.data != start.data, "{what}: nothing written");
            }
        }
    }
}
