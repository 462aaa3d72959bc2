//! The WGSL kernels (wgpu backend): 2-D convolution with stride, padding, dilation and groups, and a fused epilogue
//! `out = act(conv(x) + bias + residual)`. Shaders: `shaders/conv2d.wgsl` (direct and
//! depthwise) and `shaders/conv_gemm.wgsl` (implicit GEMM, `super::conv_gemm`); which one runs a
//! layer is [`ConvKernel::of`]'s rule, fixed when the weights are uploaded.

use super::conv_gemm::{conv_gemm_dispatch, GemmBuffers, GemmShapes, GemmWeights};
use crate::backend::wgpu::params::wgsl_params;
use crate::backend::wgpu::{
    buffer_init, common_precision, ConvKernel, ConvMode, GpuContext, GpuError, GpuPrecision,
    GpuTensor, PreparedDispatch, ShaderFamily,
};
use crate::ops::conv2d::{check_call, Conv2dSpec, Conv2dWeights};
use crate::ops::{to_u32, ChannelOffset};

const OP: &str = "conv2d";

/// Convolution weights on the device, stored in the precision of the tensors they convolve
/// (cloning shares the buffers): always packed in vec4 lanes of 4 output channels (the direct
/// kernels' layout, which the detector's heads at the peaks read too), and for a layer that runs
/// as a GEMM also in the GEMM's K-major layout.
#[derive(Clone)]
pub struct GpuConv2dWeights {
    spec: Conv2dSpec,
    packed: wgpu::Buffer,
    bias: wgpu::Buffer,
    precision: GpuPrecision,
    kernel: ConvKernel,
    gemm: Option<GemmWeights>,
}

/// Output channels a block of the blocked kernel covers (one vec4 lane each).
const LANES: usize = 4;

/// Packs `[out, in/g, kh, kw]` weights into the layout the shader reads (see conv2d.wgsl).
fn pack_weights(spec: &Conv2dSpec, weight: &[f32]) -> Vec<f32> {
    let (kh, kw) = spec.kernel;
    let taps = kh * kw;
    if spec.is_depthwise() {
        let blocks = spec.out_channels.div_ceil(LANES);
        let mut packed = vec![0.0; blocks * taps * LANES];
        for c in 0..spec.out_channels {
            for t in 0..taps {
                packed[((c / LANES) * taps + t) * LANES + c % LANES] = weight[c * taps + t];
            }
        }
        return packed;
    }
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    let bpg = opg.div_ceil(LANES);
    let mut packed = vec![0.0; spec.groups * bpg * ipg * taps * LANES];
    for oc in 0..spec.out_channels {
        let (g, within) = (oc / opg, oc % opg);
        let block = g * bpg + within / LANES;
        for ic in 0..ipg {
            for t in 0..taps {
                packed[((block * ipg + ic) * taps + t) * LANES + within % LANES] =
                    weight[(oc * ipg + ic) * taps + t];
            }
        }
    }
    packed
}

impl GpuConv2dWeights {
    /// Packs `weights` for `spec` and uploads them in `precision`, for the kernel
    /// [`ConvKernel::of`] gives the layer under [`ConvMode::Auto`].
    pub fn new(
        ctx: &GpuContext,
        spec: Conv2dSpec,
        weights: &Conv2dWeights,
        precision: GpuPrecision,
    ) -> Result<Self, GpuError> {
        Self::with_mode(ctx, spec, weights, precision, ConvMode::Auto)
    }

    /// Packs `weights` for `spec` and uploads them in `precision`, for the kernel
    /// [`ConvKernel::of`] gives the layer under `mode` (the direct kernel where it says GEMM
    /// but no tiling fits the adapter's limits).
    pub fn with_mode(
        ctx: &GpuContext,
        spec: Conv2dSpec,
        weights: &Conv2dWeights,
        precision: GpuPrecision,
        mode: ConvMode,
    ) -> Result<Self, GpuError> {
        spec.validate()?;
        weights.check(&spec)?;
        let packed = pack_weights(&spec, &weights.weight);
        let packed = buffer_init(ctx, "conv weights", &packed, precision)?;
        let bias = buffer_init(ctx, "conv bias", &weights.bias, precision)?;
        let mut kernel = ConvKernel::of(&spec, mode);
        let gemm = match kernel {
            ConvKernel::Gemm => GemmWeights::new(ctx, &spec, &weights.weight, precision)?,
            _ => None,
        };
        if kernel == ConvKernel::Gemm && gemm.is_none() {
            kernel = ConvKernel::Direct;
        }
        Ok(Self { spec, packed, bias, precision, kernel, gemm })
    }

    /// The kernel the layer runs.
    pub fn kernel(&self) -> ConvKernel {
        self.kernel
    }

    /// The GEMM's tiling, for a layer that runs as a GEMM.
    pub fn tiling(&self) -> Option<crate::backend::wgpu::GemmTiling> {
        self.gemm.as_ref().map(|g| g.tiling)
    }

    /// The layer's spec.
    pub fn spec(&self) -> &Conv2dSpec {
        &self.spec
    }

    /// The packed weights (the layout of `pack_weights`; for an ungrouped layer
    /// `[ceil(out / 4)][in][kh][kw]` x vec4 of 4 output channels).
    pub(crate) fn packed(&self) -> &wgpu::Buffer {
        &self.packed
    }

    /// The biases, one per output channel.
    pub(crate) fn bias(&self) -> &wgpu::Buffer {
        &self.bias
    }

    /// The precision the weights are stored in.
    pub fn precision(&self) -> GpuPrecision {
        self.precision
    }
}

wgsl_params! {
    /// Mirror of `struct Params` in `shaders/conv2d.wgsl`.
    struct Params {
        batch: u32,
        in_c: u32,
        in_h: u32,
        in_w: u32,
        out_c: u32,
        out_h: u32,
        out_w: u32,
        out_c_total: u32,
        out_c_offset: u32,
        kernel_h: u32,
        kernel_w: u32,
        stride_y: u32,
        stride_x: u32,
        pad_y: u32,
        pad_x: u32,
        dil_y: u32,
        dil_x: u32,
        groups: u32,
        in_per_group: u32,
        out_per_group: u32,
        blocks_per_group: u32,
        x_blocks: u32,
        activation: u32,
        has_residual: u32,
    }
}

/// Prepares the convolution of `input` into channels `offset..` of `output` on the GPU.
pub fn conv2d_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    weights: &GpuConv2dWeights,
    residual: Option<&GpuTensor>,
    output: &GpuTensor,
    offset: ChannelOffset,
) -> Result<PreparedDispatch, GpuError> {
    let spec = &weights.spec;
    let is = input.shape;
    let os = check_call(spec, is, None, residual.map(|r| r.shape), output.shape, offset)?;
    let mut precisions = vec![input.precision, weights.precision, output.precision];
    precisions.extend(residual.map(|r| r.precision));
    let precision = common_precision(OP, &precisions)?;
    if let Some(gemm) = &weights.gemm {
        let buffers = GemmBuffers {
            input: &input.buffer,
            bias: &weights.bias,
            residual: residual.map(|r| &r.buffer),
            output: &output.buffer,
        };
        let shapes = GemmShapes { input: is, output: os, out_total: output.shape.c, offset };
        return conv_gemm_dispatch(ctx, spec, gemm, precision, shapes, buffers);
    }
    let u = |v: usize| to_u32(OP, v);
    let x_blocks = os.w.div_ceil(LANES);
    let bpg = if spec.is_depthwise() { 1 } else { spec.out_per_group().div_ceil(LANES) };
    let params = Params {
        batch: u(os.n)?,
        in_c: u(is.c)?,
        in_h: u(is.h)?,
        in_w: u(is.w)?,
        out_c: u(os.c)?,
        out_h: u(os.h)?,
        out_w: u(os.w)?,
        out_c_total: u(output.shape.c)?,
        out_c_offset: u(offset.0)?,
        kernel_h: u(spec.kernel.0)?,
        kernel_w: u(spec.kernel.1)?,
        stride_y: u(spec.stride.0)?,
        stride_x: u(spec.stride.1)?,
        pad_y: u(spec.padding.0)?,
        pad_x: u(spec.padding.1)?,
        dil_y: u(spec.dilation.0)?,
        dil_x: u(spec.dilation.1)?,
        groups: u(spec.groups)?,
        in_per_group: u(spec.in_per_group())?,
        out_per_group: u(spec.out_per_group())?,
        blocks_per_group: u(bpg)?,
        x_blocks: u(x_blocks)?,
        activation: spec.activation.code(),
        has_residual: u32::from(residual.is_some()),
    };
    // Without a residual the binding still needs a buffer; the bias is read-only, so it serves.
    let residual_buffer = residual.map_or(&weights.bias, |r| &r.buffer);
    let buffers = [
        (1, &input.buffer),
        (2, &weights.packed),
        (3, &weights.bias),
        (4, residual_buffer),
        (5, &output.buffer),
    ];
    let (entry, invocations) = if spec.is_depthwise() {
        ("conv2d_depthwise", os.n * os.c * os.h * x_blocks)
    } else {
        ("conv2d_blocked", os.n * spec.groups * bpg * os.h * x_blocks)
    };
    let family = ShaderFamily::Conv2d;
    PreparedDispatch::new(ctx, family, precision, entry, &params, &buffers, invocations)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_puts_each_output_channel_in_its_lane() {
        let spec = Conv2dSpec::new(2, 6, 1).groups(2);
        let weight: Vec<f32> = (0..6).map(|v| v as f32).collect();
        let packed = pack_weights(&spec, &weight);
        // 2 groups x 1 block x 1 input x 1 tap x 4 lanes; group 1 starts at block 1.
        assert_eq!(packed, vec![0.0, 1.0, 2.0, 0.0, 3.0, 4.0, 5.0, 0.0]);
    }

    #[test]
    fn params_match_the_wgsl_struct() {
        crate::backend::wgpu::params::assert_matches_wgsl(
            crate::backend::wgpu::ShaderFamily::Conv2d,
            &Params::layout(),
            std::mem::size_of::<Params>(),
        );
    }
}
