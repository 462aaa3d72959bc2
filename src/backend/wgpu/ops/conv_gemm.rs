//! The implicit-GEMM convolution (wgpu backend): weights packed K-major and padded to the
//! layer's tiling, and the dispatch of one tile per workgroup. Shader: `shaders/conv_gemm.wgsl`;
//! tilings: `super::super::tiling`; which layers run here: `super::super::conv_kernel`.

use crate::backend::wgpu::kernel::Kernel;
use crate::backend::wgpu::params::wgsl_params;
use crate::backend::wgpu::{
    buffer_init, GemmTiling, GpuContext, GpuError, GpuPrecision, PreparedDispatch, ShaderFamily,
    TilingLimits,
};
use crate::ops::conv2d::Conv2dSpec;
use crate::ops::{to_u32, ChannelOffset};
use crate::tensor::Shape;

const OP: &str = "conv2d (gemm)";

/// A layer's weights in the GEMM's layout, with the tiling they are padded to.
#[derive(Clone)]
pub struct GemmWeights {
    /// The layout of [`pack_gemm_weights`].
    pub(crate) packed: wgpu::Buffer,
    /// The tiling the layer runs with (the packing's padding follows it).
    pub tiling: GemmTiling,
}

/// The reduction length `K = in x kh x kw` of an ungrouped layer.
pub fn reduction(spec: &Conv2dSpec) -> usize {
    spec.in_channels * spec.kernel.0 * spec.kernel.1
}

/// Packs ungrouped `[out, in, kh, kw]` weights K-major for `tiling`:
/// `[ceil(K / tk) * tk][ceil(N / tn) * tn]`, row `k = (ic * kh + ky) * kw + kx`, column the
/// output channel (so 4 consecutive columns are one vec4 of the shader), zeros in the padding.
pub fn pack_gemm_weights(spec: &Conv2dSpec, weight: &[f32], tiling: GemmTiling) -> Vec<f32> {
    let k = reduction(spec);
    let n = spec.out_channels;
    let (tk, tn) = (tiling.tk as usize, tiling.tn as usize);
    let (rows, cols) = (k.div_ceil(tk) * tk, n.div_ceil(tn) * tn);
    let mut packed = vec![0.0; rows * cols];
    for oc in 0..n {
        for r in 0..k {
            packed[r * cols + oc] = weight[oc * k + r];
        }
    }
    packed
}

impl GemmWeights {
    /// The GEMM form of an ungrouped layer for `ctx`'s limits, or `None` where no tiling fits
    /// them (the layer then runs the direct kernel).
    pub fn new(
        ctx: &GpuContext,
        spec: &Conv2dSpec,
        weight: &[f32],
        precision: GpuPrecision,
    ) -> Result<Option<Self>, GpuError> {
        let limits = TilingLimits::of(&ctx.limits);
        // The staged tiles hold `elem4`s: the precision's bytes per value.
        let bytes = precision.bytes() as u32;
        let Some(tiling) = GemmTiling::choose(spec.out_channels, reduction(spec), limits, bytes)
        else {
            return Ok(None);
        };
        let packed = pack_gemm_weights(spec, weight, tiling);
        let packed = buffer_init(ctx, "conv gemm weights", &packed, precision)?;
        Ok(Some(Self { packed, tiling }))
    }
}

wgsl_params! {
    /// Mirror of `struct Params` in `shaders/conv_gemm.wgsl`.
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
        pixels: u32,
        reduction: u32,
        n_quads: u32,
        m_tiles: u32,
        n_tiles: u32,
        activation: u32,
        has_residual: u32,
    }
}

/// The buffers of one GEMM convolution, at the shader's bindings 1 to 5.
pub(crate) struct GemmBuffers<'a> {
    pub input: &'a wgpu::Buffer,
    pub bias: &'a wgpu::Buffer,
    pub residual: Option<&'a wgpu::Buffer>,
    pub output: &'a wgpu::Buffer,
}

/// The shapes of one GEMM convolution: its input, its own output (the caller checked them:
/// `ops::conv2d::check_call`), and where that output lands in the tensor written.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GemmShapes {
    /// The input's shape.
    pub input: Shape,
    /// The convolution's own output shape.
    pub output: Shape,
    /// Channels of the tensor written.
    pub out_total: usize,
    /// The first of them the convolution writes.
    pub offset: ChannelOffset,
}

/// Prepares the GEMM convolution of `shapes.input` into channels `shapes.offset..` of an
/// output of `shapes.out_total` channels.
pub(crate) fn conv_gemm_dispatch(
    ctx: &GpuContext,
    spec: &Conv2dSpec,
    gemm: &GemmWeights,
    precision: GpuPrecision,
    shapes: GemmShapes,
    buffers: GemmBuffers<'_>,
) -> Result<PreparedDispatch, GpuError> {
    let GemmShapes { input: is, output: os, out_total, offset } = shapes;
    let u = |v: usize| to_u32(OP, v);
    let t = gemm.tiling;
    let pixels = os.n * os.h * os.w;
    let m_tiles = pixels.div_ceil(t.tm as usize);
    let n_tiles = os.c.div_ceil(t.tn as usize);
    let params = Params {
        batch: u(os.n)?,
        in_c: u(is.c)?,
        in_h: u(is.h)?,
        in_w: u(is.w)?,
        out_c: u(os.c)?,
        out_h: u(os.h)?,
        out_w: u(os.w)?,
        out_c_total: u(out_total)?,
        out_c_offset: u(offset.0)?,
        kernel_h: u(spec.kernel.0)?,
        kernel_w: u(spec.kernel.1)?,
        stride_y: u(spec.stride.0)?,
        stride_x: u(spec.stride.1)?,
        pad_y: u(spec.padding.0)?,
        pad_x: u(spec.padding.1)?,
        dil_y: u(spec.dilation.0)?,
        dil_x: u(spec.dilation.1)?,
        pixels: u(pixels)?,
        reduction: u(reduction(spec))?,
        n_quads: u(n_tiles * t.tn as usize / 4)?,
        m_tiles: u(m_tiles)?,
        n_tiles: u(n_tiles)?,
        activation: spec.activation.code(),
        has_residual: u32::from(buffers.residual.is_some()),
    };
    // The grid's tile count must itself fit a u32 index.
    u(m_tiles * n_tiles)?;
    // Without a residual the binding still needs a buffer; the bias is read-only, so it serves.
    let residual = buffers.residual.unwrap_or(buffers.bias);
    let bindings = [
        (1, buffers.input),
        (2, &gemm.packed),
        (3, buffers.bias),
        (4, residual),
        (5, buffers.output),
    ];
    let constants = t.constants();
    let kernel = Kernel {
        family: ShaderFamily::ConvGemm,
        precision,
        entry_point: "conv_gemm",
        constants: &constants,
    };
    PreparedDispatch::workgroups(ctx, kernel, &params, &bindings, (m_tiles * n_tiles) as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_is_k_major_and_padded_to_the_tiles() {
        // 2 inputs x 1 tap -> 3 outputs; tiles of 4 reduction rows x 4 columns.
        let spec = Conv2dSpec::new(2, 3, 1);
        let weight: Vec<f32> = (1..=6).map(|v| v as f32).collect(); // [oc][ic]
        let packed = pack_gemm_weights(&spec, &weight, GemmTiling { tm: 4, tn: 4, tk: 4 });
        #[rustfmt::skip]
        let expected = vec![
            1.0, 3.0, 5.0, 0.0,
            2.0, 4.0, 6.0, 0.0,
            0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0,
        ];
        assert_eq!(packed, expected);
        // A 3x3 layer: row (ic * 3 + ky) * 3 + kx holds tap (ky, kx) of input ic.
        let spec = Conv2dSpec::new(2, 1, 3);
        let weight: Vec<f32> = (0..18).map(|v| v as f32).collect();
        let packed = pack_gemm_weights(&spec, &weight, GemmTiling { tm: 4, tn: 4, tk: 8 });
        assert_eq!(packed.len(), 24 * 4);
        for r in 0..18 {
            assert_eq!(packed[r * 4], r as f32);
        }
    }

    #[test]
    fn params_match_the_wgsl_struct() {
        crate::backend::wgpu::params::assert_matches_wgsl(
            ShaderFamily::ConvGemm,
            &Params::layout(),
            std::mem::size_of::<Params>(),
        );
    }
}
