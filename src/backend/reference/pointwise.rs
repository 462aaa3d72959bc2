//! CPU twins (the reference backend): Softmax over channels, sigmoid, elementwise add. Shader: `shaders/pointwise.wgsl`.

use crate::ops::pointwise::check_same;
use crate::ops::OpError;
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
