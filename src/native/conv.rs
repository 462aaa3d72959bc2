//! Convolution on the CPU: 1x1 stride-1 layers are one GEMM over the input planes; other dense
//! stride-1 layers are one GEMM per kernel tap over a zero-padded copy of the input (no im2col);
//! the rest (strided or grouped) go through im2col + GEMM per group; depthwise layers run directly.
//! Every GEMM covers at most [`PIXEL_CHUNK`] output pixels.

use std::ops::Range;

use rayon::prelude::*;

use super::NativeOptions;
use crate::ops::conv2d::{check_call, Conv2dSpec, Conv2dWeights};
use crate::ops::{ChannelOffset, OpError};
use crate::tensor::{Shape, Tensor};

/// Reusable buffers (im2col columns, the padded input, a tap-sum tile): they grow to the
/// largest layer once, then allocate nothing.
#[derive(Default)]
pub struct ConvScratch {
    columns: Vec<f32>,
    padded: Vec<f32>,
    tile: Vec<f32>,
}

/// Output pixels per GEMM: the `gemm` crate runs a 64 x 6400 x 2736 product (a GNAC head at
/// 320x320) at 52 GFLOP/s here but 120 GFLOP/s in pieces of 400-800 columns, and the im2col piece of a
/// chunk stays in cache.
const PIXEL_CHUNK: usize = 256;

/// Grid positions per chunk of the per-tap path (chunks run in parallel).
const TAP_CHUNK: usize = 512;

/// Where a GEMM writes: element (i, j) at `ptr + i * row_stride + j`. Raw, so that threads can
/// write disjoint column blocks of one output matrix.
#[derive(Clone, Copy)]
struct DstBlock {
    ptr: *mut f32,
    row_stride: usize,
}

// SAFETY: a DstBlock is only used to write the block its creator reserved for one task.
unsafe impl Send for DstBlock {}
unsafe impl Sync for DstBlock {}

impl DstBlock {
    /// The block starting `columns` further right.
    ///
    /// # Safety
    /// The result must stay inside the allocation `ptr` points into.
    unsafe fn shifted(self, columns: usize) -> Self {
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
unsafe fn gemm_into(m: usize, n: usize, k: usize, dst: DstBlock, lhs: &[f32], lhs_strides: (usize, usize), rhs: &[f32], rhs_row_stride: usize, threads: usize) {
    assert!(lhs.len() > (m - 1) * lhs_strides.0 + (k - 1) * lhs_strides.1 && rhs.len() >= (k - 1) * rhs_row_stride + n);
    let parallelism = if threads > 1 && m * n * k > 1 << 16 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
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
    unsafe { gemm_into(m, n, k, DstBlock { ptr: dst.as_mut_ptr(), row_stride: dst_row_stride }, lhs, lhs_strides, rhs, rhs_row_stride, threads) }
}

/// Writes the im2col matrix of one group for output pixels `pixels` (row-major over the output
/// plane): rows (ic, ky, kx), one column per pixel.
fn im2col(input: &[f32], is: Shape, os: Shape, spec: &Conv2dSpec, first_channel: usize, pixels: Range<usize>, columns: &mut [f32]) {
    let (kh, kw) = spec.kernel;
    let (sy, sx) = spec.stride;
    let (py, px) = spec.padding;
    let (dy, dx) = spec.dilation;
    let width = pixels.len();
    columns.par_chunks_mut(width).enumerate().for_each(|(row, col)| {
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
                for (ox, d) in (ox0..ox1).zip(dst.iter_mut()) {
                    let ix = (ox * sx + kx * dx) as isize - px as isize;
                    *d = if ix >= 0 && (ix as usize) < is.w { src[ix as usize] } else { 0.0 };
                }
            }
            p += ox1 - ox0;
        }
    });
}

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
    let plane = os.h * os.w;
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
            gemm_accumulate(opg, n, ipg, tile, n, &lhs[tap..], (k_stride, taps), rhs, padded_plane, 1);
        }
    };
    let tiles = &mut scratch.tile[..opg * grid];
    if threads > 1 {
        tiles.par_chunks_mut(opg * TAP_CHUNK).enumerate().for_each(tap_chunk);
    } else {
        tiles.chunks_mut(opg * TAP_CHUNK).enumerate().for_each(tap_chunk);
    }
    for (index, tile) in tiles.chunks(opg * TAP_CHUNK).enumerate() {
        let start = index * TAP_CHUNK;
        let n = tile.len() / opg;
        for (o, sums) in tile.chunks(n).enumerate() {
            let out = &mut dst[o * plane..(o + 1) * plane];
            for (j, &v) in sums.iter().enumerate() {
                let (oy, ox) = ((start + j) / wp, (start + j) % wp);
                if ox < os.w {
                    out[oy * os.w + ox] += v;
                }
            }
        }
    }
}

/// Depthwise convolution of one image, accumulating into `out` (channels x plane).
fn depthwise(input: &[f32], is: Shape, os: Shape, spec: &Conv2dSpec, weights: &[f32], out: &mut [f32]) {
    let (kh, kw) = spec.kernel;
    let (sy, sx) = spec.stride;
    let (py, px) = spec.padding;
    let (dy, dx) = spec.dilation;
    out.par_chunks_mut(os.h * os.w).enumerate().for_each(|(c, dst)| {
        let plane = &input[c * is.h * is.w..][..is.h * is.w];
        let w = &weights[c * kh * kw..][..kh * kw];
        for oy in 0..os.h {
            let row = &mut dst[oy * os.w..(oy + 1) * os.w];
            for ky in 0..kh {
                let iy = (oy * sy + ky * dy) as isize - py as isize;
                if iy < 0 || iy >= is.h as isize {
                    continue;
                }
                let src = &plane[iy as usize * is.w..][..is.w];
                for kx in 0..kw {
                    let wv = w[ky * kw + kx];
                    let shift = (kx * dx) as isize - px as isize;
                    // Output columns whose input column lies inside the row.
                    let lo = if shift < 0 { ((-shift) as usize).div_ceil(sx) } else { 0 };
                    let hi = ((is.w as isize - shift + sx as isize - 1) / sx as isize).clamp(0, os.w as isize) as usize;
                    if lo >= hi {
                        continue;
                    }
                    if sx == 1 {
                        let start = (lo as isize + shift) as usize;
                        for (d, s) in row[lo..hi].iter_mut().zip(&src[start..]) {
                            *d += wv * s;
                        }
                    } else {
                        for ox in lo..hi {
                            row[ox] += wv * src[(ox as isize * sx as isize + shift) as usize];
                        }
                    }
                }
            }
        }
    });
}

/// Native convolution into channels `offset..` of `out`: same contract as
/// [`crate::ops::conv2d::conv2d_cpu_into`], computed through GEMM.
pub fn conv2d_native_into(
    input: &Tensor,
    weights: &Conv2dWeights,
    spec: &Conv2dSpec,
    residual: Option<&Tensor>,
    out: &mut Tensor,
    offset: ChannelOffset,
    scratch: &mut ConvScratch,
    options: NativeOptions,
) -> Result<(), OpError> {
    let is = input.shape();
    let os = check_call(spec, is, Some(weights), residual.map(Tensor::shape), out.shape(), offset)?;
    let total = out.shape();
    let plane = os.h * os.w;
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    let k = ipg * spec.kernel.0 * spec.kernel.1;
    let pointwise = spec.kernel == (1, 1) && spec.stride == (1, 1) && spec.padding == (0, 0);
    for n in 0..is.n {
        let image = &input.data()[n * is.c * is.h * is.w..][..is.c * is.h * is.w];
        let start = total.index(n, offset.0, 0, 0);
        let dst = &mut out.data_mut()[start..start + os.c * plane];
        // Initialise with bias (+ residual); the kernels accumulate onto it.
        for (oc, row) in dst.chunks_mut(plane).enumerate() {
            match residual {
                Some(r) => row.iter_mut().zip(r.plane(n, oc)).for_each(|(d, r)| *d = weights.bias[oc] + r),
                None => row.fill(weights.bias[oc]),
            }
        }
        if spec.is_depthwise() {
            depthwise(image, is, os, spec, &weights.weight, dst);
        } else {
            for g in 0..spec.groups {
                let lhs = &weights.weight[g * opg * k..(g + 1) * opg * k];
                let group_dst = &mut dst[g * opg * plane..(g + 1) * opg * plane];
                // Per tap when the padded grid wastes little (wide maps, small padding: the
                // heads); small maps with large atrous padding (ASPP) do better with im2col.
                if !pointwise && spec.stride == (1, 1) && 20 * (is.w + 2 * spec.padding.1) <= 23 * os.w {
                    per_tap(image, is, os, spec, g * ipg, lhs, group_dst, scratch, options.threads);
                    continue;
                }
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
                    match columns {
                        None => {
                            let rhs = &image[g * ipg * plane + start..(g + 1) * ipg * plane];
                            unsafe { gemm_into(opg, n, k, dst, lhs, (k, 1), rhs, plane, inner_threads) }
                        }
                        Some(columns) => {
                            im2col(image, is, os, spec, g * ipg, pixels, columns);
                            unsafe { gemm_into(opg, n, k, dst, lhs, (k, 1), columns, n, inner_threads) }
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
                    if parallel {
                        columns.par_chunks_mut(k * PIXEL_CHUNK).enumerate().for_each(|(i, c)| run(i, Some(c)));
                    } else {
                        columns.chunks_mut(k * PIXEL_CHUNK).enumerate().for_each(|(i, c)| run(i, Some(c)));
                    }
                }
            }
        }
        if spec.activation != crate::ops::Activation::None {
            dst.par_chunks_mut(4096).for_each(|c| c.iter_mut().for_each(|v| *v = spec.activation.apply(*v)));
        }
    }
    Ok(())
}
