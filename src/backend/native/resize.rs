//! Bilinear resize on the CPU, separable: each input row is interpolated across once, then
//! every output row mixes two of those rows. The arithmetic per output value is the twin's
//! ([`crate::ops::resize::bilinear_sample`]: across, then down, in the same order), so the
//! results are bitwise equal; the work per value drops from four gathers to one vectorised mix.

use super::scratch::ThreadScratch;
use super::team;
use super::wide_simd;
use crate::ops::resize::{source_taps, ResizeSpec};
use crate::ops::{check_output, ChannelOffset, OpError};
use crate::tensor::Tensor;

/// Resizes `input` into channels `offset..` of `out`, as [`crate::backend::reference::resize::resize_bilinear_cpu_into`].
pub fn resize_bilinear_native_into(
    input: &Tensor,
    spec: &ResizeSpec,
    out: &mut Tensor,
    offset: ChannelOffset,
) -> Result<(), OpError> {
    let is = input.shape();
    let os = spec.output_shape(is)?;
    check_output("resize_bilinear (native)", os, out.shape(), offset)?;
    let plane_len = os.h * os.w;
    if plane_len == 0 || is.c == 0 {
        return Ok(());
    }
    let xs: Vec<_> = (0..os.w).map(|x| source_taps(x, is.w, os.w, spec.alignment)).collect();
    let ys: Vec<_> = (0..os.h).map(|y| source_taps(y, is.h, os.h, spec.alignment)).collect();
    let total = out.shape();
    for n in 0..is.n {
        let start = total.index(n, offset.0, 0, 0);
        let planes = &mut out.data_mut()[start..start + is.c * plane_len];
        team::for_each_chunk_mut(planes, plane_len, |(c, dst)| {
            ThreadScratch::with(|scratch| {
                let mut across = scratch.across.borrow_mut();
                across.resize(is.h * os.w, 0.0);
                resize_plane(input.plane(n, c), is.w, &xs, &ys, &mut across, dst);
            })
        });
    }
    Ok(())
}

wide_simd! {
    /// One plane: every input row across into `across` (`in_h x out_w`), then the rows down into `dst`.
    fn resize_plane(plane: &[f32], in_w: usize, xs: &[(usize, usize, f32)], ys: &[(usize, usize, f32)], across: &mut [f32], dst: &mut [f32]) => resize_plane_inline
}

#[inline(always)]
fn resize_plane_inline(
    plane: &[f32],
    in_w: usize,
    xs: &[(usize, usize, f32)],
    ys: &[(usize, usize, f32)],
    across: &mut [f32],
    dst: &mut [f32],
) {
    let out_w = xs.len();
    for (row, src) in across.chunks_exact_mut(out_w).zip(plane.chunks_exact(in_w)) {
        for (a, &(x0, x1, fx)) in row.iter_mut().zip(xs) {
            *a = (1.0 - fx) * src[x0] + fx * src[x1];
        }
    }
    for (out, &(y0, y1, fy)) in dst.chunks_exact_mut(out_w).zip(ys) {
        let (top, bottom) = (&across[y0 * out_w..][..out_w], &across[y1 * out_w..][..out_w]);
        for ((o, &t), &b) in out.iter_mut().zip(top).zip(bottom) {
            *o = (1.0 - fy) * t + fy * b;
        }
    }
}
