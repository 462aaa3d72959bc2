//! The WGSL kernels (wgpu backend): Channel concatenation by copying into a channel offset. Shader: `shaders/concat.wgsl`.

use crate::backend::wgpu::{GpuContext, GpuError, GpuTensor, PreparedDispatch, ShaderFamily};
use crate::ops::{check_output, to_u32, ChannelOffset};

const OP: &str = "copy_channels";

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    batch: u32,
    channels: u32,
    plane: u32,
    out_c_total: u32,
    out_c_offset: u32,
    _pad: [u32; 3],
}

/// Prepares the copy of `input` into channels `offset..` of `output`.
pub fn copy_channels_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    output: &GpuTensor,
    offset: ChannelOffset,
) -> Result<PreparedDispatch, GpuError> {
    let s = input.shape;
    check_output(OP, s, output.shape, offset)?;
    let params = Params {
        batch: to_u32(OP, s.n)?,
        channels: to_u32(OP, s.c)?,
        plane: to_u32(OP, s.plane())?,
        out_c_total: to_u32(OP, output.shape.c)?,
        out_c_offset: to_u32(OP, offset.0)?,
        _pad: [0; 3],
    };
    PreparedDispatch::new(
        ctx,
        ShaderFamily::Concat,
        OP,
        &params,
        &[(1, &input.buffer), (2, &output.buffer)],
        s.len(),
    )
}
