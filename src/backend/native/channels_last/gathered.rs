//! Channels-last dense layers that run neither 1x1 nor per tap (the ASPP's atrous 3x3): each
//! output pixel's taps gathered as whole channel runs of the input (a pixel-major im2col of
//! plain copies), then multiplied in one product ([`super::pointwise`]).

use super::layer::Layer;
use super::ChannelsLast;

/// The gathered rows (one per output pixel, `k` bf16 values: each tap's whole channel run of
/// the input, zeros where the tap falls outside it) of output pixels `first..first + n`.
#[inline(always)]
pub(super) fn gathered_rows(
    layer: &Layer,
    image: &ChannelsLast,
    first: usize,
    n: usize,
    k: usize,
    rows: &mut [u16],
) {
    let spec = layer.spec;
    let ((kh, kw), (sy, sx), (py, px), (dy, dx)) =
        (spec.kernel, spec.stride, spec.padding, spec.dilation);
    let run = image.stride;
    for (index, row) in rows[..n * k].chunks_exact_mut(k).enumerate() {
        let (oy, ox) = ((first + index) / layer.out_width, (first + index) % layer.out_width);
        for (t, dst) in row.chunks_exact_mut(run).take(kh * kw).enumerate() {
            let iy = (oy * sy + (t / kw) * dy) as isize - py as isize;
            let ix = (ox * sx + (t % kw) * dx) as isize - px as isize;
            if iy >= 0 && iy < image.height as isize && ix >= 0 && ix < image.width as isize {
                dst.copy_from_slice(
                    &image.data[(iy as usize * image.width + ix as usize) * run..][..run],
                );
            } else {
                dst.fill(0);
            }
        }
        row[kh * kw * run..].fill(0);
    }
}
