//! Bilinear resize on the CPU, separable: each input row is interpolated across once, then
//! every output row mixes two of those rows. The arithmetic per output value is the twin's
//! ([`crate::ops::resize::bilinear_sample`]: across, then down, in the same order), so the
//! results are bitwise equal; the work per value drops from four gathers to one vectorised mix.
//! [`resize_bilinear_native`] writes a new tensor once, without zeroing it first: the maps a
//! plan hands its caller.

use std::mem::MaybeUninit;

use crate::backend::native::has_avx2;
use crate::backend::native::runtime::scratch::ThreadScratch;
use crate::backend::native::runtime::team;
use crate::backend::native::wide_simd;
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
    let taps = Taps::new(spec, is, os);
    let total = out.shape();
    for n in 0..is.n {
        let start = total.index(n, offset.0, 0, 0);
        let planes = &mut out.data_mut()[start..start + is.c * os.h * os.w];
        taps.item(input, n, planes);
    }
    Ok(())
}

/// [`resize_bilinear_native_into`] into a new tensor of the output shape, each value written
/// once: no zeroing first, nor a copy after (the plan's maps for its caller, the angle bins
/// alone 15 MB at 320x320).
pub fn resize_bilinear_native(input: &Tensor, spec: &ResizeSpec) -> Result<Tensor, OpError> {
    let is = input.shape();
    let os = spec.output_shape(is)?;
    let taps = Taps::new(spec, is, os);
    let mut data: Vec<f32> = Vec::with_capacity(os.len());
    let fresh = &mut data.spare_capacity_mut()[..os.len()];
    let per_item = is.c * os.h * os.w;
    for n in 0..is.n {
        taps.item(input, n, &mut fresh[n * per_item..][..per_item]);
    }
    // SAFETY: the items cover the first `os.len()` values, and `Taps::item` writes every value
    // of its planes (each plane's rows through `down`, which writes each value of its rows).
    unsafe { data.set_len(os.len()) };
    Tensor::from_vec(os, data)
        .map_err(|e| OpError::Shape { op: "resize_bilinear (native)", detail: e.to_string() })
}

/// The taps of one resize: each output column's and row's two inputs and weights.
struct Taps {
    xs: Vec<(usize, usize, f32)>,
    ys: Vec<(usize, usize, f32)>,
    groups: Option<AcrossGroups>,
    is: crate::tensor::Shape,
    os: crate::tensor::Shape,
}

impl Taps {
    fn new(spec: &ResizeSpec, is: crate::tensor::Shape, os: crate::tensor::Shape) -> Self {
        let xs: Vec<_> = (0..os.w).map(|x| source_taps(x, is.w, os.w, spec.alignment)).collect();
        let ys: Vec<_> = (0..os.h).map(|y| source_taps(y, is.h, os.h, spec.alignment)).collect();
        let groups = AcrossGroups::new(&xs, is.w);
        Self { xs, ys, groups, is, os }
    }

    /// Batch item `n` of `input` into `planes` (its `c` output planes), every value written.
    fn item<T: Store>(&self, input: &Tensor, n: usize, planes: &mut [T]) {
        let (is, os) = (self.is, self.os);
        let plane_len = os.h * os.w;
        if plane_len == 0 || is.c == 0 {
            return;
        }
        team::for_each_chunk_mut(planes, plane_len, |(c, dst)| {
            ThreadScratch::with(|scratch| {
                let mut across = scratch.across.borrow_mut();
                across.resize(is.h * os.w, 0.0);
                let plane = input.plane(n, c);
                for (row, src) in across.chunks_exact_mut(os.w).zip(plane.chunks_exact(is.w)) {
                    match &self.groups {
                        Some(groups) => groups.row(src, row),
                        None => across_row(src, &self.xs, row),
                    }
                }
                T::down(&across, &self.ys, dst);
            })
        });
    }
}

/// A value the last pass of a resize writes: a plane's value, or fresh memory it initialises.
trait Store: Send + Sized {
    /// Every output row of a plane mixed from two rows of `across` into `dst`, each value of
    /// `dst` written.
    fn down(across: &[f32], ys: &[(usize, usize, f32)], dst: &mut [Self]);
    fn set(&mut self, value: f32);
}

impl Store for f32 {
    fn down(across: &[f32], ys: &[(usize, usize, f32)], dst: &mut [Self]) {
        down(across, ys, dst)
    }

    #[inline(always)]
    fn set(&mut self, value: f32) {
        *self = value;
    }
}

impl Store for MaybeUninit<f32> {
    fn down(across: &[f32], ys: &[(usize, usize, f32)], dst: &mut [Self]) {
        down_fresh(across, ys, dst)
    }

    #[inline(always)]
    fn set(&mut self, value: f32) {
        self.write(value);
    }
}

wide_simd! {
    /// One input row `src` across at the taps `xs` into `row` ([`mix_across`]).
    fn across_row(src: &[f32], xs: &[(usize, usize, f32)], row: &mut [f32]) => mix_across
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

wide_simd! {
    /// [`down`] into fresh memory.
    fn down_fresh(across: &[f32], ys: &[(usize, usize, f32)], dst: &mut [MaybeUninit<f32>]) => down_inline
}

#[inline(always)]
fn down_inline<T: Store>(across: &[f32], ys: &[(usize, usize, f32)], dst: &mut [T]) {
    let out_w = dst.len() / ys.len().max(1);
    for (out, &(y0, y1, fy)) in dst.chunks_exact_mut(out_w).zip(ys) {
        let (top, bottom) = (&across[y0 * out_w..][..out_w], &across[y1 * out_w..][..out_w]);
        for ((o, &t), &b) in out.iter_mut().zip(top).zip(bottom) {
            o.set((1.0 - fy) * t + fy * b);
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
    fn a_new_map_equals_the_resize_into_a_zeroed_one() {
        use crate::backend::native::test_values::values;
        use crate::tensor::Shape;
        let cases = [
            // The heads' upsampling (shuffled runs where the CPU has AVX2), two items.
            (Shape::new(2, 3, 20, 20), (80, 80), CornerAlignment::HalfPixel),
            // Odd sizes with a tail after the runs; corners mapped.
            (Shape::new(1, 2, 10, 10), (37, 41), CornerAlignment::Corners),
            // Downsampling: the scalar pass across.
            (Shape::new(1, 4, 64, 48), (16, 12), CornerAlignment::HalfPixel),
            // Nothing to write.
            (Shape::new(1, 0, 8, 8), (16, 16), CornerAlignment::HalfPixel),
        ];
        for (is, (out_h, out_w), alignment) in cases {
            let input = Tensor::from_vec(is, values(is.len(), is.len() as u32)).unwrap();
            let spec = ResizeSpec { out_h, out_w, alignment };
            let fresh = resize_bilinear_native(&input, &spec).unwrap();
            let mut zeroed = Tensor::zeros(spec.output_shape(is).unwrap());
            resize_bilinear_native_into(&input, &spec, &mut zeroed, ChannelOffset(0)).unwrap();
            assert_eq!(fresh.shape(), zeroed.shape(), "{is} to {out_h}x{out_w}");
            assert_eq!(fresh.data(), zeroed.data(), "{is} to {out_h}x{out_w}");
        }
    }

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
