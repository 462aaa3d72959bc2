//! 2-D convolution with stride, padding, dilation and groups, and a fused epilogue
//! `out = act(conv(x) + bias + residual)`. Shader: `shaders/conv2d.wgsl`.

use super::{check_output, Activation, ChannelOffset, OpError};
use crate::tensor::Shape;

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
            || !self.in_channels.is_multiple_of(self.groups)
            || !self.out_channels.is_multiple_of(self.groups)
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

/// Output positions `0..out` along one axis whose tap at offset `tap * dilation - padding`
/// reads inside `0..input` (stride 1): the half-open range `(first, last)`, empty where the tap
/// never does.
pub fn tap_axis_range(
    out: usize,
    input: usize,
    tap: usize,
    dilation: usize,
    padding: usize,
) -> (usize, usize) {
    let shift = (tap * dilation) as isize - padding as isize;
    let first = (-shift).clamp(0, out as isize) as usize;
    let last = (input as isize - shift).clamp(first as isize, out as isize) as usize;
    (first, last)
}

/// The share of a stride-1 layer's (tap, output pixel) products, from `is` to `os`, that read
/// inside the input rather than its zero padding.
pub fn valid_tap_share(spec: &Conv2dSpec, is: Shape, os: Shape) -> f64 {
    let ((kh, kw), (py, px), (dy, dx)) = (spec.kernel, spec.padding, spec.dilation);
    let inside: usize = (0..kh * kw)
        .map(|t| {
            let (y0, y1) = tap_axis_range(os.h, is.h, t / kw, dy, py);
            let (x0, x1) = tap_axis_range(os.w, is.w, t % kw, dx, px);
            (y1 - y0) * (x1 - x0)
        })
        .sum();
    inside as f64 / (kh * kw * os.h * os.w).max(1) as f64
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
}
