//! CPU twins (the reference backend): Bilinear resizing with PyTorch's `F.interpolate(mode="bilinear")` semantics, for both
//! `align_corners` settings. Shader: `shaders/resize.wgsl`.

use rayon::prelude::*;

use crate::ops::resize::{bilinear_sample, source_taps, ResizeSpec};
use crate::ops::{check_output, ChannelOffset, OpError};
use crate::tensor::Tensor;

const OP: &str = "resize_bilinear";

/// CPU twin, written into channels `offset..` of `out`.
pub fn resize_bilinear_cpu_into(
    input: &Tensor,
    spec: &ResizeSpec,
    out: &mut Tensor,
    offset: ChannelOffset,
) -> Result<(), OpError> {
    let is = input.shape();
    let os = spec.output_shape(is)?;
    check_output(OP, os, out.shape(), offset)?;
    let plane_len = os.h * os.w;
    if plane_len == 0 || is.c == 0 {
        return Ok(());
    }
    let total = out.shape();
    let xs: Vec<_> = (0..os.w).map(|x| source_taps(x, is.w, os.w, spec.alignment)).collect();
    let ys: Vec<_> = (0..os.h).map(|y| source_taps(y, is.h, os.h, spec.alignment)).collect();
    for n in 0..is.n {
        let start = total.index(n, offset.0, 0, 0);
        // Channel planes are independent: one task each (the native backend runs this twin).
        out.data_mut()[start..start + is.c * plane_len]
            .par_chunks_mut(plane_len)
            .enumerate()
            .for_each(|(c, dst)| {
                let plane = input.plane(n, c);
                for (row, &yt) in dst.chunks_mut(os.w).zip(&ys) {
                    for (d, &xt) in row.iter_mut().zip(&xs) {
                        *d = bilinear_sample(plane, is.w, yt, xt);
                    }
                }
            });
    }
    Ok(())
}

/// CPU twin returning a new tensor.
pub fn resize_bilinear_cpu(input: &Tensor, spec: &ResizeSpec) -> Result<Tensor, OpError> {
    let mut out = Tensor::zeros(spec.output_shape(input.shape())?);
    resize_bilinear_cpu_into(input, spec, &mut out, ChannelOffset(0))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::resize::CornerAlignment;
    use crate::tensor::Shape;

    #[test]
    fn upsampling_a_ramp_interpolates_it() {
        let input = Tensor::from_vec(Shape::new(1, 1, 1, 2), vec![0.0, 1.0]).unwrap();
        let spec = ResizeSpec { out_h: 1, out_w: 4, alignment: CornerAlignment::HalfPixel };
        let out = resize_bilinear_cpu(&input, &spec).unwrap();
        assert_eq!(out.data(), &[0.0, 0.25, 0.75, 1.0]);
    }
}
