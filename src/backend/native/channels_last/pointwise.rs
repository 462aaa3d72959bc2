//! The AMX product of a task's rows of pixels and the finishing of its sums: a 1x1 layer's
//! whole kernel (A is the image itself, its pixels' channel runs read in place), and the last
//! step of the gathered, stem and per-tap kernels (A their gathered rows or bordered grid).

use super::layer::Layer;
use super::ChannelsLast;
use crate::backend::native::kernels::amx::{self, ActivationRows, RowTap, WeightBlocks};
use crate::backend::native::kernels::operands::{DstBlock, GemmShape};
use crate::backend::native::kernels::simd::{lanes, LANES};

/// A 1x1 layer's output pixels `first..` (as many as `out` holds) into `out`.
///
/// # Safety
/// AMX available; `image` the layer's checked input.
#[inline(always)]
pub(super) unsafe fn pointwise_task(
    layer: &Layer,
    image: &ChannelsLast,
    first: usize,
    sums: &mut Vec<f32>,
    out: &mut [u16],
) {
    // SAFETY: A covers n rows past `first` plus the slack, its stride is k or more.
    unsafe {
        product_task(
            layer,
            image.data[first * image.stride..].as_ptr(),
            image.stride,
            first,
            sums,
            out,
        )
    }
}

/// The task's product (A rows from `a`, `a_stride` apart) into `sums`, then finished into `out`.
///
/// # Safety
/// AMX available; A readable for the task's pixels rounded up to 32 rows of `k` values.
#[inline(always)]
pub(super) unsafe fn product_task(
    layer: &Layer,
    a: *const u16,
    a_stride: usize,
    first: usize,
    sums: &mut Vec<f32>,
    out: &mut [u16],
) {
    let w = layer.weights;
    let n = out.len() / layer.out_stride;
    let len = n.div_ceil(32) * 32 * w.stride;
    if sums.len() < len {
        sums.resize(len, 0.0);
    }
    let only = [RowTap { row_shift: 0, weight_tap: 0 }];
    // SAFETY: the caller's for A; W holds k x stride; sums hold whole blocks.
    unsafe {
        amx::gemm_bf16_rows(
            GemmShape { m: n, n: w.stride, k: w.k },
            ActivationRows { ptr: a, row_stride: a_stride },
            &only,
            WeightBlocks { ptr: w.pairs.as_ptr(), taps: 1 },
            DstBlock { ptr: sums.as_mut_ptr(), row_stride: w.stride },
        )
    };
    for (i, (sums, out)) in
        sums.chunks_exact(w.stride).zip(out.chunks_exact_mut(layer.out_stride)).take(n).enumerate()
    {
        finish_pixel(layer, sums, first + i, out);
    }
}

/// Finishes one output pixel's sums (bias, the residual of pixel `pixel`, activation) into its
/// row `out` of the output image (all its channels; this layer's from `layer.offset`).
#[inline(always)]
pub(super) fn finish_pixel(layer: &Layer, sums: &[f32], pixel: usize, out: &mut [u16]) {
    let w = layer.weights;
    let out = &mut out[layer.offset..][..w.stride];
    let residual = layer.residual.map(|r| r.data[pixel * w.stride..][..w.stride].as_ptr());
    for c0 in (0..w.stride).step_by(2 * LANES) {
        // SAFETY: the stride is a whole number of tiles (32 channels): c0 + 32 <= stride, the
        // length of every row here.
        unsafe {
            let (low, high) =
                (lanes::load(sums[c0..].as_ptr()), lanes::load(sums[c0 + LANES..].as_ptr()));
            let low = finished(layer, low, residual, c0);
            let high = finished(layer, high, residual, c0 + LANES);
            lanes::store_bf16x2(out[c0..].as_mut_ptr(), low, high);
        }
    }
}

/// Channels `c..c + LANES` of an output pixel finished from their sums `sum`: the layer's
/// bias, the residual's pixel (at `residual`) and the activation applied. Every product's
/// finishing and the stem's. (A function, not a closure: closures do not take on the
/// kernels' target features.)
///
/// # Safety
/// `c + LANES` within the bias and the residual's pixel.
#[inline(always)]
pub(super) unsafe fn finished(
    layer: &Layer,
    sum: lanes::F32x16,
    residual: Option<*const u16>,
    c: usize,
) -> lanes::F32x16 {
    // SAFETY: the caller's.
    unsafe {
        let mut v = lanes::add(sum, lanes::load(layer.weights.bias[c..].as_ptr()));
        if let Some(r) = residual {
            v = lanes::add(v, lanes::load_bf16(r.add(c)));
        }
        lanes::activate(v, layer.spec.activation)
    }
}
