//! 1x1 planar layers with few outputs (the heads' last layers), summed directly: a GEMM of so
//! few rows spends its time packing. Which layers run so: [`crate::backend::native::ConvStrategy::of`].

use crate::backend::native::for_each_index;
use crate::backend::native::kernels::operands::DstBlock;
use crate::backend::native::wide_simd;

/// `dst[o] += sum over i of lhs[o][i] * input[i]` for every pixel of the `plane`-long planes,
/// one input plane at a time, in pixel chunks run in parallel.
pub(crate) fn few_outputs(
    input: &[f32],
    lhs: &[f32],
    dst: &mut [f32],
    plane: usize,
    threads: usize,
) {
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
    for_each_index(chunks, threads > 1 && chunks > 1, run);
}

wide_simd! {
    /// `out += a * x`.
    fn axpy(a: f32, x: &[f32], out: &mut [f32]) => axpy_inline
}

#[inline(always)]
fn axpy_inline(a: f32, x: &[f32], out: &mut [f32]) {
    out.iter_mut().zip(x).for_each(|(o, &x)| *o += a * x);
}
