//! Convolution on the CPU: 1x1 stride-1 layers are one GEMM over the input planes; other dense
//! stride-1 layers are one GEMM per kernel tap over a zero-padded copy of the input (no im2col);
//! the rest (strided or grouped) go through im2col + GEMM per group; depthwise layers run directly.
//! Every GEMM covers at most [`PIXEL_CHUNK`] output pixels. With [`Precision::Bf16`] (AMX
//! hosts) the same three paths multiply bf16 tiles instead ([`super::amx`]), with the weights
//! packed once per layer ([`PackedConv`]).

use std::cell::RefCell;
use std::ops::Range;
use std::sync::OnceLock;

use rayon::prelude::*;

use super::amx::{self, PackedA};
use super::channels_last::{ChannelsLastKind, LayerWeights};
use super::{for_each_chunk, wide_simd, NativeOptions, Precision};
use crate::ops::conv2d::{check_call, Conv2dSpec, Conv2dWeights};
use crate::ops::{Activation, ChannelOffset, OpError};
use crate::tensor::{Shape, Tensor};

/// Reusable buffers (im2col columns, the padded input, a tap-sum tile): they grow to the
/// largest layer once, then allocate nothing.
#[derive(Default)]
pub struct ConvScratch {
    columns: Vec<f32>,
    padded: Vec<f32>,
    tile: Vec<f32>,
    /// The padded input as bf16 pairs (the bf16 per-tap path).
    pairs: Vec<u32>,
    /// Per-tap offsets into `pairs`.
    tap_offsets: Vec<usize>,
}

/// What each output value gets after its sum, where a kernel finishes values while they are in
/// cache: the bias, the residual (laid out as the output planes), the activation.
#[derive(Clone, Copy)]
pub(super) struct Finish<'a> {
    pub(super) bias: &'a [f32],
    pub(super) residual: Option<&'a [f32]>,
    pub(super) plane: usize,
    pub(super) activation: Activation,
}

impl Finish<'_> {
    /// Finishes the sums `values` of output channel `oc`, pixels `first..first + values.len()`.
    pub(super) fn apply(&self, oc: usize, first: usize, values: &mut [f32]) {
        finish_values(self, oc, first, values)
    }
}

wide_simd! {
    /// [`Finish::apply`].
    fn finish_values(finish: &Finish, oc: usize, first: usize, values: &mut [f32]) => finish_values_inline
}

#[inline(always)]
fn finish_values_inline(finish: &Finish, oc: usize, first: usize, values: &mut [f32]) {
    let bias = finish.bias[oc];
    match finish.residual {
        Some(r) => values
            .iter_mut()
            .zip(&r[oc * finish.plane + first..])
            .for_each(|(v, &r)| *v += bias + r),
        None => values.iter_mut().for_each(|v| *v += bias),
    }
    finish.activation.apply_slice(values);
}

/// A layer's weights in the tile layouts of the bf16 path, packed on first use: the whole
/// `out x (in * taps)` matrix (1x1 and im2col convolutions), one `out x in` matrix per tap
/// (the per-tap path), and the channels-last kernels' layout. Keep one per layer for as long
/// as its weights live.
#[derive(Default)]
pub struct PackedConv {
    whole: OnceLock<PackedA>,
    taps: OnceLock<Vec<PackedA>>,
    channels_last: OnceLock<LayerWeights>,
}

impl PackedConv {
    pub(super) fn whole(&self, weights: &Conv2dWeights, m: usize, k: usize) -> &PackedA {
        self.whole.get_or_init(|| PackedA::new(m, k, |i, kk| weights.weight[i * k + kk]))
    }

    /// The layer's weights for its channels-last kernel of `kind` ([`LayerWeights::new`]; a
    /// layer runs as one kind only).
    pub fn channels_last(
        &self,
        spec: &Conv2dSpec,
        weights: &Conv2dWeights,
        kind: ChannelsLastKind,
    ) -> &LayerWeights {
        self.channels_last.get_or_init(|| LayerWeights::new(spec, weights, kind))
    }

    fn taps(&self, weights: &Conv2dWeights, m: usize, ipg: usize, taps: usize) -> &[PackedA] {
        self.taps.get_or_init(|| {
            (0..taps)
                .map(|t| PackedA::new(m, ipg, |i, ic| weights.weight[(i * ipg + ic) * taps + t]))
                .collect()
        })
    }
}

thread_local! {
    /// Each worker's bf16 pairs of its pixel chunk.
    static CHUNK_PAIRS: RefCell<Vec<u32>> = const { RefCell::new(Vec::new()) };
}

/// Output pixels per GEMM: the `gemm` crate runs a 64 x 6400 x 2736 product (a GNAC head at
/// 320x320) at 52 GFLOP/s here but 120 GFLOP/s in pieces of 400-800 columns, and the im2col piece of a
/// chunk stays in cache.
const PIXEL_CHUNK: usize = 256;

/// Whether a layer's per-tap grid (as wide as the padded input) computes few columns past its
/// output width (`in_w`, `out_w`): stride 1 and at most 15% more.
pub(super) fn per_tap_wastes_little(spec: &Conv2dSpec, in_w: usize, out_w: usize) -> bool {
    spec.stride == (1, 1) && 20 * (in_w + 2 * spec.padding.1) <= 23 * out_w
}

/// Output pixels up to which a stride-1 layer always runs per tap.
const TINY_MAP: usize = 64;

/// Grid positions per chunk of the per-tap path (chunks run in parallel).
const TAP_CHUNK: usize = 512;

/// Where a GEMM writes: element (i, j) at `ptr + i * row_stride + j`. Raw, so that threads can
/// write disjoint column blocks of one output matrix.
#[derive(Clone, Copy)]
pub(super) struct DstBlock {
    pub(super) ptr: *mut f32,
    pub(super) row_stride: usize,
}

// SAFETY: a DstBlock is only used to write the block its creator reserved for one task.
unsafe impl Send for DstBlock {}
unsafe impl Sync for DstBlock {}

impl DstBlock {
    /// The block starting `columns` further right.
    ///
    /// # Safety
    /// The result must stay inside the allocation `ptr` points into.
    pub(super) unsafe fn shifted(self, columns: usize) -> Self {
        Self { ptr: unsafe { self.ptr.add(columns) }, row_stride: self.row_stride }
    }
}

/// `dst (m x n) += lhs (m x k) * rhs (k x n)`; `lhs` element (i, j) at
/// `i * lhs_strides.0 + j * lhs_strides.1`, `rhs` row-major with `rhs_row_stride`.
///
/// # Safety
/// `dst` must be valid for writes of its `m x n` block, and no other thread may touch that
/// block meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_into(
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
    let parallelism = if threads > 1 && m * n * k > 1 << 16 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: lhs and rhs cover their strided extents (asserted); dst is the caller's promise.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.ptr,
            1,
            dst.row_stride as isize,
            true,
            lhs.as_ptr(),
            lhs_strides.1 as isize,
            lhs_strides.0 as isize,
            rhs.as_ptr(),
            1,
            rhs_row_stride as isize,
            1.0f32,
            1.0f32,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// [`gemm_into`] on a slice holding the whole `m x n` block (row stride `dst_row_stride`).
#[allow(clippy::too_many_arguments)]
fn gemm_accumulate(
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

/// Writes the im2col matrix of one group for output pixels `pixels` (row-major over the output
/// plane): rows (ic, ky, kx), one column per pixel.
fn im2col(
    input: &[f32],
    is: Shape,
    os: Shape,
    spec: &Conv2dSpec,
    first_channel: usize,
    pixels: Range<usize>,
    columns: &mut [f32],
) {
    let (kh, kw) = spec.kernel;
    let (sy, sx) = spec.stride;
    let (py, px) = spec.padding;
    let (dy, dx) = spec.dilation;
    let width = pixels.len();
    let fill_row = |(row, col): (usize, &mut [f32])| {
        let (icg, tap) = (row / (kh * kw), row % (kh * kw));
        let (ky, kx) = (tap / kw, tap % kw);
        let plane = &input[(first_channel + icg) * is.h * is.w..][..is.h * is.w];
        let mut p = pixels.start;
        while p < pixels.end {
            // One output row's stretch of the range.
            let (oy, ox0) = (p / os.w, p % os.w);
            let ox1 = os.w.min(ox0 + (pixels.end - p));
            let dst = &mut col[p - pixels.start..p - pixels.start + (ox1 - ox0)];
            let iy = (oy * sy + ky * dy) as isize - py as isize;
            if iy < 0 || iy >= is.h as isize {
                dst.fill(0.0);
            } else {
                let src = &plane[iy as usize * is.w..][..is.w];
                // Output columns whose input column ox * sx + shift lies inside the row: lo..hi.
                let shift = (kx * dx) as isize - px as isize;
                let lo =
                    (if shift < 0 { ((-shift) as usize).div_ceil(sx) } else { 0 }).clamp(ox0, ox1);
                let hi = ((is.w as isize - shift + sx as isize - 1) / sx as isize)
                    .clamp(lo as isize, ox1 as isize) as usize;
                dst[..lo - ox0].fill(0.0);
                dst[hi - ox0..].fill(0.0);
                let inside = &mut dst[lo - ox0..hi - ox0];
                if !inside.is_empty() {
                    let first = (lo as isize * sx as isize + shift) as usize;
                    if sx == 1 {
                        inside.copy_from_slice(&src[first..first + inside.len()]);
                    } else {
                        inside
                            .iter_mut()
                            .zip(src[first..].iter().step_by(sx))
                            .for_each(|(d, &s)| *d = s);
                    }
                }
            }
            p += ox1 - ox0;
        }
    };
    // Small matrices (the heads' windows at the peaks) cost more to share out than to write.
    let parallel = columns.len() >= IM2COL_PARALLEL_VALUES;
    for_each_chunk(columns, width, parallel, fill_row);
}

/// The im2col matrices from this many values up are written in parallel.
const IM2COL_PARALLEL_VALUES: usize = 1 << 16;

/// A stride-1 convolution of one group as one GEMM per kernel tap, accumulating into `dst`
/// (`opg` planes). The input is copied once into a zero-padded buffer of width `wp`; output
/// pixel (oy, ox) is then position `q = oy * wp + ox` of a grid as wide as the padded input, and
/// tap (ky, kx) reads every input channel at `q + ky * dy * wp + kx * dx`: a plain strided matrix,
/// so no im2col is written. Grid positions past the output width are computed and dropped.
#[allow(clippy::too_many_arguments)]
fn per_tap(
    image: &[f32],
    is: Shape,
    os: Shape,
    spec: &Conv2dSpec,
    first_channel: usize,
    lhs: &[f32],
    dst: &mut [f32],
    scratch: &mut ConvScratch,
    threads: usize,
) {
    let (kh, kw) = spec.kernel;
    let (py, px) = spec.padding;
    let (dy, dx) = spec.dilation;
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    let (hp, wp) = (is.h + 2 * py, is.w + 2 * px);
    let padded_plane = hp * wp;
    // Slack past the last plane: the rightmost taps of the last grid row read up to there.
    let padded_len = ipg * padded_plane + (kw - 1) * dx;
    scratch.padded.clear();
    scratch.padded.resize(padded_len, 0.0);
    for (ic, plane) in scratch.padded[..ipg * padded_plane].chunks_mut(padded_plane).enumerate() {
        let src = &image[(first_channel + ic) * is.h * is.w..][..is.h * is.w];
        for (y, row) in src.chunks(is.w).enumerate() {
            plane[(y + py) * wp + px..][..is.w].copy_from_slice(row);
        }
    }
    let taps = kh * kw;
    let k_stride = ipg * taps;
    let grid = os.h * wp;
    // Chunks run in parallel, each with its own tile and single-threaded GEMMs: a 64 x 512 x 304
    // product is too small to share between threads (the crate's own threading costs more than
    // it saves there).
    if scratch.tile.len() < opg * grid {
        scratch.tile.resize(opg * grid, 0.0);
    }
    let padded = &scratch.padded;
    let tap_chunk = |(index, tile): (usize, &mut [f32])| {
        let start = index * TAP_CHUNK;
        let n = tile.len() / opg;
        tile.fill(0.0);
        for tap in 0..taps {
            let (ky, kx) = (tap / kw, tap % kw);
            let rhs = &padded[start + ky * dy * wp + kx * dx..];
            gemm_accumulate(
                opg,
                n,
                ipg,
                tile,
                n,
                &lhs[tap..],
                (k_stride, taps),
                rhs,
                padded_plane,
                1,
            );
        }
    };
    let tiles = &mut scratch.tile[..opg * grid];
    for_each_chunk(tiles, opg * TAP_CHUNK, threads > 1, tap_chunk);
    scatter_grid_tiles(tiles, opg, os, wp, dst, |_, _, sums, out| {
        out.iter_mut().zip(sums).for_each(|(d, s)| *d += s)
    });
}

/// Hands each run of the per-tap tiles (chunks of [`TAP_CHUNK`] grid positions, `opg` rows
/// each, grid rows `wp` wide) that lands inside the output to `emit(plane, first pixel, sums,
/// output run)`; grid positions past the output width are dropped.
fn scatter_grid_tiles(
    tiles: &[f32],
    opg: usize,
    os: Shape,
    wp: usize,
    dst: &mut [f32],
    mut emit: impl FnMut(usize, usize, &[f32], &mut [f32]),
) {
    let plane = os.h * os.w;
    for (index, tile) in tiles.chunks(opg * TAP_CHUNK).enumerate() {
        let start = index * TAP_CHUNK;
        let n = tile.len() / opg;
        for (o, sums) in tile.chunks(n).enumerate() {
            let out = &mut dst[o * plane..(o + 1) * plane];
            let mut q = start;
            while q < start + n {
                let (oy, ox) = (q / wp, q % wp);
                if ox >= os.w {
                    q = (oy + 1) * wp;
                    continue;
                }
                let run = (os.w - ox).min(start + n - q);
                let first = oy * os.w + ox;
                emit(o, first, &sums[q - start..][..run], &mut out[first..first + run]);
                q += run;
            }
        }
    }
}

/// [`per_tap`] on AMX tiles, writing finished values: the padded input is written once as bf16
/// pairs and every tap's product is summed in the tiles before they are stored.
#[allow(clippy::too_many_arguments)]
fn per_tap_bf16(
    image: &[f32],
    is: Shape,
    os: Shape,
    spec: &Conv2dSpec,
    first_channel: usize,
    taps: &[PackedA],
    dst: &mut [f32],
    finish: &Finish,
    scratch: &mut ConvScratch,
    threads: usize,
) {
    let (kh, kw) = spec.kernel;
    let (py, px) = spec.padding;
    let (dy, dx) = spec.dilation;
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    let first_out = first_channel / ipg * opg;
    let wp = is.w + 2 * px;
    let padded_plane = (is.h + 2 * py) * wp;
    // Slack: the rightmost taps of the last grid row and the last block's padding columns.
    let row_stride = padded_plane + (kw - 1) * dx + amx::BLOCK_N;
    let rows = amx::pair_rows(ipg);
    let ConvScratch { pairs, tap_offsets, tile, .. } = scratch;
    if pairs.len() < rows * row_stride {
        pairs.resize(rows * row_stride, 0);
    }
    let input_plane = |c: usize| &image[(first_channel + c) * is.h * is.w..][..is.h * is.w];
    let pair_row = |(p, out): (usize, &mut [u32])| {
        out.fill(0);
        if 2 * p >= ipg {
            return;
        }
        let (low, high) = (input_plane(2 * p), (2 * p + 1 < ipg).then(|| input_plane(2 * p + 1)));
        for y in 0..is.h {
            let row = (y * is.w)..(y + 1) * is.w;
            amx::pair_slices(
                &low[row.clone()],
                high.map(|h| &h[row]),
                &mut out[(y + py) * wp + px..][..is.w],
            );
        }
    };
    for_each_chunk(&mut pairs[..rows * row_stride], row_stride, threads > 1, pair_row);
    tap_offsets.clear();
    tap_offsets.extend((0..kh * kw).map(|t| (t / kw) * dy * wp + (t % kw) * dx));
    let grid = os.h * wp;
    if tile.len() < opg * grid {
        tile.resize(opg * grid, 0.0);
    }
    let (pairs, tap_offsets) = (&pairs[..], &tap_offsets[..]);
    let tap_chunk = |(index, tile): (usize, &mut [f32])| {
        let n = tile.len() / opg;
        // SAFETY: AMX is available (the caller's check); every tap's B lies inside `pairs`
        // (row_stride covers the largest offset plus a padded block); the tile is this task's.
        unsafe {
            amx::gemm_bf16(
                opg,
                n,
                taps,
                pairs[index * TAP_CHUNK..].as_ptr(),
                tap_offsets,
                row_stride,
                tile.as_mut_ptr(),
                n,
            )
        }
    };
    let tiles = &mut tile[..opg * grid];
    for_each_chunk(tiles, opg * TAP_CHUNK, threads > 1, tap_chunk);
    scatter_grid_tiles(tiles, opg, os, wp, dst, |o, first, sums, out| {
        out.copy_from_slice(sums);
        finish.apply(first_out + o, first, out);
    });
}

/// `dst = a * B`, finished, on AMX tiles for one pixel chunk (pixels `first..first + n` of
/// output channels `first_out..`), B's row `kk` being `row(kk)[..n]`: packs B into this thread's
/// pairs buffer first.
///
/// # Safety
/// As [`gemm_into`] for `dst`; AMX must be available.
unsafe fn chunk_bf16<'a>(
    a: &PackedA,
    (first_out, first, n): (usize, usize, usize),
    row: impl Fn(usize) -> &'a [f32],
    dst: DstBlock,
    finish: &Finish,
) {
    CHUNK_PAIRS.with(|cell| {
        let mut pairs = cell.borrow_mut();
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
pub(super) unsafe fn finished_product(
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
                let out =
                    unsafe { std::slice::from_raw_parts_mut(dst.ptr.add(i * dst.row_stride), n) };
                finish.apply(first_out + i, first, out);
            }
        }
    }
}

/// Output values per depthwise task: fewer channels per task leave rayon's overhead on top.
const DEPTHWISE_TASK: usize = 16384;

thread_local! {
    /// Each worker's zero-padded copy of the plane it convolves depthwise.
    static DEPTHWISE_PLANE: RefCell<(Vec<f32>, Option<PlaneLayout>)> = const { RefCell::new((Vec::new(), None)) };
}

/// Depthwise convolution of one image into `out` (channels x plane), finished. Each plane is first copied into a zero-padded buffer whose rows hold the columns
/// in `sx` phases (column `c` at `(c % sx) * phase_width + c / sx`), so every tap of every
/// stride is one contiguous run with no bounds checks.
fn depthwise(
    input: &[f32],
    is: Shape,
    os: Shape,
    spec: &Conv2dSpec,
    weights: &[f32],
    out: &mut [f32],
    finish: &Finish,
) {
    let (kh, kw) = spec.kernel;
    let sx = spec.stride.1;
    let (py, px) = spec.padding;
    let (hp, wp) = (is.h + 2 * py, is.w + 2 * px);
    let phase_width = wp.div_ceil(sx);
    let row_len = sx * phase_width;
    let plane = os.h * os.w;
    let per_task = (DEPTHWISE_TASK / plane).clamp(1, spec.out_channels);
    let layout = PlaneLayout { hp, row_len, phase_width, top: py, left: px, sx, rows: is.h };
    out.par_chunks_mut(plane * per_task).enumerate().for_each(|(task, block)| {
        with_padded_plane(layout, |padded| {
            for (index, dst) in block.chunks_mut(plane).enumerate() {
                let c = task * per_task + index;
                let src = &input[c * is.h * is.w..][..is.h * is.w];
                let w = &weights[c * kh * kw..][..kh * kw];
                depthwise_plane(src, is, os, spec, &layout, padded, w, dst);
                finish.apply(c, 0, dst);
            }
        })
    });
}

/// Runs `f` with this thread's padded plane buffer for `layout`: zero outside the rows and
/// columns a plane of the layout is copied into (only those are rewritten per plane, so the
/// border is zeroed only when the layout changes).
pub(super) fn with_padded_plane<R>(layout: PlaneLayout, f: impl FnOnce(&mut [f32]) -> R) -> R {
    DEPTHWISE_PLANE.with(|cell| {
        let (padded, last_layout) = &mut *cell.borrow_mut();
        if *last_layout != Some(layout) {
            padded.clear();
            padded.resize(layout.hp * layout.row_len, 0.0);
            *last_layout = Some(layout);
        }
        f(padded)
    })
}

/// How a depthwise plane sits in its padded buffer: `rows` input rows of the plane start at
/// padded row `top`, column `left`; `hp` padded rows of `row_len` (`sx` phases of `phase_width`).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) struct PlaneLayout {
    pub(super) hp: usize,
    pub(super) row_len: usize,
    pub(super) phase_width: usize,
    pub(super) top: usize,
    pub(super) left: usize,
    pub(super) sx: usize,
    pub(super) rows: usize,
}

wide_simd! {
    /// One depthwise plane: `src` copied into `padded`'s interior, then every tap summed into `dst`.
    pub(super) fn depthwise_plane(src: &[f32], is: Shape, os: Shape, spec: &Conv2dSpec, layout: &PlaneLayout, padded: &mut [f32], w: &[f32], dst: &mut [f32]) => depthwise_plane_inline
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn depthwise_plane_inline(
    src: &[f32],
    is: Shape,
    os: Shape,
    spec: &Conv2dSpec,
    layout: &PlaneLayout,
    padded: &mut [f32],
    w: &[f32],
    dst: &mut [f32],
) {
    let (kh, kw) = spec.kernel;
    let (sy, sx) = spec.stride;
    let (dy, dx) = spec.dilation;
    let PlaneLayout { row_len, phase_width, top, left, .. } = *layout;
    for (y, src) in src.chunks(is.w).enumerate() {
        let row = &mut padded[(y + top) * row_len..][..row_len];
        if sx == 1 {
            row[left..left + is.w].copy_from_slice(src);
        } else {
            for (phase, run) in row.chunks_mut(phase_width).enumerate() {
                // Run index j holds padded column j * sx + phase, input column j * sx + phase - left.
                let first = (left.saturating_sub(phase)).div_ceil(sx);
                let end = (left + is.w).saturating_sub(phase).div_ceil(sx).min(phase_width);
                for (j, slot) in run.iter_mut().enumerate().take(end).skip(first) {
                    *slot = src[j * sx + phase - left];
                }
            }
        }
    }
    // Tap (ky, kx) of output row oy reads the run starting at oy * sy * row_len + offset(ky, kx).
    let offset =
        |ky: usize, kx: usize| ky * dy * row_len + (kx * dx % sx) * phase_width + kx * dx / sx;
    if let (3, 3) = (kh, kw) {
        let offsets: [usize; 9] = std::array::from_fn(|t| offset(t / 3, t % 3));
        let w: &[f32; 9] = w.try_into().expect("3x3 weights");
        for (oy, out_row) in dst.chunks_mut(os.w).enumerate() {
            stencil9(out_row, &padded[oy * sy * row_len..], &offsets, w);
        }
        return;
    }
    dst.fill(0.0);
    for (oy, out_row) in dst.chunks_mut(os.w).enumerate() {
        for ky in 0..kh {
            for kx in 0..kw {
                let src = &padded[oy * sy * row_len + offset(ky, kx)..][..os.w];
                let wv = w[ky * kw + kx];
                out_row.iter_mut().zip(src).for_each(|(o, &v)| *o += wv * v);
            }
        }
    }
}

/// `out[i] = sum over taps t of w[t] * src[offsets[t] + i]`, the taps summed in order: one
/// pass with all nine taps per output (vectorised over `i`) instead of nine passes over `out`.
#[inline(always)]
fn stencil9(out: &mut [f32], src: &[f32], offsets: &[usize; 9], w: &[f32; 9]) {
    let n = out.len();
    let taps: [&[f32]; 9] = offsets.map(|o| &src[o..o + n]);
    for (i, o) in out.iter_mut().enumerate() {
        let mut sum = 0.0;
        for t in 0..9 {
            sum += w[t] * taps[t][i];
        }
        *o = sum;
    }
}

/// 1x1 layers with at most this many outputs (the heads' last layers) sum directly: a GEMM of
/// so few rows spends its time packing.
const FEW_OUTPUTS: usize = 8;

/// `dst[o] += sum over i of lhs[o][i] * input[i]` for every pixel of the `plane`-long planes,
/// one input plane at a time, in pixel chunks run in parallel.
fn few_outputs(input: &[f32], lhs: &[f32], dst: &mut [f32], plane: usize, threads: usize) {
    let inputs = input.len() / plane;
    let chunk = 4096.min(plane);
    let chunks = plane.div_ceil(chunk);
    let dst_block = DstBlock { ptr: dst.as_mut_ptr(), row_stride: plane };
    let run = |index: usize| {
        let pixels = index * chunk..plane.min((index + 1) * chunk);
        for (o, weights) in lhs.chunks_exact(inputs).enumerate() {
            // SAFETY: chunk `index` writes only pixels `pixels` of each output plane, inside dst.
            let out = unsafe {
                std::slice::from_raw_parts_mut(
                    dst_block.shifted(o * plane + pixels.start).ptr,
                    pixels.len(),
                )
            };
            for (i, &w) in weights.iter().enumerate() {
                axpy(w, &input[i * plane + pixels.start..i * plane + pixels.end], out);
            }
        }
    };
    if threads > 1 && chunks > 1 {
        (0..chunks).into_par_iter().for_each(run);
    } else {
        (0..chunks).for_each(run);
    }
}

wide_simd! {
    /// `out += a * x`.
    fn axpy(a: f32, x: &[f32], out: &mut [f32]) => axpy_inline
}

#[inline(always)]
fn axpy_inline(a: f32, x: &[f32], out: &mut [f32]) {
    out.iter_mut().zip(x).for_each(|(o, &x)| *o += a * x);
}

/// Whether [`conv2d_native_into`] multiplies this layer in bf16 under `options`: bf16 asked
/// for, AMX present, one group, at least 16 output channels (one tile of rows).
pub fn runs_in_bf16(spec: &Conv2dSpec, options: NativeOptions) -> bool {
    options.precision == Precision::Bf16
        && spec.groups == 1
        && spec.out_channels >= 16
        && amx::available()
}

/// Native convolution into channels `offset..` of `out`: same contract as
/// [`crate::ops::conv2d::conv2d_cpu_into`], computed through GEMM. With
/// [`Precision::Bf16`] on an AMX host, dense layers of at least 16 output channels multiply in
/// bf16 (`packed` keeps their packed weights between calls; `None` packs them for this call).
#[allow(clippy::too_many_arguments)]
pub fn conv2d_native_into(
    input: &Tensor,
    weights: &Conv2dWeights,
    spec: &Conv2dSpec,
    residual: Option<&Tensor>,
    out: &mut Tensor,
    offset: ChannelOffset,
    scratch: &mut ConvScratch,
    options: NativeOptions,
    packed: Option<&PackedConv>,
) -> Result<(), OpError> {
    let is = input.shape();
    let os = check_call(spec, is, Some(weights), residual.map(Tensor::shape), out.shape(), offset)?;
    let total = out.shape();
    let plane = os.h * os.w;
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    let k = ipg * spec.kernel.0 * spec.kernel.1;
    let pointwise = spec.kernel == (1, 1) && spec.stride == (1, 1) && spec.padding == (0, 0);
    let bf16 = runs_in_bf16(spec, options);
    let this_call = PackedConv::default();
    let packed = packed.unwrap_or(&this_call);
    for n in 0..is.n {
        let image = &input.data()[n * is.c * is.h * is.w..][..is.c * is.h * is.w];
        let start = total.index(n, offset.0, 0, 0);
        let dst = &mut out.data_mut()[start..start + os.c * plane];
        let residual = residual.map(|r| &r.data()[n * os.c * plane..][..os.c * plane]);
        let finish = Finish { bias: &weights.bias, residual, plane, activation: spec.activation };
        // Depthwise and bf16 kernels write finished values; the f32 GEMMs accumulate onto the
        // bias (+ residual) and the activation follows.
        let finishes_itself = spec.is_depthwise() || bf16;
        if !finishes_itself {
            dst.par_chunks_mut(plane).enumerate().for_each(|(oc, row)| match residual {
                Some(r) => row
                    .iter_mut()
                    .zip(&r[oc * plane..])
                    .for_each(|(d, r)| *d = weights.bias[oc] + r),
                None => row.fill(weights.bias[oc]),
            });
        }
        if spec.is_depthwise() {
            depthwise(image, is, os, spec, &weights.weight, dst, &finish);
        } else {
            for g in 0..spec.groups {
                let lhs = &weights.weight[g * opg * k..(g + 1) * opg * k];
                let group_dst = &mut dst[g * opg * plane..(g + 1) * opg * plane];
                if pointwise && opg <= FEW_OUTPUTS && !bf16 {
                    few_outputs(
                        &image[g * ipg * plane..(g + 1) * ipg * plane],
                        lhs,
                        group_dst,
                        plane,
                        options.threads,
                    );
                    continue;
                }
                // Per tap when the padded grid wastes little (wide maps, small padding: the
                // heads) or the map is tiny (the heads' windows at the peaks, where im2col's
                // short runs cost more than the wasted grid columns); small maps with large
                // atrous padding (ASPP) do better with im2col.
                let tiny = spec.stride == (1, 1) && plane <= TINY_MAP;
                if !pointwise && (per_tap_wastes_little(spec, is.w, os.w) || tiny) {
                    if bf16 {
                        let taps = packed.taps(weights, opg, ipg, spec.kernel.0 * spec.kernel.1);
                        per_tap_bf16(
                            image,
                            is,
                            os,
                            spec,
                            g * ipg,
                            taps,
                            group_dst,
                            &finish,
                            scratch,
                            options.threads,
                        );
                    } else {
                        per_tap(
                            image,
                            is,
                            os,
                            spec,
                            g * ipg,
                            lhs,
                            group_dst,
                            scratch,
                            options.threads,
                        );
                    }
                    continue;
                }
                let whole = bf16.then(|| packed.whole(weights, opg, k));
                // Pixel chunks run in parallel, each with single-threaded GEMMs writing its own
                // columns (a chunk's GEMM is too small to share); one chunk uses all threads.
                let chunks = plane.div_ceil(PIXEL_CHUNK);
                let inner_threads = if chunks > 1 { 1 } else { options.threads };
                let block = DstBlock { ptr: group_dst.as_mut_ptr(), row_stride: plane };
                let run = |index: usize, columns: Option<&mut [f32]>| {
                    let pixels = index * PIXEL_CHUNK..plane.min((index + 1) * PIXEL_CHUNK);
                    let (start, n) = (pixels.start, pixels.len());
                    // SAFETY: chunk `index` writes only columns `pixels` of the group's
                    // opg x plane output, which it borrows exclusively (`group_dst`).
                    let dst = unsafe { block.shifted(start) };
                    // SAFETY (all arms): AMX checked in `bf16`; dst as above.
                    match (columns, whole) {
                        (None, Some(a)) => unsafe {
                            chunk_bf16(
                                a,
                                (g * opg, start, n),
                                |kk| &image[(g * ipg + kk) * plane + start..][..n],
                                dst,
                                &finish,
                            )
                        },
                        (None, None) => {
                            let rhs = &image[g * ipg * plane + start..(g + 1) * ipg * plane];
                            unsafe {
                                gemm_into(opg, n, k, dst, lhs, (k, 1), rhs, plane, inner_threads)
                            }
                        }
                        (Some(columns), whole) => {
                            im2col(image, is, os, spec, g * ipg, pixels, columns);
                            match whole {
                                Some(a) => unsafe {
                                    chunk_bf16(
                                        a,
                                        (g * opg, start, n),
                                        |kk| &columns[kk * n..][..n],
                                        dst,
                                        &finish,
                                    )
                                },
                                None => unsafe {
                                    gemm_into(
                                        opg,
                                        n,
                                        k,
                                        dst,
                                        lhs,
                                        (k, 1),
                                        columns,
                                        n,
                                        inner_threads,
                                    )
                                },
                            }
                        }
                    }
                };
                let parallel = options.threads > 1 && chunks > 1;
                if pointwise {
                    if parallel {
                        (0..chunks).into_par_iter().for_each(|i| run(i, None));
                    } else {
                        (0..chunks).for_each(|i| run(i, None));
                    }
                } else {
                    scratch.columns.resize(scratch.columns.len().max(k * plane), 0.0);
                    let columns = &mut scratch.columns[..k * plane];
                    for_each_chunk(columns, k * PIXEL_CHUNK, parallel, |(i, c)| run(i, Some(c)));
                }
            }
        }
        if spec.activation != Activation::None && !finishes_itself {
            dst.par_chunks_mut(4096).for_each(|c| spec.activation.apply_slice(c));
        }
    }
    Ok(())
}
