//! The WGSL kernels (wgpu backend): Channel concatenation by copying into a channel offset. Shader: `shaders/concat.wgsl`.

use crate::backend::wgpu::params::wgsl_params;
use crate::backend::wgpu::{
    common_precision, GpuContext, GpuError, GpuTensor, PreparedDispatch, ShaderFamily,
};
use crate::ops::{check_output, to_u32, ChannelOffset};

const OP: &str = "copy_channels";

wgsl_params! {
    /// Mirror of `struct Params` in `shaders/concat.wgsl`.
    struct Params {
        batch: u32,
        channels: u32,
        plane: u32,
        out_c_total: u32,
        out_c_offset: u32,
        _pad: [u32; 3],
    }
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
    let precision = common_precision(OP, &[input.precision, output.precision])?;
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
        precision,
        OP,
        &params,
        &[(1, &input.buffer), (2, &output.buffer)],
        s.len(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_match_the_wgsl_struct() {
        crate::backend::wgpu::params::assert_matches_wgsl(
            crate::backend::wgpu::ShaderFamily::Concat,
            &Params::layout(),
            std::mem::size_of::<Params>(),
        );
    }
}
