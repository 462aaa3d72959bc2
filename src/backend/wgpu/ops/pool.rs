//! The WGSL kernels (wgpu backend): Global average pooling, its broadcast back over a plane (ASPP image pooling), and max
//! pooling (ResNet stem). Shader: `shaders/pool.wgsl`.

use crate::backend::wgpu::params::wgsl_params;
use crate::backend::wgpu::{
    common_precision, GpuContext, GpuError, GpuTensor, PreparedDispatch, ShaderFamily,
};
use crate::ops::pool::MaxPoolSpec;
use crate::ops::{check_output, to_u32, ChannelOffset, OpError};
use crate::tensor::Shape;

wgsl_params! {
    /// Mirror of `struct Params` in `shaders/pool.wgsl`.
    struct Params {
        batch: u32,
        channels: u32,
        in_h: u32,
        in_w: u32,
        out_h: u32,
        out_w: u32,
        out_c_total: u32,
        out_c_offset: u32,
        kernel: u32,
        stride: u32,
        pad: u32,
        _pad: u32,
    }
}

impl Params {
    fn new(
        op: &'static str,
        input: Shape,
        result: Shape,
        out_c_total: usize,
        offset: ChannelOffset,
    ) -> Result<Self, OpError> {
        let u = |v: usize| to_u32(op, v);
        Ok(Self {
            batch: u(input.n)?,
            channels: u(input.c)?,
            in_h: u(input.h)?,
            in_w: u(input.w)?,
            out_h: u(result.h)?,
            out_w: u(result.w)?,
            out_c_total: u(out_c_total)?,
            out_c_offset: u(offset.0)?,
            kernel: 0,
            stride: 0,
            pad: 0,
            _pad: 0,
        })
    }
}

fn prepare(
    ctx: &GpuContext,
    entry: &'static str,
    params: &Params,
    input: &GpuTensor,
    output: &GpuTensor,
    invocations: usize,
) -> Result<PreparedDispatch, GpuError> {
    let precision = common_precision(entry, &[input.precision, output.precision])?;
    PreparedDispatch::new(
        ctx,
        ShaderFamily::Pool,
        precision,
        entry,
        params,
        &[(1, &input.buffer), (2, &output.buffer)],
        invocations,
    )
}

/// Prepares global average pooling into a `[N, C, 1, 1]` output.
pub fn global_avg_pool_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    output: &GpuTensor,
) -> Result<PreparedDispatch, GpuError> {
    let s = input.shape;
    let result = Shape::new(s.n, s.c, 1, 1);
    if output.shape != result || s.plane() == 0 {
        return Err(OpError::Shape {
            op: "global_avg_pool",
            detail: format!("{s} pools into {result}, not {}", output.shape),
        }
        .into());
    }
    prepare(
        ctx,
        "global_avg_pool",
        &Params::new("global_avg_pool", s, result, s.c, ChannelOffset(0))?,
        input,
        output,
        s.n * s.c,
    )
}

/// Prepares the broadcast of a `[N, C, 1, 1]` input over channels `offset..` of `output`.
pub fn broadcast_plane_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    output: &GpuTensor,
    offset: ChannelOffset,
) -> Result<PreparedDispatch, GpuError> {
    let s = input.shape;
    let result = Shape::new(s.n, s.c, output.shape.h, output.shape.w);
    if s.h != 1 || s.w != 1 {
        return Err(OpError::Shape {
            op: "broadcast_plane",
            detail: format!("input {s} is not [N, C, 1, 1]"),
        }
        .into());
    }
    check_output("broadcast_plane", result, output.shape, offset)?;
    let params = Params::new("broadcast_plane", s, result, output.shape.c, offset)?;
    prepare(ctx, "broadcast_plane", &params, input, output, result.len())
}

/// Prepares max pooling into channels `offset..` of `output`.
pub fn max_pool2d_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    spec: &MaxPoolSpec,
    output: &GpuTensor,
    offset: ChannelOffset,
) -> Result<PreparedDispatch, GpuError> {
    let s = input.shape;
    let os = spec.output_shape(s)?;
    check_output("max_pool2d", os, output.shape, offset)?;
    let mut params = Params::new("max_pool2d", s, os, output.shape.c, offset)?;
    params.kernel = to_u32("max_pool2d", spec.kernel)?;
    params.stride = to_u32("max_pool2d", spec.stride)?;
    params.pad = to_u32("max_pool2d", spec.padding)?;
    prepare(ctx, "max_pool2d", &params, input, output, os.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_match_the_wgsl_struct() {
        crate::backend::wgpu::params::assert_matches_wgsl(
            crate::backend::wgpu::ShaderFamily::Pool,
            &Params::layout(),
            std::mem::size_of::<Params>(),
        );
    }
}
