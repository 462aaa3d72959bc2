//! Channels-last dense layers over a planar f32 input with few values per output (the stem:
//! 3 channels x 3 x 3), computed directly: the input rounded to bf16 once into a zero-bordered
//! copy, then each output pixel's channel runs summed over its window with f32 FMAs.
//!
//! With 27 values per output an AMX product is mostly overhead: gathering every window into
//! an im2col row, padding it to a 32-value tile row, and storing and reloading the sums cost
//! more than the arithmetic. Products of bf16 values are exact in f32, so the FMAs multiply
//! what the tiles would; only the order of the sums differs.

use super::layer::{Layer, PlanarBordered};
use super::pointwise::finished;
use crate::backend::native::kernels::amx::round_to_bf16;
use crate::backend::native::kernels::simd::{lanes, LANES};
use crate::backend::native::runtime::scratch::ThreadScratch;
use crate::backend::native::runtime::team;
use crate::backend::native::wide_simd;
use crate::tensor::Tensor;

/// Runs `f` with the calling thread's bordered, bf16-rounded copy of `tensor` (batch 1) for a
/// layer padded by `(py, px)` (filled on the team's threads).
pub(super) fn with_bordered_input<R>(
    tensor: &Tensor,
    (py, px): (usize, usize),
    f: impl FnOnce(PlanarBordered) -> R,
) -> R {
    let s = tensor.shape();
    let (height, width) = (s.h + 2 * py, s.w + 2 * px);
    ThreadScratch::with(|scratch| {
        let mut buffer = scratch.planar_bordered.borrow_mut();
        let len = s.c * height * width;
        if buffer.len() < len {
            buffer.resize(len, 0.0);
        }
        let input = tensor.data();
        // Every value is written, the border zeroed: the buffer may hold another size's copy.
        team::for_each_chunk_mut(&mut buffer[..len], height * width, |(c, plane)| {
            let source = &input[c * s.h * s.w..][..s.h * s.w];
            let (top, rest) = plane.split_at_mut(py * width);
            let (rows, bottom) = rest.split_at_mut(s.h * width);
            top.fill(0.0);
            bottom.fill(0.0);
            for (row, values) in rows.chunks_exact_mut(width).zip(source.chunks(s.w)) {
                row[..px].fill(0.0);
                round_row(values, &mut row[px..px + s.w]);
                row[px + s.w..].fill(0.0);
            }
        });
        f(PlanarBordered { data: &buffer[..len], height, width })
    })
}

wide_simd! {
    /// `values` rounded to bf16 (kept as f32) into `out`.
    fn round_row(values: &[f32], out: &mut [f32]) => round_row_inline
}

#[inline(always)]
fn round_row_inline(values: &[f32], out: &mut [f32]) {
    for (d, &v) in out.iter_mut().zip(values) {
        *d = round_to_bf16(v);
    }
}

/// Output pixels `first..` (as many as `out` holds) of a planar-input layer, from `input`
/// bordered for it. The layer's weights hold row `r = (c * kh + ky) * kw + kx` of its
/// bf16-rounded `k x stride` matrix in `taps`.
///
/// # Safety
/// AVX-512 available (AMX implies it, and the caller checked AMX); `input` bordered for this
/// layer's input and padding.
#[cfg_attr(
    target_arch = "x86_64",
    target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bf16,avx2,fma")
)]
pub(super) unsafe fn stem_task(
    layer: &Layer,
    input: &PlanarBordered,
    first: usize,
    out: &mut [u16],
) {
    let spec = layer.spec;
    let ((kh, kw), (dy, dx)) = (spec.kernel, spec.dilation);
    let plane = input.height * input.width;
    // Where each summed value reads, from the window's top-left bordered pixel.
    let reads: Vec<usize> = (0..spec.in_channels * kh * kw)
        .map(|r| {
            let (c, ky, kx) = (r / (kh * kw), r / kw % kh, r % kw);
            c * plane + ky * dy * input.width + kx * dx
        })
        .collect();
    let last = reads.last().copied().unwrap_or(0);
    let reads = WindowReads { offsets: &reads, last };
    let pixels = out.len() / layer.out_stride;
    let mut start = 0;
    while start < pixels {
        // Several pixels at once: one chain of FMAs per pixel and register would wait on each
        // add's latency.
        let group = (pixels - start).min(GROUP);
        // SAFETY: the caller's (AVX-512), and `first + start..` plus `group` pixels lie in `out`.
        unsafe {
            match group {
                GROUP => stem_pixels::<GROUP>(layer, input, &reads, first + start, start, out),
                _ => (0..group).for_each(|p| {
                    stem_pixels::<1>(layer, input, &reads, first + start + p, start + p, out)
                }),
            }
        }
        start += group;
    }
}

/// Output pixels [`stem_task`] computes at once.
const GROUP: usize = 4;

/// Where each value an output pixel sums reads, from its window's top-left bordered pixel.
#[derive(Clone, Copy)]
struct WindowReads<'a> {
    /// One offset per weight row (`(c * kh + ky) * kw + kx`), in the bordered copy's values.
    offsets: &'a [usize],
    /// The largest of `offsets` (the last): a window spans `last + 1` values.
    last: usize,
}

/// `P` consecutive output pixels, the first `index` (its row `slot` of `out`), each summing the
/// values at `reads.offsets` of its window.
///
/// # Safety
/// AVX-512 available; `slot + P` rows in `out`; `input` bordered for the layer, and `reads`
/// the layer's (every offset at most `reads.last`).
#[inline(always)]
unsafe fn stem_pixels<const P: usize>(
    layer: &Layer,
    input: &PlanarBordered,
    reads: &WindowReads,
    index: usize,
    slot: usize,
    out: &mut [u16],
) {
    let WindowReads { offsets: reads, last } = *reads;
    let spec = layer.spec;
    let w = layer.weights;
    let (sy, sx) = spec.stride;
    // Every read lies inside the bordered copy (the output shape came from the bordered size),
    // checked once per pixel rather than per value.
    let windows: [&[f32]; P] = std::array::from_fn(|p| {
        let (oy, ox) = ((index + p) / layer.out_width, (index + p) % layer.out_width);
        let corner = oy * sy * input.width + ox * sx;
        &input.data[corner..=corner + last]
    });
    for c0 in (0..w.stride).step_by(2 * LANES) {
        // SAFETY: AVX-512 (the caller's); each of `reads.offsets` is at most `reads.last`, so
        // inside its window; the weight rows hold `stride` values and c0 + 2 * LANES <= stride
        // (a multiple of 32), as do the bias, the residual's pixels and the output's pixels.
        unsafe {
            let mut sums = [[lanes::splat(0.0); 2]; P];
            for (r, &read) in reads.iter().enumerate() {
                let row = w.taps.as_ptr().add(r * w.stride + c0);
                let (low, high) = (lanes::load(row), lanes::load(row.add(LANES)));
                for (sum, window) in sums.iter_mut().zip(&windows) {
                    let v = lanes::splat(*window.get_unchecked(read));
                    sum[0] = lanes::mul_add(v, low, sum[0]);
                    sum[1] = lanes::mul_add(v, high, sum[1]);
                }
            }
            for (p, sum) in sums.iter().enumerate() {
                let pixel = out[(slot + p) * layer.out_stride + layer.offset..].as_mut_ptr();
                let residual = layer.residual.map(|r| r.data[(index + p) * w.stride..].as_ptr());
                let low = finished(layer, sum[0], residual, c0);
                let high = finished(layer, sum[1], residual, c0 + LANES);
                lanes::store_bf16x2(pixel.add(c0), low, high);
            }
        }
    }
}
