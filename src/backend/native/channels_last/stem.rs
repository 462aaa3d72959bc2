//! Channels-last dense layers over a planar f32 input with few values per output (the stem:
//! 3 channels x 3 x 3): the input rounded to bf16 once, each output pixel's window written as
//! one row of a small pixel-major im2col, then multiplied in one product
//! ([`super::pointwise`]).

use super::conv::Layer;
use crate::backend::native::amx::to_bf16;
use crate::backend::native::scratch::ThreadScratch;
use crate::tensor::Tensor;

/// Runs `f` with the calling thread's copy of `tensor` rounded to bf16 (what
/// [`Layer::planar_bf16`] holds for all the layer's tasks).
pub(super) fn with_bf16_input<R>(tensor: &Tensor, f: impl FnOnce(&[u16]) -> R) -> R {
    ThreadScratch::with(|scratch| {
        let mut planar = scratch.planar_bf16.borrow_mut();
        planar.clear();
        planar.extend(tensor.data().iter().map(|&v| to_bf16(v)));
        f(&planar)
    })
}

/// The im2col rows (one per output pixel, `k` bf16 values: input channel, then kernel row,
/// then kernel column, as the weights are laid out) of output pixels `first..first + n`, from
/// the input of shape `tensor`'s as `layer.planar_bf16` holds it.
#[inline(always)]
pub(super) fn im2col_rows(
    layer: &Layer,
    tensor: &Tensor,
    first: usize,
    n: usize,
    k: usize,
    rows: &mut [u16],
) {
    let spec = layer.spec;
    let ((kh, kw), (sy, sx), (py, px), (dy, dx)) =
        (spec.kernel, spec.stride, spec.padding, spec.dilation);
    let is = tensor.shape();
    let plane = is.h * is.w;
    let data = layer.planar_bf16;
    let used = is.c * kh * kw;
    let (mut oy, mut ox) = (first / layer.out_width, first % layer.out_width);
    for row in rows[..n * k].chunks_exact_mut(k) {
        let (iy, ix) = ((oy * sy) as isize - py as isize, (ox * sx) as isize - px as isize);
        let inside = iy >= 0
            && iy as usize + (kh - 1) * dy < is.h
            && ix >= 0
            && ix as usize + (kw - 1) * dx < is.w;
        if inside {
            // The whole window inside the input: no checks per tap.
            let base = iy as usize * is.w + ix as usize;
            let lines =
                (0..is.c).flat_map(|ic| (0..kh).map(move |ky| ic * plane + base + ky * dy * is.w));
            if (kw, dx) == (3, 1) {
                // The stem's case: each kernel row is three neighbours, one fixed-size copy.
                for (dst, start) in row[..used].chunks_exact_mut(3).zip(lines) {
                    let src: &[u16; 3] = data[start..start + 3].try_into().expect("three taps");
                    dst.copy_from_slice(src);
                }
            } else {
                for (dst, start) in row[..used].chunks_exact_mut(kw).zip(lines) {
                    dst.iter_mut().enumerate().for_each(|(kx, d)| *d = data[start + kx * dx]);
                }
            }
        } else {
            row[..used].fill(0);
            for ic in 0..is.c {
                let channel = &data[ic * plane..][..plane];
                for ky in 0..kh {
                    let y = iy + (ky * dy) as isize;
                    if y < 0 || y >= is.h as isize {
                        continue;
                    }
                    for kx in 0..kw {
                        let x = ix + (kx * dx) as isize;
                        if x >= 0 && x < is.w as isize {
                            row[(ic * kh + ky) * kw + kx] = channel[y as usize * is.w + x as usize];
                        }
                    }
                }
            }
        }
        row[used..].fill(0);
        ox += 1;
        if ox == layer.out_width {
            (oy, ox) = (oy + 1, 0);
        }
    }
}
