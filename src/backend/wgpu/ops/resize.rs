//! The WGSL kernels (wgpu backend): Bilinear resizing with PyTorch's `F.interpolate(mode="bilinear")` semantics, for both
//! `align_corners` settings. Shader: `shaders/resize.wgsl`.

use crate::backend::wgpu::params::wgsl_params;
use crate::backend::wgpu::{
    common_precision, GpuContext, GpuError, GpuTensor, PreparedDispatch, ShaderFamily,
};
use crate::ops::resize::{CornerAlignment, ResizeSpec};
use crate::ops::{check_output, to_u32, ChannelOffset};

const OP: &str = "resize_bilinear";

wgsl_params! {
    /// Mirror of `struct Params` in `shaders/resize.wgsl`.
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
}

/// Prepares the resize of `input` into channels `offset..` of `output`.
pub fn resize_bilinear_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    spec: &ResizeSpec,
    output: &GpuTensor,
    offset: ChannelOffset,
) -> Result<PreparedDispatch, GpuError> {
    let is = input.shape;
    let os = spec.output_shape(is)?;
    check_output(OP, os, output.shape, offset)?;
    let precision = common_precision(OP, &[input.precision, output.precision])?;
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
        precision,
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
    fn params_match_the_wgsl_struct() {
        crate::backend::wgpu::params::assert_matches_wgsl(
            crate::backend::wgpu::ShaderFamily::Resize,
            &Params::layout(),
            std::mem::size_of::<Params>(),
        );
    }
}
