//! What a planar convolution's outputs get after their sums: the bias, the residual (laid out
//! as the output planes) and the activation. Kernels that finish values while they are in cache
//! call [`Finish::apply`] per run of values; the f32 GEMMs instead accumulate onto sums
//! [`Finish::seed`] starts from the bias (+ residual), and [`Finish::activate`] follows.

use crate::backend::native::runtime::team;
use crate::backend::native::wide_simd;
use crate::ops::Activation;

/// What each output value gets after its sum, where a kernel finishes values while they are in
/// cache: the bias, the residual (laid out as the output planes), the activation.
#[derive(Clone, Copy)]
pub(crate) struct Finish<'a> {
    pub(crate) bias: &'a [f32],
    pub(crate) residual: Option<&'a [f32]>,
    pub(crate) plane: usize,
    pub(crate) activation: Activation,
}

impl Finish<'_> {
    /// Finishes the sums `values` of output channel `oc`, pixels `first..first + values.len()`.
    pub(crate) fn apply(&self, oc: usize, first: usize, values: &mut [f32]) {
        finish_values(self, oc, first, values)
    }

    /// Sets every output plane of `dst` (`plane` values each) to its bias plus the residual:
    /// the start of the sums an f32 GEMM accumulates onto.
    pub(crate) fn seed(&self, dst: &mut [f32]) {
        let plane = self.plane;
        team::for_each_chunk_mut(dst, plane, |(oc, row)| match self.residual {
            Some(r) => {
                row.iter_mut().zip(&r[oc * plane..]).for_each(|(d, r)| *d = self.bias[oc] + r)
            }
            None => row.fill(self.bias[oc]),
        });
    }

    /// Applies the activation to every value of `dst` (the sums [`Self::seed`] started).
    pub(crate) fn activate(&self, dst: &mut [f32]) {
        if self.activation != Activation::None {
            team::for_each_chunk_mut(dst, 4096, |(_, c)| self.activation.apply_slice(c));
        }
    }
}

wide_simd! {
    /// [`Finish::apply`].
    fn finish_values(finish: &Finish, oc: usize, first: usize, values: &mut [f32]) => finish_values_inline
}

#[inline(always)]
fn finish_values_inline(finish: &Finish, oc: usize, first: usize, values: &mut [f32]) {
    let bias = finish.bias[oc];
    match finish.residual {
        Some(r) => values
            .iter_mut()
            .zip(&r[oc * finish.plane + first..])
            .for_each(|(v, &r)| *v += bias + r),
        None => values.iter_mut().for_each(|v| *v += bias),
    }
    finish.activation.apply_slice(values);
}
