//! Global average pooling, its broadcast back over a plane (ASPP image pooling), and max
//! pooling (ResNet stem). Shader: `shaders/pool.wgsl`.

use super::OpError;
use crate::tensor::Shape;

/// A square max-pooling window; padding counts as -infinity, as in PyTorch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MaxPoolSpec {
    /// Window side.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Padding on each side (at most half the window, as PyTorch requires).
    pub padding: usize,
}

impl MaxPoolSpec {
    /// Output shape for `input`.
    pub fn output_shape(&self, input: Shape) -> Result<Shape, OpError> {
        let bad = |detail: String| Err(OpError::Spec { op: "max_pool2d", detail });
        if self.kernel == 0 || self.stride == 0 || 2 * self.padding > self.kernel {
            return bad(format!("invalid window {self:?}"));
        }
        if input.h + 2 * self.padding < self.kernel || input.w + 2 * self.padding < self.kernel {
            return bad(format!("input {input} is smaller than the window {self:?}"));
        }
        let extent = |s: usize| (s + 2 * self.padding - self.kernel) / self.stride + 1;
        Ok(Shape::new(input.n, input.c, extent(input.h), extent(input.w)))
    }
}
