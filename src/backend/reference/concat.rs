//! CPU twins (the reference backend): Channel concatenation by copying into a channel offset. Shader: `shaders/concat.wgsl`.

use crate::ops::{check_output, ChannelOffset, OpError};
use crate::tensor::{Shape, Tensor};

const OP: &str = "copy_channels";

/// CPU twin: copies `input` into channels `offset..offset + C` of `out`.
pub fn copy_channels_cpu_into(
    input: &Tensor,
    out: &mut Tensor,
    offset: ChannelOffset,
) -> Result<(), OpError> {
    let s = input.shape();
    check_output(OP, s, out.shape(), offset)?;
    let total = out.shape();
    for n in 0..s.n {
        for c in 0..s.c {
            let dst = total.index(n, offset.0 + c, 0, 0);
            out.data_mut()[dst..dst + s.plane()].copy_from_slice(input.plane(n, c));
        }
    }
    Ok(())
}

/// CPU twin: concatenates tensors along channels.
pub fn concat_cpu(parts: &[&Tensor]) -> Result<Tensor, OpError> {
    let first = parts
        .first()
        .ok_or(OpError::Spec { op: OP, detail: "nothing to concatenate".into() })?
        .shape();
    let channels = parts.iter().map(|p| p.shape().c).sum();
    let mut out = Tensor::zeros(Shape::new(first.n, channels, first.h, first.w));
    let mut offset = 0;
    for part in parts {
        copy_channels_cpu_into(part, &mut out, ChannelOffset(offset))?;
        offset += part.shape().c;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn concat_stacks_channels_in_order() {
        let a = Tensor::from_vec(Shape::new(1, 1, 1, 2), vec![1.0, 2.0]).unwrap();
        let b = Tensor::from_vec(Shape::new(1, 2, 1, 2), vec![3.0, 4.0, 5.0, 6.0]).unwrap();
        assert_eq!(concat_cpu(&[&a, &b]).unwrap().data(), &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert!(concat_cpu(&[&a, &Tensor::zeros(Shape::new(1, 1, 2, 2))]).is_err());
    }
}
