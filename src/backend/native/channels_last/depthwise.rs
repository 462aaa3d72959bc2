//! Channels-last depthwise layers: per output pixel the input pixels its taps read are found
//! once, then each run of channels sums them in AVX-512 registers; neighbours of one row whose
//! 3x3 windows lie inside the image share the weights' registers.

use super::conv::Layer;
use super::ChannelsLast;
use crate::backend::native::packing::LayerWeights;
use crate::backend::native::simd::{lanes, LANES};
use crate::ops::Activation;

/// The most taps of a channels-last depthwise kernel (3x3).
pub(in crate::backend::native) const MAX_TAPS: usize = 9;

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
                depthwise_lanes::<4>(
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
    // SAFETY: the caller's.
    unsafe {
        for c0 in (0..w.stride).step_by(LANES) {
            let weights: [lanes::F32x16; MAX_TAPS] =
                std::array::from_fn(|t| lanes::load(taps.add(t * w.stride + c0)));
            let mut sums = [lanes::load(bias.add(c0)); GROUP];
            for (t, &offset) in inside.iter().enumerate() {
                for (sum, &base) in sums.iter_mut().zip(&bases) {
                    *sum = lanes::mul_add(
                        weights[t],
                        lanes::load_bf16(x.add(base + offset + c0)),
                        *sum,
                    );
                }
            }
            for ((&sum, residual), out) in sums.iter().zip(residuals).zip(outs) {
                let sum = match residual {
                    Some(r) => lanes::add(sum, lanes::load_bf16(r.add(c0))),
                    None => sum,
                };
                lanes::store_bf16(out.add(c0), lanes::activate(sum, activation));
            }
        }
    }
}

/// Channels `c0..c0 + V * LANES` of one depthwise output pixel, its taps' (input pixel, weight)
/// offsets in `reads`.
///
/// # Safety
/// Every read and `c0 + V * LANES` channels past it inside the image (and the weights); `out`
/// and `residual` valid for `V * LANES` values.
#[inline(always)]
unsafe fn depthwise_lanes<const V: usize>(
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
        let mut sums: [lanes::F32x16; V] =
            std::array::from_fn(|v| lanes::load(w.bias.as_ptr().add(c0 + v * LANES)));
        for &(pixel, tap) in reads {
            let (x, wt) = (image.data.as_ptr().add(pixel + c0), w.taps.as_ptr().add(tap + c0));
            for (v, sum) in sums.iter_mut().enumerate() {
                *sum = lanes::mul_add(
                    lanes::load(wt.add(v * LANES)),
                    lanes::load_bf16(x.add(v * LANES)),
                    *sum,
                );
            }
        }
        for (v, &sum) in sums.iter().enumerate() {
            let sum = match residual {
                Some(r) => lanes::add(sum, lanes::load_bf16(r.add(c0 + v * LANES))),
                None => sum,
            };
            lanes::store_bf16(out.add(v * LANES), lanes::activate(sum, activation));
        }
    }
}
