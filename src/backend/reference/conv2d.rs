//! CPU twins (the reference backend): 2-D convolution with stride, padding, dilation and groups, and a fused epilogue
//! `out = act(conv(x) + bias + residual)`. Shader: `shaders/conv2d.wgsl`.

use crate::ops::conv2d::{check_call, Conv2dSpec, Conv2dWeights};
use crate::ops::{ChannelOffset, OpError};
use crate::tensor::Tensor;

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::Activation;
    use crate::tensor::Shape;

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
}
