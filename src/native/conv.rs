//! Convolution on the CPU: 1x1 stride-1 layers are one GEMM over the input planes; other dense
//! or grouped layers go through im2col + GEMM per group; depthwise layers run directly.

use std::ops::Range;

use rayon::prelude::*;

use super::NativeOptions;
use crate::ops::conv2d::{check_call, Conv2dSpec, Conv2dWeights};
use crate::ops::{ChannelOffset, OpError};
use crate::tensor::{Shape, Tensor};

/// Reusable im2col buffer: grows to the largest layer once, then allocates nothing.
#[derive(Default)]
pub struct ConvScratch {
    columns: Vec<f32>,
}

/// Output pixels per GEMM: the `gemm` crate runs a 64 x 6400 x 2736 product (a GNAC head at
/// 320x320) at 52 GFLOP/s here but 120 GFLOP/s in pieces of 400-800 columns, and the im2col piece of a
/// chunk stays in cache.
const PIXEL_CHUNK: usize = 256;

/// `dst (m x n) += lhs (m x k) * rhs (k x n)`, all row-major with the given row strides.
#[allow(clippy::too_many_arguments)]
fn gemm_accumulate(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    dst_row_stride: usize,
    lhs: &[f32],
    rhs: &[f32],
    rhs_row_stride: usize,
    threads: usize,
) {
    debug_assert!(dst.len() >= (m - 1) * dst_row_stride + n && lhs.len() >= m * k && rhs.len() >= (k - 1) * rhs_row_stride + n);
    let parallelism = if threads > 1 && m * n * k > 1 << 16 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    // SAFETY: the slices cover the strided extents checked above; dst does not alias the inputs.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_row_stride as isize,
            true,
            lhs.as_ptr(),
            1,
            k as isize,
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
                for start in (0..plane).step_by(PIXEL_CHUNK) {
                    let pixels = start..plane.min(start + PIXEL_CHUNK);
                    let n = pixels.len();
                    let chunk_dst = &mut group_dst[start..];
                    if pointwise {
                        let rhs = &image[g * ipg * plane + start..(g + 1) * ipg * plane];
                        gemm_accumulate(opg, n, k, chunk_dst, plane, lhs, rhs, plane, options.threads);
                    } else {
                        scratch.columns.resize(scratch.columns.len().max(k * n), 0.0);
                        let columns = &mut scratch.columns[..k * n];
                        im2col(image, is, os, spec, g * ipg, pixels, columns);
                        gemm_accumulate(opg, n, k, chunk_dst, plane, lhs, columns, n, options.threads);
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
