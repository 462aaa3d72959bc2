//! Softmax over channels, sigmoid, elementwise add. Shader: `shaders/pointwise.wgsl`.

use super::{to_u32, OpError, PreparedDispatch};
use crate::gpu::{GpuContext, GpuTensor, ShaderFamily};
use crate::tensor::Tensor;

/// CPU twin: softmax across the channels of every pixel.
pub fn softmax_channels_cpu(input: &Tensor) -> Tensor {
    let s = input.shape();
    let mut out = input.clone();
    for n in 0..s.n {
        for i in 0..s.plane() {
            let at = |c: usize| s.index(n, c, 0, 0) + i;
            let top = (0..s.c).map(|c| input.data()[at(c)]).fold(f32::MIN, f32::max);
            let sum: f32 = (0..s.c).map(|c| (input.data()[at(c)] - top).exp()).sum();
            for c in 0..s.c {
                out.data_mut()[at(c)] = (input.data()[at(c)] - top).exp() / sum;
            }
        }
    }
    out
}

/// CPU twin: logistic sigmoid of every value.
pub fn sigmoid_cpu(input: &Tensor) -> Tensor {
    let mut out = input.clone();
    out.data_mut().iter_mut().for_each(|v| *v = 1.0 / (1.0 + (-*v).exp()));
    out
}

/// CPU twin: elementwise sum of two tensors of one shape.
pub fn add_cpu(a: &Tensor, b: &Tensor) -> Result<Tensor, OpError> {
    check_same("add", a.shape(), b.shape())?;
    let mut out = a.clone();
    out.data_mut().iter_mut().zip(b.data()).for_each(|(x, y)| *x += y);
    Ok(out)
}

fn check_same(
    op: &'static str,
    a: crate::tensor::Shape,
    b: crate::tensor::Shape,
) -> Result<(), OpError> {
    if a != b {
        return Err(OpError::Shape { op, detail: format!("shapes {a} and {b} differ") });
    }
    Ok(())
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    batch: u32,
    channels: u32,
    plane: u32,
    len: u32,
}

impl Params {
    fn of(op: &'static str, t: &GpuTensor) -> Result<Self, OpError> {
        let s = t.shape;
        Ok(Self {
            batch: to_u32(op, s.n)?,
            channels: to_u32(op, s.c)?,
            plane: to_u32(op, s.plane())?,
            len: to_u32(op, s.len())?,
        })
    }
}

/// Prepares softmax over channels of `input` into `output` (same shape).
pub fn softmax_channels_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    output: &GpuTensor,
) -> Result<PreparedDispatch, OpError> {
    check_same("softmax_channels", input.shape, output.shape)?;
    let params = Params::of("softmax_channels", input)?;
    let n = input.shape.n * input.shape.plane();
    PreparedDispatch::new(
        ctx,
        ShaderFamily::Pointwise,
        "softmax_channels",
        &params,
        &[(1, &input.buffer), (3, &output.buffer)],
        n,
    )
}

/// Prepares the sigmoid of `input` into `output` (same shape).
pub fn sigmoid_gpu(
    ctx: &GpuContext,
    input: &GpuTensor,
    output: &GpuTensor,
) -> Result<PreparedDispatch, OpError> {
    check_same("sigmoid", input.shape, output.shape)?;
    let params = Params::of("sigmoid", input)?;
    PreparedDispatch::new(
        ctx,
        ShaderFamily::Pointwise,
        "sigmoid",
        &params,
        &[(1, &input.buffer), (3, &output.buffer)],
        input.shape.len(),
    )
}

/// Prepares `output = a + b` (all three of one shape).
pub fn add_gpu(
    ctx: &GpuContext,
    a: &GpuTensor,
    b: &GpuTensor,
    output: &GpuTensor,
) -> Result<PreparedDispatch, OpError> {
    check_same("add", a.shape, b.shape)?;
    check_same("add", a.shape, output.shape)?;
    let params = Params::of("add", a)?;
    let buffers = [(1, &a.buffer), (2, &b.buffer), (3, &output.buffer)];
    PreparedDispatch::new(ctx, ShaderFamily::Pointwise, "add", &params, &buffers, a.shape.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Shape;

    #[test]
    fn softmax_sums_to_one_and_keeps_order() {
        let t = Tensor::from_vec(Shape::new(1, 3, 1, 1), vec![1.0, 2.0, 9.0]).unwrap();
        let s = softmax_channels_cpu(&t);
        assert!((s.data().iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(s.data()[2] > 0.99 && s.data()[0] < s.data()[1]);
    }

    #[test]
    fn sigmoid_and_add() {
        let t = Tensor::from_vec(Shape::new(1, 1, 1, 2), vec![0.0, 100.0]).unwrap();
        assert_eq!(sigmoid_cpu(&t).data(), &[0.5, 1.0]);
        assert_eq!(add_cpu(&t, &t).unwrap().data(), &[0.0, 200.0]);
        assert!(add_cpu(&t, &Tensor::zeros(Shape::new(1, 1, 2, 1))).is_err());
    }
}
