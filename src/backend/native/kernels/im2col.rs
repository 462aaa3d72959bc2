//! The im2col matrix of a planar convolution: for a chunk of output pixels, every (input
//! channel, kernel tap) row of input values the pixels' sums read, zeros where a tap falls
//! into the padding. The strided and atrous layers multiply it ([`crate::backend::native::layers::pixel_chunks`]).

use std::ops::Range;

use crate::backend::native::for_each_chunk;
use crate::ops::conv2d::Conv2dSpec;
use crate::tensor::Shape;

/// Writes the im2col matrix of one group for output pixels `pixels` (row-major over the output
/// plane): rows (ic, ky, kx), one column per pixel.
pub(crate) fn im2col(
    input: &[f32],
    is: Shape,
    os: Shape,
    spec: &Conv2dSpec,
    first_channel: usize,
    pixels: Range<usize>,
    columns: &mut [f32],
) {
    let (kh, kw) = spec.kernel;
    let (sy, sx) = spec.stride;
    let (py, px) = spec.padding;
    let (dy, dx) = spec.dilation;
    let width = pixels.len();
    let fill_row = |(row, col): (usize, &mut [f32])| {
        let (icg, tap) = (row / (kh * kw), row % (kh * kw));
        let (ky, kx) = (tap / kw, tap % kw);
        let plane = &input[(first_channel + icg) * is.h * is.w..][..is.h * is.w];
        let mut p = pixels.start;
        while p < pixels.end {
            // One output row's stretch of the range.
            let (oy, ox0) = (p / os.w, p % os.w);
            let ox1 = os.w.min(ox0 + (pixels.end - p));
            let dst = &mut col[p - pixels.start..p - pixels.start + (ox1 - ox0)];
            let iy = (oy * sy + ky * dy) as isize - py as isize;
            if iy < 0 || iy >= is.h as isize {
                dst.fill(0.0);
            } else {
                let src = &plane[iy as usize * is.w..][..is.w];
                // Output columns whose input column ox * sx + shift lies inside the row: lo..hi.
                let shift = (kx * dx) as isize - px as isize;
                let lo =
                    (if shift < 0 { ((-shift) as usize).div_ceil(sx) } else { 0 }).clamp(ox0, ox1);
                let hi = ((is.w as isize - shift + sx as isize - 1) / sx as isize)
                    .clamp(lo as isize, ox1 as isize) as usize;
                dst[..lo - ox0].fill(0.0);
                dst[hi - ox0..].fill(0.0);
                let inside = &mut dst[lo - ox0..hi - ox0];
                if !inside.is_empty() {
                    let first = (lo as isize * sx as isize + shift) as usize;
                    if sx == 1 {
                        inside.copy_from_slice(&src[first..first + inside.len()]);
                    } else {
                        inside
                            .iter_mut()
                            .zip(src[first..].iter().step_by(sx))
                            .for_each(|(d, &s)| *d = s);
                    }
                }
            }
            p += ox1 - ox0;
        }
    };
    // Small matrices (the heads' windows at the peaks) cost more to share out than to write.
    let parallel = columns.len() >= IM2COL_PARALLEL_VALUES;
    for_each_chunk(columns, width, parallel, fill_row);
}

/// The im2col matrices from this many values up are written in parallel.
const IM2COL_PARALLEL_VALUES: usize = 1 << 16;
