//! Channels-last depthwise layers: per output pixel the input pixels its taps read are found
//! once, then each run of channels sums them in AVX-512 registers; neighbours of one row whose
//! 3x3 windows lie inside the image share the weights' registers. Each 32 bf16 channels load
//! as one register split by parity (a shift and a mask, no widening shuffles), so the layer's
//! weights and bias are kept in that split order ([`LayerWeights::new`]).

use super::kind::MAX_TAPS;
use super::layer::Layer;
use super::ChannelsLast;
use crate::backend::native::channels_last::LayerWeights;
use crate::backend::native::kernels::simd::{lanes, LANES};
use crate::ops::Activation;

/// A depthwise layer's output pixels `first..` into `out`: for each pixel the input pixels its
/// taps read are found once, then each run of channels sums all of them in registers.
#[inline(always)]
pub(super) fn depthwise_task(layer: &Layer, image: &ChannelsLast, first: usize, out: &mut [u16]) {
    let spec = layer.spec;
    let w = layer.weights;
    let ((kh, kw), (sy, sx), (py, px), (dy, dx)) =
        (spec.kernel, spec.stride, spec.padding, spec.dilation);
    let stride = w.stride;
    let (height, width) = (image.height as isize, image.width as isize);
    // Where the taps of an output pixel whose window lies inside the image read, from the
    // window's top-left input pixel.
    let mut inside = [0usize; MAX_TAPS];
    for (t, offset) in inside.iter_mut().enumerate().take(kh * kw) {
        *offset = ((t / kw) * dy * image.width + (t % kw) * dx) * stride;
    }
    // The window's top-left input pixel, if the whole window lies inside the image.
    let corner = |oy: usize, ox: usize| {
        let (iy, ix) = ((oy * sy) as isize - py as isize, (ox * sx) as isize - px as isize);
        let (bottom, right) = (iy + ((kh - 1) * dy) as isize, ix + ((kw - 1) * dx) as isize);
        let inside = iy >= 0 && bottom < height && ix >= 0 && right < width;
        inside.then(|| (iy as usize * image.width + ix as usize) * stride)
    };
    let n = out.len() / layer.out_stride;
    let residual_at = |index: usize| {
        layer.residual.map(|r| r.data[(first + index) * stride..][..stride].as_ptr())
    };
    let mut reads = [(0usize, 0usize); MAX_TAPS];
    let mut index = 0;
    while index < n {
        let (oy, ox) = ((first + index) / layer.out_width, (first + index) % layer.out_width);
        // Neighbours of one row with whole 3x3 windows: the weights stay in registers.
        if kh * kw == MAX_TAPS && index + GROUP <= n && ox + GROUP <= layer.out_width {
            if let (Some(c0), Some(_)) = (corner(oy, ox), corner(oy, ox + GROUP - 1)) {
                let bases: [usize; GROUP] = std::array::from_fn(|p| c0 + p * sx * stride);
                let outs: [*mut u16; GROUP] = std::array::from_fn(|p| {
                    out[(index + p) * layer.out_stride + layer.offset..].as_mut_ptr()
                });
                let residuals: [Option<*const u16>; GROUP] =
                    std::array::from_fn(|p| residual_at(index + p));
                // SAFETY: every window lies inside the image; the outputs are this task's.
                unsafe {
                    depthwise_group(image, w, bases, &inside, residuals, spec.activation, outs)
                };
                index += GROUP;
                continue;
            }
        }
        // (input pixel offset, weight offset) of each tap inside the image.
        let mut taps = 0;
        for ky in 0..kh {
            let iy = (oy * sy + ky * dy) as isize - py as isize;
            for kx in 0..kw {
                let ix = (ox * sx + kx * dx) as isize - px as isize;
                if iy >= 0 && iy < height && ix >= 0 && ix < width {
                    reads[taps] = (
                        (iy as usize * image.width + ix as usize) * stride,
                        (ky * kw + kx) * stride,
                    );
                    taps += 1;
                }
            }
        }
        let reads = &reads[..taps];
        let residual = residual_at(index);
        let pixel_out = &mut out[index * layer.out_stride + layer.offset..][..stride];
        let mut c0 = 0;
        // Four registers of sums at once where the channels allow: one alone waits on each add.
        while c0 + 4 * LANES <= stride {
            // SAFETY: the reads lie inside the image, c0 + 4 * LANES <= stride.
            unsafe {
                depthwise_lanes::<2>(
                    image,
                    w,
                    reads,
                    residual,
                    c0,
                    spec.activation,
                    pixel_out[c0..].as_mut_ptr(),
                )
            };
            c0 += 4 * LANES;
        }
        while c0 < stride {
            // SAFETY: the reads lie inside the image; the stride is a whole number of tiles
            // (32 channels), so c0 + 2 * LANES <= stride.
            unsafe {
                depthwise_lanes::<1>(
                    image,
                    w,
                    reads,
                    residual,
                    c0,
                    spec.activation,
                    pixel_out[c0..].as_mut_ptr(),
                )
            };
            c0 += 2 * LANES;
        }
        index += 1;
    }
}

/// Output pixels a 3x3 depthwise pass computes at once, sharing the weights' registers.
const GROUP: usize = 4;

/// [`GROUP`] output pixels of a 3x3 depthwise layer whose windows lie inside the image, their
/// top-left input pixels at `bases`, the taps at `inside` from there: each run of channels
/// loads its nine weights once for all of them.
///
/// # Safety
/// Every window inside the image; `outs` (and `residuals`) valid for the stride's channels.
#[inline(always)]
unsafe fn depthwise_group(
    image: &ChannelsLast,
    w: &LayerWeights,
    bases: [usize; GROUP],
    inside: &[usize; MAX_TAPS],
    residuals: [Option<*const u16>; GROUP],
    activation: Activation,
    outs: [*mut u16; GROUP],
) {
    let (x, taps, bias) = (image.data.as_ptr(), w.taps.as_ptr(), w.bias.as_ptr());
    // SAFETY: the caller's; the stride is a whole number of tiles (32 channels), the weights
    // and bias in split order (`LayerWeights::new`).
    unsafe {
        for c0 in (0..w.stride).step_by(2 * LANES) {
            let weights: [[lanes::F32x16; 2]; MAX_TAPS] = std::array::from_fn(|t| {
                let at = taps.add(t * w.stride + c0);
                [lanes::load(at), lanes::load(at.add(LANES))]
            });
            let start = [lanes::load(bias.add(c0)), lanes::load(bias.add(c0 + LANES))];
            let mut sums = [start; GROUP];
            for (t, &offset) in inside.iter().enumerate() {
                for (sum, &base) in sums.iter_mut().zip(&bases) {
                    let (even, odd) = lanes::load_bf16_split(x.add(base + offset + c0));
                    sum[0] = lanes::mul_add(weights[t][0], even, sum[0]);
                    sum[1] = lanes::mul_add(weights[t][1], odd, sum[1]);
                }
            }
            for ((&sum, residual), out) in sums.iter().zip(residuals).zip(outs) {
                finish_split(sum, residual.map(|r| r.add(c0)), activation, out.add(c0));
            }
        }
    }
}

/// Adds the residual's 32 values at `residual` (if any) to split sums, activates them and
/// stores them at `out` in their natural order.
///
/// # Safety
/// `residual` readable and `out` writable for 32 values; AVX-512 and AVX512-BF16 present.
#[inline(always)]
unsafe fn finish_split(
    [mut even, mut odd]: [lanes::F32x16; 2],
    residual: Option<*const u16>,
    activation: Activation,
    out: *mut u16,
) {
    // SAFETY: the caller's.
    unsafe {
        if let Some(r) = residual {
            let (r_even, r_odd) = lanes::load_bf16_split(r);
            (even, odd) = (lanes::add(even, r_even), lanes::add(odd, r_odd));
        }
        lanes::store_bf16_split(
            out,
            lanes::activate(even, activation),
            lanes::activate(odd, activation),
        );
    }
}

/// Channels `c0..c0 + 32 * B` of one depthwise output pixel, its taps' (input pixel, weight)
/// offsets in `reads`.
///
/// # Safety
/// Every read and `c0 + 32 * B` channels past it inside the image (and the weights, in split
/// order); `out` valid for `32 * B` values, `residual` (the pixel's first channel) for
/// `c0 + 32 * B`.
#[inline(always)]
unsafe fn depthwise_lanes<const B: usize>(
    image: &ChannelsLast,
    w: &LayerWeights,
    reads: &[(usize, usize)],
    residual: Option<*const u16>,
    c0: usize,
    activation: Activation,
    out: *mut u16,
) {
    // SAFETY: the caller's.
    unsafe {
        let bias = w.bias.as_ptr().add(c0);
        let mut sums: [[lanes::F32x16; 2]; B] = std::array::from_fn(|b| {
            [lanes::load(bias.add(2 * b * LANES)), lanes::load(bias.add((2 * b + 1) * LANES))]
        });
        for &(pixel, tap) in reads {
            let (x, wt) = (image.data.as_ptr().add(pixel + c0), w.taps.as_ptr().add(tap + c0));
            for (b, sum) in sums.iter_mut().enumerate() {
                let (even, odd) = lanes::load_bf16_split(x.add(2 * b * LANES));
                sum[0] = lanes::mul_add(lanes::load(wt.add(2 * b * LANES)), even, sum[0]);
                sum[1] = lanes::mul_add(lanes::load(wt.add((2 * b + 1) * LANES)), odd, sum[1]);
            }
        }
        for (b, &sum) in sums.iter().enumerate() {
            let at = 2 * b * LANES;
            finish_split(sum, residual.map(|r| r.add(c0 + at)), activation, out.add(at));
        }
    }
}
