//! 2-D convolution with stride, padding, dilation and groups, and a fused epilogue
//! `out = act(conv(x) + bias + residual)`. Shader: `shaders/conv2d.wgsl`.

use super::{check_output, to_u32, Activation, ChannelOffset, OpError, PreparedDispatch};
use crate::gpu::buffer_init;
use crate::gpu::{GpuContext, GpuTensor, ShaderFamily};
use crate::tensor::{Shape, Tensor};

const OP: &str = "conv2d";

/// Shape and epilogue of a convolution layer. Pairs are (vertical, horizontal).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Conv2dSpec {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Kernel height and width.
    pub kernel: (usize, usize),
    /// Stride.
    pub stride: (usize, usize),
    /// Zero padding on each side.
    pub padding: (usize, usize),
    /// Dilation (atrous rate).
    pub dilation: (usize, usize),
    /// Groups: 1 is a dense convolution, `in_channels` a depthwise one.
    pub groups: usize,
    /// Activation of the epilogue.
    pub activation: Activation,
}

impl Conv2dSpec {
    /// A dense, stride-1 convolution with a square kernel and no padding or activation.
    pub fn new(in_channels: usize, out_channels: usize, kernel: usize) -> Self {
        Self {
            in_channels,
            out_channels,
            kernel: (kernel, kernel),
            stride: (1, 1),
            padding: (0, 0),
            dilation: (1, 1),
            groups: 1,
            activation: Activation::None,
        }
    }

    /// Sets a square stride.
    pub fn stride(mut self, s: usize) -> Self {
        self.stride = (s, s);
        self
    }

    /// Sets square padding.
    pub fn padding(mut self, p: usize) -> Self {
        self.padding = (p, p);
        self
    }

    /// Sets a square dilation.
    pub fn dilation(mut self, d: usize) -> Self {
        self.dilation = (d, d);
        self
    }

    /// Sets the number of groups.
    pub fn groups(mut self, g: usize) -> Self {
        self.groups = g;
        self
    }

    /// Sets the activation.
    pub fn activation(mut self, a: Activation) -> Self {
        self.activation = a;
        self
    }

    /// True when every group has one input and one output channel.
    pub fn is_depthwise(&self) -> bool {
        self.groups == self.in_channels && self.groups == self.out_channels
    }

    /// Input channels per group.
    pub fn in_per_group(&self) -> usize {
        self.in_channels / self.groups
    }

    /// Output channels per group.
    pub fn out_per_group(&self) -> usize {
        self.out_channels / self.groups
    }

    /// Number of weight values: out * in/groups * kh * kw.
    pub fn weight_len(&self) -> usize {
        self.out_channels * self.in_per_group() * self.kernel.0 * self.kernel.1
    }

    /// Multiply-accumulates for one input of `input` shape.
    pub fn macs(&self, input: Shape) -> Result<u64, OpError> {
        let out = self.output_shape(input)?;
        Ok(out.len() as u64 * (self.in_per_group() * self.kernel.0 * self.kernel.1) as u64)
    }

    /// Checks the parameters on their own.
    pub fn validate(&self) -> Result<(), OpError> {
        let bad = |detail: String| Err(OpError::Spec { op: OP, detail });
        let (kh, kw) = self.kernel;
        if self.in_channels == 0 || self.out_channels == 0 || kh == 0 || kw == 0 {
            return bad(format!("channels and kernel must be positive (spec {self:?})"));
        }
        if self.stride.0 == 0 || self.stride.1 == 0 || self.dilation.0 == 0 || self.dilation.1 == 0
        {
            return bad(format!("stride and dilation must be positive (spec {self:?})"));
        }
        if self.groups == 0
            || self.in_channels % self.groups != 0
            || self.out_channels % self.groups != 0
        {
            return bad(format!(
                "groups {} must divide in_channels {} and out_channels {}",
                self.groups, self.in_channels, self.out_channels
            ));
        }
        Ok(())
    }

    /// Output shape for an input of `input` shape.
    pub fn output_shape(&self, input: Shape) -> Result<Shape, OpError> {
        self.validate()?;
        if input.c != self.in_channels {
            return Err(OpError::Shape {
                op: OP,
                detail: format!("expects {} input channels, got {input}", self.in_channels),
            });
        }
        let extent = |size: usize, k: usize, s: usize, p: usize, d: usize| {
            let span = d * (k - 1) + 1;
            (size + 2 * p >= span).then(|| (size + 2 * p - span) / s + 1)
        };
        let h = extent(input.h, self.kernel.0, self.stride.0, self.padding.0, self.dilation.0);
        let w = extent(input.w, self.kernel.1, self.stride.1, self.padding.1, self.dilation.1);
        match (h, w) {
            (Some(h), Some(w)) => Ok(Shape::new(input.n, self.out_channels, h, w)),
            _ => Err(OpError::Shape {
                op: OP,
                detail: format!("input {input} is smaller than the dilated kernel of {self:?}"),
            }),
        }
    }
}

/// Weights of a convolution: `weight` is `[out, in/groups, kh, kw]`, `bias` is `[out]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Conv2dWeights {
    /// Kernel values, `[out, in/groups, kh, kw]` row-major.
    pub weight: Vec<f32>,
    /// One bias per output channel.
    pub bias: Vec<f32>,
}

impl Conv2dWeights {
    /// Checks the weight and bias lengths against `spec`.
    pub fn check(&self, spec: &Conv2dSpec) -> Result<(), OpError> {
        if self.weight.len() != spec.weight_len() || self.bias.len() != spec.out_channels {
            return Err(OpError::Shape {
                op: OP,
                detail: format!(
                    "weights hold {} kernel values and {} biases; the spec needs {} and {}",
                    self.weight.len(),
                    self.bias.len(),
                    spec.weight_len(),
                    spec.out_channels
                ),
            });
        }
        Ok(())
    }
}

/// Checks one convolution call (input, weights when given, residual, output slot) and returns
/// the result's shape. Shared by the twin, the GPU kernel and the native backend.
pub fn check_call(
    spec: &Conv2dSpec,
    input: Shape,
    weights: Option<&Conv2dWeights>,
    residual: Option<Shape>,
    out: Shape,
    offset: ChannelOffset,
) -> Result<Shape, OpError> {
    let result = spec.output_shape(input)?;
    if let Some(w) = weights {
        w.check(spec)?;
    }
    match residual {
        Some(r) if r != result => {
            return Err(OpError::Shape {
                op: OP,
                detail: format!("residual {r} does not match the result {result}"),
            });
        }
        _ => {}
    }
    check_output(OP, result, out, offset)?;
    Ok(result)
}

/// CPU twin: the convolution computed directly from its definition, written into channels
/// `offset..` of `out`.
pub fn conv2d_cpu_into(
    input: &Tensor,
    weights: &Conv2dWeights,
    spec: &Conv2dSpec,
    residual: Option<&Tensor>,
    out: &mut Tensor,
    offset: ChannelOffset,
) -> Result<(), OpError> {
    let is = input.shape();
    let os = check_call(spec, is, Some(weights), residual.map(Tensor::shape), out.shape(), offset)?;
    let (kh, kw) = spec.kernel;
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    let total = out.shape();
    let mut row = vec![0.0f32; os.w];
    for n in 0..os.n {
        for oc in 0..os.c {
            let g = oc / opg;
            for oy in 0..os.h {
                row.fill(weights.bias[oc]);
                for icg in 0..ipg {
                    let ic = g * ipg + icg;
                    for ky in 0..kh {
                        let iy = (oy * spec.stride.0 + ky * spec.dilation.0) as isize
                            - spec.padding.0 as isize;
                        if iy < 0 || iy >= is.h as isize {
                            continue;
                        }
                        let in_row =
                            &input.plane(n, ic)[iy as usize * is.w..(iy as usize + 1) * is.w];
                        for kx in 0..kw {
                            let w = weights.weight[((oc * ipg + icg) * kh + ky) * kw + kx];
                            for (ox, acc) in row.iter_mut().enumerate() {
                                let ix = (ox * spec.stride.1 + kx * spec.dilation.1) as isize
                                    - spec.padding.1 as isize;
                                if ix >= 0 && (ix as usize) < is.w {
                                    *acc += w * in_row[ix as usize];
                                }
                            }
                        }
                    }
                }
                let dst = total.index(n, offset.0 + oc, oy, 0);
                for (ox, acc) in row.iter().enumerate() {
                    let r = residual.map_or(0.0, |r| r.at(n, oc, oy, ox));
                    out.data_mut()[dst + ox] = spec.activation.apply(acc + r);
                }
            }
        }
    }
    Ok(())
}

/// CPU twin returning a new tensor.
pub fn conv2d_cpu(
    input: &Tensor,
    weights: &Conv2dWeights,
    spec: &Conv2dSpec,
    residual: Option<&Tensor>,
) -> Result<Tensor, OpError> {
    let mut out = Tensor::zeros(spec.output_shape(input.shape())?);
    conv2d_cpu_into(input, weights, spec, residual, &mut out, ChannelOffset(0))?;
    Ok(out)
}

/// Convolution weights on the device, packed in vec4 lanes of 4 output channels.
pub struct GpuConv2dWeights {
    spec: Conv2dSpec,
    packed: wgpu::Buffer,
    bias: wgpu::Buffer,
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
    /// Uploads and packs `weights` for `spec`.
    pub fn new(
        ctx: &GpuContext,
        spec: Conv2dSpec,
        weights: &Conv2dWeights,
    ) -> Result<Self, OpError> {
        spec.validate()?;
        weights.check(&spec)?;
        let packed = buffer_init(ctx, "conv weights", &pack_weights(&spec, &weights.weight))?;
        let bias = buffer_init(ctx, "conv bias", &weights.bias)?;
        Ok(Self { spec, packed, bias })
    }

    /// The layer's spec.
    pub fn spec(&self) -> &Conv2dSpec {
        &self.spec
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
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

/// Prepares the convolution of `input` into channels `offset..` of `output` on the GPU.
pub fn conv2d_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    weights: &GpuConv2dWeights,
    residual: Option<&GpuTensor>,
    output: &GpuTensor,
    offset: ChannelOffset,
) -> Result<PreparedDispatch, OpError> {
    let spec = &weights.spec;
    let is = input.shape;
    let os = check_call(spec, is, None, residual.map(|r| r.shape), output.shape, offset)?;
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
    PreparedDispatch::new(ctx, ShaderFamily::Conv2d, entry, &params, &buffers, invocations)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_shape_follows_pytorch_formula() {
        let spec = Conv2dSpec::new(8, 16, 3).stride(2).padding(6).dilation(6);
        // (17 + 12 - 12 - 1) / 2 + 1 = 9
        assert_eq!(spec.output_shape(Shape::new(1, 8, 17, 17)).unwrap(), Shape::new(1, 16, 9, 9));
        assert!(Conv2dSpec::new(8, 16, 3)
            .dilation(4)
            .output_shape(Shape::new(1, 8, 5, 5))
            .is_err());
        assert!(Conv2dSpec::new(6, 4, 1).groups(4).validate().is_err());
    }

    #[test]
    fn cpu_twin_matches_a_hand_computed_case() {
        // 1 channel 3x3 input, 2x2 kernel of ones, bias 1, ReLU, residual -10 at (0,0).
        let input =
            Tensor::from_vec(Shape::new(1, 1, 3, 3), (1..=9).map(|v| v as f32).collect()).unwrap();
        let spec = Conv2dSpec::new(1, 1, 2).activation(Activation::Relu);
        let weights = Conv2dWeights { weight: vec![1.0; 4], bias: vec![1.0] };
        let residual =
            Tensor::from_vec(Shape::new(1, 1, 2, 2), vec![-30.0, 0.0, 0.0, 0.0]).unwrap();
        let out = conv2d_cpu(&input, &weights, &spec, Some(&residual)).unwrap();
        assert_eq!(out.data(), &[0.0, 17.0, 25.0, 29.0]);
    }

    #[test]
    fn packing_puts_each_output_channel_in_its_lane() {
        let spec = Conv2dSpec::new(2, 6, 1).groups(2);
        let weight: Vec<f32> = (0..6).map(|v| v as f32).collect();
        let packed = pack_weights(&spec, &weight);
        // 2 groups x 1 block x 1 input x 1 tap x 4 lanes; group 1 starts at block 1.
        assert_eq!(packed, vec![0.0, 1.0, 2.0, 0.0, 3.0, 4.0, 5.0, 0.0]);
    }
}
