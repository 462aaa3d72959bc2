//! The WGSL kernels (wgpu backend): Softmax over channels, sigmoid, elementwise add. Shader: `shaders/pointwise.wgsl`.

use crate::backend::wgpu::params::wgsl_params;
use crate::backend::wgpu::{
    common_precision, GpuContext, GpuError, GpuTensor, PreparedDispatch, ShaderFamily,
};
use crate::ops::pointwise::check_same;
use crate::ops::{to_u32, OpError};

wgsl_params! {
    /// Mirror of `struct Params` in `shaders/pointwise.wgsl`.
    struct Params {
        batch: u32,
        channels: u32,
        plane: u32,
        len: u32,
    }
}

impl Params {
    fn of(op: &'static str, t: &GpuTensor) -> Result<Self, OpError> {
        let s = t.shape;
        Ok(Self {
            batch: to_u32(op, s.n)?,
            channels: to_u32(op, s.c)?,
            plane: to_u32(op, s.plane())?,
            len: to_u32(op, s.len())?,
        })
    }
}

/// Prepares softmax over channels of `input` into `output` (same shape).
pub fn softmax_channels_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    output: &GpuTensor,
) -> Result<PreparedDispatch, GpuError> {
    check_same("softmax_channels", input.shape, output.shape)?;
    let params = Params::of("softmax_channels", input)?;
    let precision = common_precision("softmax_channels", &[input.precision, output.precision])?;
    let n = input.shape.n * input.shape.plane();
    PreparedDispatch::new(
        ctx,
        ShaderFamily::Pointwise,
        precision,
        "softmax_channels",
        &params,
        &[(1, &input.buffer), (3, &output.buffer)],
        n,
    )
}

/// Prepares the sigmoid of `input` into `output` (same shape).
pub fn sigmoid_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    output: &GpuTensor,
) -> Result<PreparedDispatch, GpuError> {
    check_same("sigmoid", input.shape, output.shape)?;
    let params = Params::of("sigmoid", input)?;
    let precision = common_precision("sigmoid", &[input.precision, output.precision])?;
    PreparedDispatch::new(
        ctx,
        ShaderFamily::Pointwise,
        precision,
        "sigmoid",
        &params,
        &[(1, &input.buffer), (3, &output.buffer)],
        input.shape.len(),
    )
}

/// Prepares `output = a + b` (all three of one shape).
pub fn add_gpu(
    ctx: &GpuContext,
    a: &GpuTensor,
    b: &GpuTensor,
    output: &GpuTensor,
) -> Result<PreparedDispatch, GpuError> {
    check_same("add", a.shape, b.shape)?;
    check_same("add", a.shape, output.shape)?;
    let params = Params::of("add", a)?;
    let precision = common_precision("add", &[a.precision, b.precision, output.precision])?;
    let buffers = [(1, &a.buffer), (2, &b.buffer), (3, &output.buffer)];
    let family = ShaderFamily::Pointwise;
    PreparedDispatch::new(ctx, family, precision, "add", &params, &buffers, a.shape.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_match_the_wgsl_struct() {
        crate::backend::wgpu::params::assert_matches_wgsl(
            crate::backend::wgpu::ShaderFamily::Pointwise,
            &Params::layout(),
            std::mem::size_of::<Params>(),
        );
    }
}
