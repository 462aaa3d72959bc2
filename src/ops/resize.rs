//! Bilinear resizing with PyTorch's `F.interpolate(mode="bilinear")` semantics, for both
//! `align_corners` settings. Shader: `shaders/resize.wgsl`.

use rayon::prelude::*;

use super::{check_output, to_u32, ChannelOffset, OpError, PreparedDispatch};
use crate::gpu::{GpuContext, GpuTensor, ShaderFamily};
use crate::tensor::{Shape, Tensor};

const OP: &str = "resize_bilinear";

/// How source coordinates are computed, as in PyTorch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum CornerAlignment {
    /// `align_corners=False`: pixel centres are mapped (`src = (dst + 0.5) * in/out - 0.5`).
    #[default]
    HalfPixel,
    /// `align_corners=True`: corner pixels are mapped onto each other.
    Corners,
}

/// Target size of a bilinear resize.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ResizeSpec {
    /// Output height.
    pub out_h: usize,
    /// Output width.
    pub out_w: usize,
    /// Coordinate mapping.
    pub alignment: CornerAlignment,
}

impl ResizeSpec {
    /// Output shape for `input`.
    pub fn output_shape(&self, input: Shape) -> Result<Shape, OpError> {
        if self.out_h == 0 || self.out_w == 0 || input.h == 0 || input.w == 0 {
            return Err(OpError::Spec {
                op: OP,
                detail: format!("cannot resize {input} to {}x{}", self.out_h, self.out_w),
            });
        }
        Ok(Shape::new(input.n, input.c, self.out_h, self.out_w))
    }
}

/// The two source indices and the weight of the second along one axis.
pub fn source_taps(
    dst: usize,
    in_size: usize,
    out_size: usize,
    alignment: CornerAlignment,
) -> (usize, usize, f32) {
    let src = match alignment {
        CornerAlignment::Corners => {
            let scale =
                if out_size > 1 { (in_size - 1) as f32 / (out_size - 1) as f32 } else { 0.0 };
            scale * dst as f32
        }
        CornerAlignment::HalfPixel => {
            let scale = in_size as f32 / out_size as f32;
            (scale * (dst as f32 + 0.5) - 0.5).max(0.0)
        }
    };
    let i0 = (src.floor() as usize).min(in_size - 1);
    let i1 = (i0 + 1).min(in_size - 1);
    (i0, i1, src - i0 as f32)
}

/// The bilinear mix of a row-major `plane` of width `w` at the source taps `(y0, y1, fy)`,
/// `(x0, x1, fx)` of [`source_taps`].
pub fn bilinear_sample(
    plane: &[f32],
    w: usize,
    (y0, y1, fy): (usize, usize, f32),
    (x0, x1, fx): (usize, usize, f32),
) -> f32 {
    let top = (1.0 - fx) * plane[y0 * w + x0] + fx * plane[y0 * w + x1];
    let bottom = (1.0 - fx) * plane[y1 * w + x0] + fx * plane[y1 * w + x1];
    (1.0 - fy) * top + fy * bottom
}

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

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    batch: u32,
    channels: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    out_c_total: u32,
    out_c_offset: u32,
    align_corners: u32,
    _pad: [u32; 3],
}

/// Prepares the resize of `input` into channels `offset..` of `output`.
pub fn resize_bilinear_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    spec: &ResizeSpec,
    output: &GpuTensor,
    offset: ChannelOffset,
) -> Result<PreparedDispatch, OpError> {
    let is = input.shape;
    let os = spec.output_shape(is)?;
    check_output(OP, os, output.shape, offset)?;
    let u = |v: usize| to_u32(OP, v);
    let params = Params {
        batch: u(is.n)?,
        channels: u(is.c)?,
        in_h: u(is.h)?,
        in_w: u(is.w)?,
        out_h: u(os.h)?,
        out_w: u(os.w)?,
        out_c_total: u(output.shape.c)?,
        out_c_offset: u(offset.0)?,
        align_corners: u32::from(spec.alignment == CornerAlignment::Corners),
        _pad: [0; 3],
    };
    PreparedDispatch::new(
        ctx,
        ShaderFamily::Resize,
        "resize_bilinear",
        &params,
        &[(1, &input.buffer), (2, &output.buffer)],
        os.len(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_match_pytorch_for_upsampling_by_two() {
        // PyTorch, align_corners=False, 2 -> 4: sources -0.25 (clamped 0), 0.25, 0.75, 1.25.
        let taps: Vec<_> =
            (0..4).map(|d| source_taps(d, 2, 4, CornerAlignment::HalfPixel)).collect();
        assert_eq!(taps, vec![(0, 1, 0.0), (0, 1, 0.25), (0, 1, 0.75), (1, 1, 0.25)]);
        // align_corners=True, 2 -> 3: sources 0, 0.5, 1.
        let taps: Vec<_> = (0..3).map(|d| source_taps(d, 2, 3, CornerAlignment::Corners)).collect();
        assert_eq!(taps, vec![(0, 1, 0.0), (0, 1, 0.5), (1, 1, 0.0)]);
    }

    #[test]
    fn upsampling_a_ramp_interpolates_it() {
        let input = Tensor::from_vec(Shape::new(1, 1, 1, 2), vec![0.0, 1.0]).unwrap();
        let spec = ResizeSpec { out_h: 1, out_w: 4, alignment: CornerAlignment::HalfPixel };
        let out = resize_bilinear_cpu(&input, &spec).unwrap();
        assert_eq!(out.data(), &[0.0, 0.25, 0.75, 1.0]);
    }
}
