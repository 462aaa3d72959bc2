//! Bilinear resize of a channels-last image: every output pixel mixes the whole channel runs
//! of its four source pixels, with the planar twin's arithmetic.

use super::{check_amx, fits_at_offset, ChannelsLast, OP};
use crate::backend::native::kernels::simd::{lanes, LANES};
use crate::backend::native::runtime::team;
use crate::ops::resize::{source_taps, ResizeSpec};
use crate::ops::OpError;

/// Bilinear resize of `input` into channels `offset..` of `out` (see [`fits_at_offset`]), with
/// the twin's arithmetic ([`crate::ops::resize::bilinear_sample`]) on whole channel runs.
pub fn resize_bilinear(
    input: &ChannelsLast,
    spec: &ResizeSpec,
    out: &mut ChannelsLast,
    offset: usize,
) -> Result<(), OpError> {
    check_amx()?;
    let os = spec.output_shape(input.shape())?;
    if (os.h, os.w) != (out.height, out.width)
        || !fits_at_offset(offset, input.channels, out.channels)
    {
        return Err(OpError::Shape {
            op: OP,
            detail: format!(
                "cannot resize {} into channels {offset}.. of {}",
                input.shape(),
                out.shape()
            ),
        });
    }
    let xs: Vec<_> = (0..os.w).map(|x| source_taps(x, input.width, os.w, spec.alignment)).collect();
    let ys: Vec<_> =
        (0..os.h).map(|y| source_taps(y, input.height, os.h, spec.alignment)).collect();
    let out_stride = out.stride;
    let rows = &mut out.values_to_write()[..os.h * os.w * out_stride];
    team::for_each_chunk_mut(rows, os.w * out_stride, |(y, row)| {
        let (y0, y1, fy) = ys[y];
        for (pixel, &(x0, x1, fx)) in row.chunks_exact_mut(out_stride).zip(&xs) {
            let at =
                |y: usize, x: usize| input.data[(y * input.width + x) * input.stride..].as_ptr();
            // SAFETY: AMX (so AVX-512) checked; four whole runs of the input's stride, and the
            // run at `offset` of the output pixel (fits_at_offset).
            unsafe {
                mix_runs(
                    [at(y0, x0), at(y0, x1), at(y1, x0), at(y1, x1)],
                    fx,
                    fy,
                    input.stride,
                    pixel[offset..].as_mut_ptr(),
                )
            };
        }
    });
    Ok(())
}

/// `out = (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d)` over `len` channels.
///
/// # Safety
/// AVX-512 present; the four runs readable and `out` writable for `len` values.
#[cfg_attr(
    target_arch = "x86_64",
    target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bf16,avx2,fma")
)]
unsafe fn mix_runs([a, b, c, d]: [*const u16; 4], fx: f32, fy: f32, len: usize, out: *mut u16) {
    // SAFETY: the caller's.
    unsafe {
        let (fx, gx, fy, gy) =
            (lanes::splat(fx), lanes::splat(1.0 - fx), lanes::splat(fy), lanes::splat(1.0 - fy));
        let mix = |c0: usize| {
            let top = lanes::add(
                lanes::mul(gx, lanes::load_bf16(a.add(c0))),
                lanes::mul(fx, lanes::load_bf16(b.add(c0))),
            );
            let bottom = lanes::add(
                lanes::mul(gx, lanes::load_bf16(c.add(c0))),
                lanes::mul(fx, lanes::load_bf16(d.add(c0))),
            );
            lanes::add(lanes::mul(gy, top), lanes::mul(fy, bottom))
        };
        for c0 in (0..len).step_by(2 * LANES) {
            lanes::store_bf16x2(out.add(c0), mix(c0), mix(c0 + LANES));
        }
    }
}
