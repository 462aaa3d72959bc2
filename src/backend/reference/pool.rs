//! CPU twins (the reference backend): Global average pooling, its broadcast back over a plane (ASPP image pooling), and max
//! pooling (ResNet stem). Shader: `shaders/pool.wgsl`.

use crate::ops::pool::MaxPoolSpec;
use crate::ops::{check_output, ChannelOffset, OpError};
use crate::tensor::{Shape, Tensor};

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

    /// Every window worked by hand on negative values, so a padding read as 0 (or a window one
    /// step off) changes the result; written at a channel offset into a wider output.
    #[test]
    fn max_pool_values_with_padding_on_negative_inputs() {
        let spec = MaxPoolSpec { kernel: 3, stride: 2, padding: 1 };
        #[rustfmt::skip]
        let values = vec![
            -9.0, -8.0, -7.0, -6.0, -5.0,
            -4.0, -3.0, -2.0, -1.0, -10.0,
            3.0, -20.0, -30.0, 2.0, -40.0,
            -50.0, -60.0, 1.0, -70.0, -80.0,
        ];
        let input = Tensor::from_vec(Shape::new(1, 1, 4, 5), values).unwrap();
        assert_eq!(
            max_pool2d_cpu(&input, &spec).unwrap().data(),
            &[-3.0, -1.0, -1.0, 3.0, 2.0, 2.0]
        );
        let mut wide = Tensor::from_vec(Shape::new(1, 2, 2, 3), vec![7.0; 12]).unwrap();
        max_pool2d_cpu_into(&input, &spec, &mut wide, ChannelOffset(1)).unwrap();
        assert_eq!(wide.data(), &[7.0, 7.0, 7.0, 7.0, 7.0, 7.0, -3.0, -1.0, -1.0, 3.0, 2.0, 2.0]);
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
