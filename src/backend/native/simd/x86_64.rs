//! One AVX-512 register of f32 and the operations the channels-last kernels' finishing loops
//! need. Only reached where AMX (and so AVX-512) is present.
//!
//! # Safety
//! Every function needs AVX-512F/BW/VL on the CPU (its caller runs with them enabled, behind
//! [`super::super::amx::available`]); the loads read, and the stores write, 16 values at `p`.

use std::arch::x86_64::*;

use crate::ops::Activation;

pub type F32x16 = __m512;

/// 16 f32 at `p`.
#[inline(always)]
pub unsafe fn load(p: *const f32) -> F32x16 {
    // SAFETY: the caller's (16 f32 readable at p, AVX-512 present).
    unsafe { _mm512_loadu_ps(p) }
}

/// 16 bf16 at `p`, as f32.
#[inline(always)]
pub unsafe fn load_bf16(p: *const u16) -> F32x16 {
    // SAFETY: the caller's (16 bf16 readable at p, AVX-512 present).
    unsafe {
        _mm512_castsi512_ps(_mm512_slli_epi32::<16>(_mm512_cvtepu16_epi32(_mm256_loadu_si256(
            p.cast(),
        ))))
    }
}

#[inline(always)]
pub unsafe fn add(a: F32x16, b: F32x16) -> F32x16 {
    // SAFETY: register arithmetic; AVX-512 present (the caller's).
    unsafe { _mm512_add_ps(a, b) }
}

#[inline(always)]
pub unsafe fn mul(a: F32x16, b: F32x16) -> F32x16 {
    // SAFETY: register arithmetic; AVX-512 present (the caller's).
    unsafe { _mm512_mul_ps(a, b) }
}

/// `v` in every lane.
#[inline(always)]
pub unsafe fn splat(v: f32) -> F32x16 {
    // SAFETY: register arithmetic; AVX-512 present (the caller's).
    unsafe { _mm512_set1_ps(v) }
}

/// `a * b + c`.
#[inline(always)]
pub unsafe fn mul_add(a: F32x16, b: F32x16, c: F32x16) -> F32x16 {
    // SAFETY: register arithmetic; AVX-512 present (the caller's).
    unsafe { _mm512_fmadd_ps(a, b, c) }
}

#[inline(always)]
pub unsafe fn activate(v: F32x16, activation: Activation) -> F32x16 {
    // SAFETY: register arithmetic; AVX-512 present (the caller's).
    unsafe {
        match activation {
            Activation::None => v,
            Activation::Relu => _mm512_max_ps(v, _mm512_setzero_ps()),
            Activation::Relu6 => {
                _mm512_min_ps(_mm512_max_ps(v, _mm512_setzero_ps()), _mm512_set1_ps(6.0))
            }
        }
    }
}

/// Stores `v` at `p` rounded to the nearest bf16 (ties to even), NaN kept NaN, as
/// [`crate::backend::native::amx::to_bf16`] does one value.
#[inline(always)]
pub unsafe fn store_bf16(p: *mut u16, v: F32x16) {
    // SAFETY: the caller's (16 bf16 writable at p, AVX-512 present).
    unsafe {
        let bits = _mm512_castps_si512(v);
        let high = _mm512_srli_epi32::<16>(bits);
        let bias = _mm512_add_epi32(
            _mm512_and_si512(high, _mm512_set1_epi32(1)),
            _mm512_set1_epi32(0x7FFF),
        );
        let rounded = _mm512_srli_epi32::<16>(_mm512_add_epi32(bits, bias));
        let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(v, v);
        let out =
            _mm512_mask_blend_epi32(nan, rounded, _mm512_or_si512(high, _mm512_set1_epi32(0x40)));
        _mm256_storeu_si256(p.cast(), _mm512_cvtepi32_epi16(out));
    }
}
