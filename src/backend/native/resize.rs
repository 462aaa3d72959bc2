//! Bilinear resize on the CPU, separable: each input row is interpolated across once, then
//! every output row mixes two of those rows. The arithmetic per output value is the twin's
//! ([`crate::ops::resize::bilinear_sample`]: across, then down, in the same order), so the
//! results are bitwise equal; the work per value drops from four gathers to one vectorised mix.

use super::has_avx2;
use super::scratch::ThreadScratch;
use super::team;
use super::wide_simd;
use crate::ops::resize::{source_taps, ResizeSpec};
use crate::ops::{check_output, ChannelOffset, OpError};
use crate::tensor::Tensor;

/// Resizes `input` into channels `offset..` of `out`, as [`crate::backend::reference::resize::resize_bilinear_cpu_into`].
pub fn resize_bilinear_native_into(
    input: &Tensor,
    spec: &ResizeSpec,
    out: &mut Tensor,
    offset: ChannelOffset,
) -> Result<(), OpError> {
    let is = input.shape();
    let os = spec.output_shape(is)?;
    check_output("resize_bilinear (native)", os, out.shape(), offset)?;
    let plane_len = os.h * os.w;
    if plane_len == 0 || is.c == 0 {
        return Ok(());
    }
    let xs: Vec<_> = (0..os.w).map(|x| source_taps(x, is.w, os.w, spec.alignment)).collect();
    let ys: Vec<_> = (0..os.h).map(|y| source_taps(y, is.h, os.h, spec.alignment)).collect();
    let groups = AcrossGroups::new(&xs, is.w);
    let total = out.shape();
    for n in 0..is.n {
        let start = total.index(n, offset.0, 0, 0);
        let planes = &mut out.data_mut()[start..start + is.c * plane_len];
        team::for_each_chunk_mut(planes, plane_len, |(c, dst)| {
            ThreadScratch::with(|scratch| {
                let mut across = scratch.across.borrow_mut();
                across.resize(is.h * os.w, 0.0);
                let plane = input.plane(n, c);
                match &groups {
                    Some(groups) => {
                        for (row, src) in
                            across.chunks_exact_mut(os.w).zip(plane.chunks_exact(is.w))
                        {
                            groups.row(src, row);
                        }
                        down(&across, &ys, dst);
                    }
                    None => resize_plane(plane, is.w, &xs, &ys, &mut across, dst),
                }
            })
        });
    }
    Ok(())
}

wide_simd! {
    /// One plane: every input row across into `across` (`in_h x out_w`), then the rows down into `dst`.
    fn resize_plane(plane: &[f32], in_w: usize, xs: &[(usize, usize, f32)], ys: &[(usize, usize, f32)], across: &mut [f32], dst: &mut [f32]) => resize_plane_inline
}

#[inline(always)]
fn resize_plane_inline(
    plane: &[f32],
    in_w: usize,
    xs: &[(usize, usize, f32)],
    ys: &[(usize, usize, f32)],
    across: &mut [f32],
    dst: &mut [f32],
) {
    let out_w = xs.len();
    for (row, src) in across.chunks_exact_mut(out_w).zip(plane.chunks_exact(in_w)) {
        mix_across(src, xs, row);
    }
    down_inline(across, ys, dst);
}

/// One input row `src` across at the taps `xs` into `row`, value by value: the twin's
/// arithmetic, which the shuffled runs ([`AcrossGroups`]) reproduce.
#[inline(always)]
fn mix_across(src: &[f32], xs: &[(usize, usize, f32)], row: &mut [f32]) {
    for (a, &(x0, x1, fx)) in row.iter_mut().zip(xs) {
        *a = (1.0 - fx) * src[x0] + fx * src[x1];
    }
}

wide_simd! {
    /// Every output row of a plane mixed from two rows of `across` (`in_h x out_w`) into `dst`.
    fn down(across: &[f32], ys: &[(usize, usize, f32)], dst: &mut [f32]) => down_inline
}

#[inline(always)]
fn down_inline(across: &[f32], ys: &[(usize, usize, f32)], dst: &mut [f32]) {
    let out_w = dst.len() / ys.len().max(1);
    for (out, &(y0, y1, fy)) in dst.chunks_exact_mut(out_w).zip(ys) {
        let (top, bottom) = (&across[y0 * out_w..][..out_w], &across[y1 * out_w..][..out_w]);
        for ((o, &t), &b) in out.iter_mut().zip(top).zip(bottom) {
            *o = (1.0 - fy) * t + fy * b;
        }
    }
}

/// The pass across of an upsampling resize by shuffles: each run of [`GROUP`] outputs reads a
/// window of [`GROUP`] consecutive inputs, loaded once and permuted into each output's two
/// taps, then mixed with the scalar pass's arithmetic (`(1 - fx) * a + fx * b`, no fused
/// multiply-add), so the values are bit for bit the same. The scalar pass gathers two values
/// per output: on the heads' 80 -> 320 resize of the angle bins that was most of its time.
#[derive(Debug)]
struct AcrossGroups {
    groups: Vec<Group>,
    /// The taps of the outputs after the last whole run.
    tail: Vec<(usize, usize, f32)>,
}

/// Outputs per shuffled run (one AVX2 register of f32).
const GROUP: usize = 8;

/// One run of [`GROUP`] outputs: the first input of its window, each output's two taps as
/// offsets into the window, and its weights.
#[derive(Debug)]
struct Group {
    base: usize,
    first: [i32; GROUP],
    second: [i32; GROUP],
    keep: [f32; GROUP],
    take: [f32; GROUP],
}

impl AcrossGroups {
    /// The runs for the taps `xs` over input rows of `in_w`, where this CPU has AVX2 and every
    /// run's taps fit a window inside the row (an upsampling resize of rows of 8 or more);
    /// `None` otherwise.
    fn new(xs: &[(usize, usize, f32)], in_w: usize) -> Option<Self> {
        if !has_avx2() || xs.len() < GROUP || in_w < GROUP {
            return None;
        }
        let groups = xs
            .chunks_exact(GROUP)
            .map(|run| {
                // The window starts at the run's first tap, moved back to stay inside the row.
                let base = run.iter().map(|t| t.0).min()?.min(in_w - GROUP);
                let offset = |x: usize| (x >= base && x < base + GROUP).then(|| (x - base) as i32);
                let mut group = Group {
                    base,
                    first: [0; GROUP],
                    second: [0; GROUP],
                    keep: [0.0; GROUP],
                    take: [0.0; GROUP],
                };
                for (i, &(x0, x1, fx)) in run.iter().enumerate() {
                    (group.first[i], group.second[i]) = (offset(x0)?, offset(x1)?);
                    (group.keep[i], group.take[i]) = (1.0 - fx, fx);
                }
                Some(group)
            })
            .collect::<Option<Vec<_>>>()?;
        let tail = xs[groups.len() * GROUP..].to_vec();
        Some(Self { groups, tail })
    }

    /// One input row `src` across into `row`: the whole runs shuffled, the outputs after them
    /// by the scalar arithmetic.
    fn row(&self, src: &[f32], row: &mut [f32]) {
        let whole = self.groups.len() * GROUP;
        let (runs, rest) = row.split_at_mut(whole);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `new` found AVX2 on this CPU (it makes no runs elsewhere).
        unsafe {
            self.runs(src, runs)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let _ = runs;
        mix_across(src, &self.tail, rest);
    }

    /// # Safety
    /// AVX2 present.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn runs(&self, src: &[f32], row: &mut [f32]) {
        use std::arch::x86_64::*;
        for (group, out) in self.groups.iter().zip(row.chunks_exact_mut(GROUP)) {
            let window = &src[group.base..group.base + GROUP];
            // SAFETY: AVX2 (the caller's); every pointer is to GROUP values of a slice of that
            // length (the window, the group's arrays, `out`).
            unsafe {
                let window = _mm256_loadu_ps(window.as_ptr());
                let first = _mm256_permutevar8x32_ps(
                    window,
                    _mm256_loadu_si256(group.first.as_ptr().cast()),
                );
                let second = _mm256_permutevar8x32_ps(
                    window,
                    _mm256_loadu_si256(group.second.as_ptr().cast()),
                );
                let mixed = _mm256_add_ps(
                    _mm256_mul_ps(_mm256_loadu_ps(group.keep.as_ptr()), first),
                    _mm256_mul_ps(_mm256_loadu_ps(group.take.as_ptr()), second),
                );
                _mm256_storeu_ps(out.as_mut_ptr(), mixed);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::resize::CornerAlignment;

    #[test]
    fn upsampling_runs_shuffled_where_the_cpu_has_avx2() {
        let taps = |i: usize, o: usize| -> Vec<_> {
            (0..o).map(|x| source_taps(x, i, o, CornerAlignment::HalfPixel)).collect()
        };
        if !has_avx2() {
            eprintln!("skipped: this CPU has no AVX2, every resize runs the scalar pass");
            assert!(AcrossGroups::new(&taps(80, 320), 80).is_none());
            return;
        }
        let heads = AcrossGroups::new(&taps(80, 320), 80).expect("80 -> 320 runs shuffled");
        assert_eq!((heads.groups.len(), heads.tail.len()), (40, 0));
        let odd = AcrossGroups::new(&taps(10, 37), 10).expect("10 -> 37 runs shuffled");
        assert_eq!((odd.groups.len(), odd.tail.len()), (4, 5));
        // Downsampling by 4: eight outputs span 32 inputs, more than one window.
        assert!(AcrossGroups::new(&taps(320, 80), 320).is_none());
    }
}
