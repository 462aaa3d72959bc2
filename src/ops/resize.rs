//! Bilinear resizing with PyTorch's `F.interpolate(mode="bilinear")` semantics, for both
//! `align_corners` settings. Shader: `shaders/resize.wgsl`.

use super::OpError;
use crate::tensor::Shape;

const OP: &str = "resize_bilinear";

/// How source coordinates are computed, as in PyTorch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum CornerAlignment {
    /// `align_corners=False`: pixel centres are mapped (`src = (dst + 0.5) * in/out - 0.5`).
    #[default]
    HalfPixel,
    /// `align_corners=True`: corner pixels are mapped onto each other.
    Corners,
}

/// Target size of a bilinear resize.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ResizeSpec {
    /// Output height.
    pub out_h: usize,
    /// Output width.
    pub out_w: usize,
    /// Coordinate mapping.
    pub alignment: CornerAlignment,
}

impl ResizeSpec {
    /// Output shape for `input`.
    pub fn output_shape(&self, input: Shape) -> Result<Shape, OpError> {
        if self.out_h == 0 || self.out_w == 0 || input.h == 0 || input.w == 0 {
            return Err(OpError::Spec {
                op: OP,
                detail: format!("cannot resize {input} to {}x{}", self.out_h, self.out_w),
            });
        }
        Ok(Shape::new(input.n, input.c, self.out_h, self.out_w))
    }
}

/// The two source indices and the weight of the second along one axis.
pub fn source_taps(
    dst: usize,
    in_size: usize,
    out_size: usize,
    alignment: CornerAlignment,
) -> (usize, usize, f32) {
    let src = match alignment {
        CornerAlignment::Corners => {
            let scale =
                if out_size > 1 { (in_size - 1) as f32 / (out_size - 1) as f32 } else { 0.0 };
            scale * dst as f32
        }
        CornerAlignment::HalfPixel => {
            let scale = in_size as f32 / out_size as f32;
            (scale * (dst as f32 + 0.5) - 0.5).max(0.0)
        }
    };
    let i0 = (src.floor() as usize).min(in_size - 1);
    let i1 = (i0 + 1).min(in_size - 1);
    (i0, i1, src - i0 as f32)
}

/// The bilinear mix of a row-major `plane` of width `w` at the source taps `(y0, y1, fy)`,
/// `(x0, x1, fx)` of [`source_taps`].
pub fn bilinear_sample(
    plane: &[f32],
    w: usize,
    (y0, y1, fy): (usize, usize, f32),
    (x0, x1, fx): (usize, usize, f32),
) -> f32 {
    let top = (1.0 - fx) * plane[y0 * w + x0] + fx * plane[y0 * w + x1];
    let bottom = (1.0 - fx) * plane[y1 * w + x0] + fx * plane[y1 * w + x1];
    (1.0 - fy) * top + fy * bottom
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::resize::CornerAlignment;

    #[test]
    fn taps_match_pytorch_for_upsampling_by_two() {
        // PyTorch, align_corners=False, 2 -> 4: sources -0.25 (clamped 0), 0.25, 0.75, 1.25.
        let taps: Vec<_> =
            (0..4).map(|d| source_taps(d, 2, 4, CornerAlignment::HalfPixel)).collect();
        assert_eq!(taps, vec![(0, 1, 0.0), (0, 1, 0.25), (0, 1, 0.75), (1, 1, 0.25)]);
        // align_corners=True, 2 -> 3: sources 0, 0.5, 1.
        let taps: Vec<_> = (0..3).map(|d| source_taps(d, 2, 3, CornerAlignment::Corners)).collect();
        assert_eq!(taps, vec![(0, 1, 0.0), (0, 1, 0.5), (1, 1, 0.0)]);
    }
}
