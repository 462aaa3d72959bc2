//! Global average pooling, its broadcast back over a plane (ASPP image pooling), and max
//! pooling (ResNet stem). Shader: `shaders/pool.wgsl`.

use super::{check_output, to_u32, ChannelOffset, OpError, PreparedDispatch};
use crate::gpu::{GpuContext, GpuTensor, ShaderFamily};
use crate::tensor::{Shape, Tensor};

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

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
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
) -> Result<PreparedDispatch, OpError> {
    PreparedDispatch::new(
        ctx,
        ShaderFamily::Pool,
        entry,
        params,
        &[(1, &input.buffer), (2, &output.buffer)],
        invocations,
    )
}

/// CPU twin of global average pooling: `[N, C, H, W] -> [N, C, 1, 1]`.
pub fn global_avg_pool_cpu(input: &Tensor) -> Tensor {
    let s = input.shape();
    let mut out = Tensor::zeros(Shape::new(s.n, s.c, 1, 1));
    for n in 0..s.n {
        for c in 0..s.c {
            let sum: f32 = input.plane(n, c).iter().sum();
            out.data_mut()[n * s.c + c] = sum / s.plane().max(1) as f32;
        }
    }
    out
}

/// Prepares global average pooling into a `[N, C, 1, 1]` output.
pub fn global_avg_pool_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    output: &GpuTensor,
) -> Result<PreparedDispatch, OpError> {
    let s = input.shape;
    let result = Shape::new(s.n, s.c, 1, 1);
    if output.shape != result || s.plane() == 0 {
        return Err(OpError::Shape {
            op: "global_avg_pool",
            detail: format!("{s} pools into {result}, not {}", output.shape),
        });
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

/// CPU twin of the broadcast: `[N, C, 1, 1]` copied over every pixel of channels
/// `offset..offset + C` of `out`.
pub fn broadcast_plane_cpu_into(
    input: &Tensor,
    out: &mut Tensor,
    offset: ChannelOffset,
) -> Result<(), OpError> {
    let s = input.shape();
    let total = out.shape();
    if s.h != 1 || s.w != 1 {
        return Err(OpError::Shape {
            op: "broadcast_plane",
            detail: format!("input {s} is not [N, C, 1, 1]"),
        });
    }
    check_output("broadcast_plane", Shape::new(s.n, s.c, total.h, total.w), total, offset)?;
    for n in 0..s.n {
        for c in 0..s.c {
            let start = total.index(n, offset.0 + c, 0, 0);
            out.data_mut()[start..start + total.plane()].fill(input.at(n, c, 0, 0));
        }
    }
    Ok(())
}

/// Prepares the broadcast of a `[N, C, 1, 1]` input over channels `offset..` of `output`.
pub fn broadcast_plane_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    output: &GpuTensor,
    offset: ChannelOffset,
) -> Result<PreparedDispatch, OpError> {
    let s = input.shape;
    let result = Shape::new(s.n, s.c, output.shape.h, output.shape.w);
    if s.h != 1 || s.w != 1 {
        return Err(OpError::Shape {
            op: "broadcast_plane",
            detail: format!("input {s} is not [N, C, 1, 1]"),
        });
    }
    check_output("broadcast_plane", result, output.shape, offset)?;
    let params = Params::new("broadcast_plane", s, result, output.shape.c, offset)?;
    prepare(ctx, "broadcast_plane", &params, input, output, result.len())
}

/// CPU twin of max pooling, written into channels `offset..` of `out`.
pub fn max_pool2d_cpu_into(
    input: &Tensor,
    spec: &MaxPoolSpec,
    out: &mut Tensor,
    offset: ChannelOffset,
) -> Result<(), OpError> {
    let s = input.shape();
    let os = spec.output_shape(s)?;
    check_output("max_pool2d", os, out.shape(), offset)?;
    let total = out.shape();
    for n in 0..s.n {
        for c in 0..s.c {
            let plane = input.plane(n, c);
            for oy in 0..os.h {
                for ox in 0..os.w {
                    let mut best = f32::MIN;
                    for ky in 0..spec.kernel {
                        for kx in 0..spec.kernel {
                            let iy = (oy * spec.stride + ky) as isize - spec.padding as isize;
                            let ix = (ox * spec.stride + kx) as isize - spec.padding as isize;
                            if iy >= 0 && ix >= 0 && (iy as usize) < s.h && (ix as usize) < s.w {
                                best = best.max(plane[iy as usize * s.w + ix as usize]);
                            }
                        }
                    }
                    out.data_mut()[total.index(n, offset.0 + c, oy, ox)] = best;
                }
            }
        }
    }
    Ok(())
}

/// CPU twin of max pooling returning a new tensor.
pub fn max_pool2d_cpu(input: &Tensor, spec: &MaxPoolSpec) -> Result<Tensor, OpError> {
    let mut out = Tensor::zeros(spec.output_shape(input.shape())?);
    max_pool2d_cpu_into(input, spec, &mut out, ChannelOffset(0))?;
    Ok(out)
}

/// Prepares max pooling into channels `offset..` of `output`.
pub fn max_pool2d_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    spec: &MaxPoolSpec,
    output: &GpuTensor,
    offset: ChannelOffset,
) -> Result<PreparedDispatch, OpError> {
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
    fn max_pool_of_the_resnet_stem_halves_the_size() {
        let spec = MaxPoolSpec { kernel: 3, stride: 2, padding: 1 };
        assert_eq!(
            spec.output_shape(Shape::new(1, 4, 112, 112)).unwrap(),
            Shape::new(1, 4, 56, 56)
        );
        let input = Tensor::from_vec(Shape::new(1, 1, 2, 2), vec![1.0, -2.0, 3.0, 4.0]).unwrap();
        assert_eq!(max_pool2d_cpu(&input, &spec).unwrap().data(), &[4.0]);
    }

    #[test]
    fn average_then_broadcast_fills_the_plane() {
        let input = Tensor::from_vec(Shape::new(1, 1, 2, 2), vec![1.0, 2.0, 3.0, 6.0]).unwrap();
        let avg = global_avg_pool_cpu(&input);
        assert_eq!(avg.data(), &[3.0]);
        let mut out = Tensor::zeros(Shape::new(1, 2, 2, 3));
        broadcast_plane_cpu_into(&avg, &mut out, ChannelOffset(1)).unwrap();
        assert_eq!(&out.data()[..6], &[0.0; 6]);
        assert_eq!(&out.data()[6..], &[3.0; 6]);
    }
}
