//! Dilated stride-1 convolutions on small maps (the ASPP's atrous 3x3), each kernel tap
//! multiplied only over the output pixels where it reads inside the input.
//!
//! With dilation 18 on a 20x20 map a tap 18 pixels off the centre reads inside the input for 2
//! of the 20 rows; im2col and a padded grid multiply the zeros of every other row all the same
//! (at rates 6, 12 and 18 on 20x20, 36%, 64% and 84% of the products are zeros). Here each tap
//! is one product over the rectangle of outputs it reaches: its inputs gathered once for all
//! taps, channel by channel, and its sums added onto the output (straight into it where the
//! rectangle spans whole output rows, else through a small buffer).

use crate::backend::native::for_each_chunk;
use crate::backend::native::kernels::gemm::gemm_accumulate;
use crate::backend::native::kernels::group::GroupInput;
use crate::backend::native::kernels::operands::{GemmShape, Matrix, MatrixMut};
use crate::backend::native::runtime::scratch::{ConvScratch, ThreadScratch};
use crate::ops::conv2d::{tap_axis_range as axis_range, Conv2dSpec};
use crate::tensor::Shape;

/// Output channels per parallel task.
const TASK_CHANNELS: usize = 128;

/// The rectangle of outputs tap `(ky, kx)` reads inside the input at: rows `y0..y1`, columns
/// `x0..x1` (empty where it never does).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Reach {
    y0: usize,
    y1: usize,
    x0: usize,
    x1: usize,
    /// Where the tap's gathered inputs start in each channel's row of the gathered matrix.
    column: usize,
}

impl Reach {
    fn pixels(&self) -> usize {
        (self.y1 - self.y0) * (self.x1 - self.x0)
    }
}

/// Every tap's reach for a stride-1 layer from `is` to `os`, and the columns they take in all.
fn reaches(spec: &Conv2dSpec, is: Shape, os: Shape) -> (Vec<Option<Reach>>, usize) {
    let ((kh, kw), (py, px), (dy, dx)) = (spec.kernel, spec.padding, spec.dilation);
    let mut column = 0;
    let reaches = (0..kh * kw)
        .map(|t| {
            let (y0, y1) = axis_range(os.h, is.h, t / kw, dy, py);
            let (x0, x1) = axis_range(os.w, is.w, t % kw, dx, px);
            let reach = Reach { y0, y1, x0, x1, column };
            (reach.pixels() > 0).then(|| {
                column += reach.pixels();
                reach
            })
        })
        .collect();
    (reaches, column)
}

/// A stride-1 convolution of one group, each tap multiplied over the outputs it reaches,
/// accumulating into `dst` (`opg` planes, seeded with the bias). `tap_weights` holds the
/// group's weights as one row-major `opg x ipg` matrix per tap ([`crate::backend::native::PackedConv`]'s
/// `f32_taps`).
pub(crate) fn valid_taps(
    input: GroupInput,
    tap_weights: &[f32],
    dst: &mut [f32],
    scratch: &mut ConvScratch,
    threads: usize,
) {
    let GroupInput { is, os, spec, .. } = input;
    let kw = spec.kernel.1;
    let (py, px) = spec.padding;
    let (dy, dx) = spec.dilation;
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    let (reaches, columns) = reaches(spec, is, os);
    let out_plane = os.h * os.w;
    debug_assert_eq!(dst.len(), opg * out_plane);
    if columns == 0 {
        return;
    }
    // Gathered inputs: channel ic's row holds every tap's rectangle, one after the other.
    scratch.columns.resize(scratch.columns.len().max(ipg * columns), 0.0);
    let gathered = &mut scratch.columns[..ipg * columns];
    for_each_chunk(gathered, columns, threads > 1, |(ic, row)| {
        let channel = input.plane(ic);
        for (t, reach) in reaches.iter().enumerate() {
            let Some(r) = reach else { continue };
            let (iy0, ix0) = (r.y0 + (t / kw) * dy - py, r.x0 + (t % kw) * dx - px);
            let width = r.x1 - r.x0;
            let out = &mut row[r.column..r.column + r.pixels()];
            for (y, line) in out.chunks_exact_mut(width).enumerate() {
                line.copy_from_slice(&channel[(iy0 + y) * is.w + ix0..][..width]);
            }
        }
    });
    let gathered = &scratch.columns[..ipg * columns];
    let tap_matrix = opg * ipg;
    for_each_chunk(dst, TASK_CHANNELS * out_plane, threads > 1, |(task, block)| {
        let (first, m) = (task * TASK_CHANNELS, block.len() / out_plane);
        let weights = |t: usize| &tap_weights[t * tap_matrix + first * ipg..];
        for (t, reach) in reaches.iter().enumerate() {
            let Some(r) = reach else { continue };
            let n = r.pixels();
            let rhs = &gathered[r.column..];
            if (r.x0, r.x1) == (0, os.w) {
                // Whole output rows: the sums land where they belong.
                let start = r.y0 * os.w;
                gemm_accumulate(
                    GemmShape { m, n, k: ipg },
                    MatrixMut { values: &mut block[start..], row_stride: out_plane },
                    Matrix::rows(weights(t), ipg),
                    Matrix::rows(rhs, columns),
                    1,
                );
                continue;
            }
            ThreadScratch::with(|thread| {
                let mut sums = thread.tap_sums.borrow_mut();
                sums.clear();
                sums.resize(m * n, 0.0);
                gemm_accumulate(
                    GemmShape { m, n, k: ipg },
                    MatrixMut { values: &mut sums, row_stride: n },
                    Matrix::rows(weights(t), ipg),
                    Matrix::rows(rhs, columns),
                    1,
                );
                let width = r.x1 - r.x0;
                for (o, sums) in sums.chunks_exact(n).enumerate() {
                    let out = &mut block[o * out_plane..][..out_plane];
                    for (y, line) in sums.chunks_exact(width).enumerate() {
                        let row = &mut out[(r.y0 + y) * os.w + r.x0..][..width];
                        row.iter_mut().zip(line).for_each(|(d, s)| *d += s);
                    }
                }
            });
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::native::test_values::values;
    use crate::backend::native::PackedConv;
    use crate::backend::reference::conv2d::conv2d_cpu;
    use crate::ops::conv2d::Conv2dWeights;
    use crate::tensor::Tensor;

    #[test]
    fn reaches_cover_exactly_the_products_inside_the_input() {
        for (side, dilation) in [(20, 6), (20, 12), (20, 18), (14, 18), (7, 2), (5, 9)] {
            let spec = Conv2dSpec::new(4, 4, 3).dilation(dilation).padding(dilation);
            let (is, os) = (Shape::new(1, 4, side, side), Shape::new(1, 4, side, side));
            let mut inside = 0;
            for (oy, ox, t) in
                (0..side).flat_map(|y| (0..side).flat_map(move |x| (0..9).map(move |t| (y, x, t))))
            {
                let iy = (oy + (t / 3) * dilation) as isize - dilation as isize;
                let ix = (ox + (t % 3) * dilation) as isize - dilation as isize;
                inside += usize::from(
                    (0..side as isize).contains(&iy) && (0..side as isize).contains(&ix),
                );
            }
            let (_, columns) = reaches(&spec, is, os);
            assert_eq!(columns, inside, "side {side}, dilation {dilation}");
        }
        let rate = |side, d| {
            let spec = Conv2dSpec::new(4, 4, 3).dilation(d).padding(d);
            crate::ops::conv2d::valid_tap_share(
                &spec,
                Shape::new(1, 4, side, side),
                Shape::new(1, 4, side, side),
            )
        };
        assert!((rate(20, 18) - 576.0 / 3600.0).abs() < 1e-9);
    }

    #[test]
    fn valid_taps_equal_the_twin() {
        let uneven = Conv2dSpec { dilation: (2, 5), padding: (2, 5), ..Conv2dSpec::new(8, 5, 3) };
        let row = Conv2dSpec {
            kernel: (1, 3),
            dilation: (1, 4),
            padding: (0, 4),
            ..Conv2dSpec::new(6, 9, 3)
        };
        let cases = [
            (Conv2dSpec::new(40, 70, 3).dilation(6).padding(6), Shape::new(1, 40, 20, 20)),
            (Conv2dSpec::new(33, 40, 3).dilation(18).padding(18), Shape::new(1, 33, 14, 14)),
            (Conv2dSpec::new(16, 8, 3).dilation(12).padding(9), Shape::new(1, 16, 20, 17)),
            (uneven, Shape::new(1, 8, 7, 11)),
            (row, Shape::new(1, 6, 3, 10)),
        ];
        for (spec, is) in cases {
            let os = spec.output_shape(is).unwrap();
            let taps = spec.kernel.0 * spec.kernel.1;
            let weights = Conv2dWeights {
                weight: values(spec.out_channels * spec.in_channels * taps, 3),
                bias: values(spec.out_channels, 5),
            };
            let input = Tensor::from_vec(is, values(is.len(), 7)).unwrap();
            let want = conv2d_cpu(&input, &weights, &spec, None).unwrap();
            let seeded: Vec<f32> =
                (0..os.c).flat_map(|c| std::iter::repeat_n(weights.bias[c], os.h * os.w)).collect();
            let mut scratch = ConvScratch::default();
            let packed = PackedConv::default();
            let tap_weights = packed.f32_taps(&weights, spec.out_channels, spec.in_channels, taps);
            for threads in [1, 2] {
                let mut dst = seeded.clone();
                let group =
                    GroupInput { image: input.data(), is, os, spec: &spec, first_channel: 0 };
                valid_taps(group, tap_weights, &mut dst, &mut scratch, threads);
                let worst =
                    dst.iter().zip(want.data()).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
                assert!(worst < 1e-4, "{spec:?} on {is}, {threads} threads: {worst}");
            }
        }
    }
}
