//! A broadcast into a channels-last image: one planar value per channel copied to every pixel
//! (the ASPP's pooled branch, written at its offset of the concatenation).

use super::{check_amx, fits_at_offset, ChannelsLast, OP};
use crate::backend::native::kernels::amx::to_bf16;
use crate::backend::native::runtime::team;
use crate::ops::OpError;
use crate::tensor::Tensor;

/// Pixels per parallel piece of a broadcast (a copy each: one per task would cost more to hand
/// out than to do).
const BROADCAST_PIXELS: usize = 256;

/// Copies the per-channel `values` (`[1, c, 1, 1]`, planar) to every pixel of channels
/// `offset..` of `out` (see [`fits_at_offset`]), rounded to bf16.
pub fn broadcast(values: &Tensor, out: &mut ChannelsLast, offset: usize) -> Result<(), OpError> {
    check_amx()?;
    let vs = values.shape();
    if (vs.n, vs.h, vs.w) != (1, 1, 1) || !fits_at_offset(offset, vs.c, out.channels) {
        return Err(OpError::Shape {
            op: OP,
            detail: format!("cannot broadcast {vs} into channels {offset}.. of {}", out.shape()),
        });
    }
    let pixel: Vec<u16> = values.data().iter().map(|&v| to_bf16(v)).collect();
    let (pixels, stride) = (out.pixels(), out.stride);
    team::for_each_chunk_mut(
        &mut out.values_to_write()[..pixels * stride],
        stride * BROADCAST_PIXELS,
        |(_, run)| {
            for p in run.chunks_exact_mut(stride) {
                p[offset..offset + pixel.len()].copy_from_slice(&pixel);
            }
        },
    );
    Ok(())
}
