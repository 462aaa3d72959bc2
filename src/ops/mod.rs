//! What every backend shares about the layer operations: their specifications (shapes,
//! parameters, the epilogue's activation), and the one check of each call's shapes. The
//! kernels themselves live with their backends (`backend::reference` holds the CPU twins,
//! `backend::native` the fast CPU kernels, `backend::wgpu` the WGSL dispatches).
//!
//! | module      | specification |
//! |-------------|---------------|
//! | `conv2d`    | [`conv2d::Conv2dSpec`] (stride, padding, dilation, groups, activation), weights, [`conv2d::check_call`] |
//! | `resize`    | [`resize::ResizeSpec`], the bilinear source taps |
//! | `pool`      | [`pool::MaxPoolSpec`] |
//! | `pointwise` | the shape check of elementwise ops |
//! | `peaks`     | [`peaks::PeakSearch`] (smoothing, threshold, suppression, top-k) and [`peaks::Peak`] |

pub mod conv2d;
pub mod peaks;
pub mod pointwise;
pub mod pool;
pub mod resize;

use thiserror::Error;

use crate::tensor::Shape;

/// Errors from building or running an operation.
#[derive(Debug, Error)]
pub enum OpError {
    /// A call's tensors do not have the shapes the op needs (input, output, offset, weights).
    #[error("{op}: {detail}")]
    Shape {
        /// The op, e.g. `conv2d`.
        op: &'static str,
        /// Which shapes disagree.
        detail: String,
    },
    /// The op's parameters cannot be used (e.g. a zero stride, padding over half the window).
    #[error("{op}: invalid parameters: {detail}")]
    Spec {
        /// The op, e.g. `max_pool2d`.
        op: &'static str,
        /// Which parameter is wrong.
        detail: String,
    },
}

/// Activation applied in a fused epilogue.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// Identity.
    #[default]
    None,
    /// max(x, 0).
    Relu,
    /// min(max(x, 0), 6).
    Relu6,
}

impl Activation {
    /// Applies the activation to one value.
    #[inline]
    pub fn apply(self, v: f32) -> f32 {
        match self {
            Self::None => v,
            Self::Relu => v.max(0.0),
            Self::Relu6 => v.clamp(0.0, 6.0),
        }
    }

    /// Applies the activation to every value of `values` (one loop per kind, so each vectorises;
    /// always inlined, so it vectorises as wide as its caller is compiled for).
    #[inline(always)]
    pub fn apply_slice(self, values: &mut [f32]) {
        match self {
            Self::None => {}
            Self::Relu => values.iter_mut().for_each(|v| *v = v.max(0.0)),
            Self::Relu6 => values.iter_mut().for_each(|v| *v = v.clamp(0.0, 6.0)),
        }
    }

    /// The code the shaders use.
    pub(crate) fn code(self) -> u32 {
        match self {
            Self::None => 0,
            Self::Relu => 1,
            Self::Relu6 => 2,
        }
    }
}

/// Where an operation writes: channels `[channel_offset, channel_offset + C)` of a tensor that
/// may be wider than the result (a concatenation target).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ChannelOffset(pub usize);

/// Checks that `out` can hold a result of `result` shape at `offset`.
pub(crate) fn check_output(
    op: &'static str,
    result: Shape,
    out: Shape,
    offset: ChannelOffset,
) -> Result<(), OpError> {
    if out.n != result.n || out.h != result.h || out.w != result.w || offset.0 + result.c > out.c {
        return Err(OpError::Shape {
            op,
            detail: format!(
                "a {result} result at channel offset {} does not fit an output of shape {out}",
                offset.0
            ),
        });
    }
    Ok(())
}

/// Converts a size to the u32 the shaders index with, or fails.
pub(crate) fn to_u32(op: &'static str, v: usize) -> Result<u32, OpError> {
    u32::try_from(v)
        .map_err(|_| OpError::Shape { op, detail: format!("size {v} exceeds u32 indexing") })
}
