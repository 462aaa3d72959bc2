//! One AVX-512 register of f32 and the operations the channels-last kernels' finishing loops
//! need. Only reached where AMX (and so AVX-512) is present.
//!
//! # Safety
//! Every function needs AVX-512F/BW/VL and AVX512-BF16 on the CPU (its caller runs with them
//! enabled, behind [`crate::backend::native::kernels::amx::available`]); the loads read, and the stores write, the
//! values they name at `p` (16 unless they say 32).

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

/// Stores `low` then `high` at `p` as 32 bf16, each rounded to the nearest (ties to even) by
/// one `vcvtne2ps2bf16`: as [`crate::backend::native::kernels::amx::to_bf16`] rounds, NaN kept NaN,
/// except that the instruction flushes denormals (below 1.2e-38 in magnitude) to zero.
#[inline(always)]
pub unsafe fn store_bf16x2(p: *mut u16, low: F32x16, high: F32x16) {
    // SAFETY: the caller's (32 bf16 writable at p, AVX-512 and AVX512-BF16 present).
    unsafe {
        let packed: __m512bh = _mm512_cvtne2ps_pbh(high, low);
        _mm512_storeu_si512(p.cast(), std::mem::transmute::<__m512bh, __m512i>(packed));
    }
}

/// 32 bf16 at `p` as f32, split by parity without a shuffle: (the values at even positions,
/// those at odd positions). The kernels that load this way keep their f32 operands in the
/// same split order ([`super::split_order`]).
#[inline(always)]
pub unsafe fn load_bf16_split(p: *const u16) -> (F32x16, F32x16) {
    // SAFETY: the caller's (32 bf16 readable at p, AVX-512 present).
    unsafe {
        let words = _mm512_loadu_si512(p.cast());
        let even = _mm512_castsi512_ps(_mm512_slli_epi32::<16>(words));
        let odd = _mm512_castsi512_ps(_mm512_and_si512(words, _mm512_set1_epi32(-65536)));
        (even, odd)
    }
}

/// Stores the split halves of 32 values (as [`load_bf16_split`] gives them) at `p` as 32
/// bf16 in their natural order, rounded as [`store_bf16x2`] rounds.
#[inline(always)]
pub unsafe fn store_bf16_split(p: *mut u16, even: F32x16, odd: F32x16) {
    // SAFETY: the caller's (32 bf16 writable at p, AVX-512 and AVX512-BF16 present).
    unsafe {
        let packed = std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(odd, even));
        // Word 2i is even value i (word i of the pack), word 2i + 1 odd value i (word 16 + i).
        let interleave = _mm512_set_epi16(
            31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7, 22, 6, 21, 5, 20,
            4, 19, 3, 18, 2, 17, 1, 16, 0,
        );
        _mm512_storeu_si512(p.cast(), _mm512_permutexvar_epi16(interleave, packed));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::native::kernels::amx::{self, from_bf16, to_bf16};

    /// Values around every rounding case: ties either way, NaN, infinities, signed zeros.
    fn samples() -> Vec<f32> {
        let mut values: Vec<f32> =
            (0..64).map(|i| (i as f32 - 20.3) * 1.000_7 + 1.0 / 3.0).collect();
        values[3] = f32::NAN;
        values[6] = f32::INFINITY;
        values[7] = -0.0;
        values[8] = f32::from_bits(0x3f80_8000); // a tie rounding down to even
        values[9] = f32::from_bits(0x3f81_8000); // a tie rounding up to even
        values[10] = f32::NEG_INFINITY;
        values
    }

    #[test]
    fn the_bf16_stores_round_as_to_bf16_and_the_split_load_inverts_them() {
        if !amx::available() {
            eprintln!("skipped: this CPU has no AMX, so no AVX512-BF16 lanes to test");
            return;
        }
        let values = samples();
        let want: Vec<u16> = values.iter().map(|&v| to_bf16(v)).collect();
        let (mut pairs, mut split) = (vec![0u16; 64], vec![0u16; 64]);
        for c0 in [0, 32] {
            let v = &values[c0..];
            // The split store takes the even and odd values apart, as the split load gives them.
            let even: Vec<f32> = (0..16).map(|i| v[2 * i]).collect();
            let odd: Vec<f32> = (0..16).map(|i| v[2 * i + 1]).collect();
            // SAFETY: AMX (so AVX-512 and AVX512-BF16) present; 32 values at each pointer.
            unsafe {
                store_bf16x2(pairs[c0..].as_mut_ptr(), load(v.as_ptr()), load(v[16..].as_ptr()));
                store_bf16_split(split[c0..].as_mut_ptr(), load(even.as_ptr()), load(odd.as_ptr()));
            }
        }
        assert_eq!(pairs, want);
        assert_eq!(split, want);
        let (mut even, mut odd) = ([0f32; 16], [0f32; 16]);
        // SAFETY: as above.
        unsafe {
            let (e, o) = load_bf16_split(want.as_ptr());
            _mm512_storeu_ps(even.as_mut_ptr(), e);
            _mm512_storeu_ps(odd.as_mut_ptr(), o);
        }
        for i in 0..16 {
            assert_eq!(even[i].to_bits(), from_bf16(want[2 * i]).to_bits());
            assert_eq!(odd[i].to_bits(), from_bf16(want[2 * i + 1]).to_bits());
        }
        // Denormals are the instruction's one difference: flushed to zero, sign kept.
        let tiny = [1e-39f32; 32];
        // SAFETY: as above.
        unsafe { store_bf16x2(pairs.as_mut_ptr(), load(tiny.as_ptr()), load(tiny[16..].as_ptr())) };
        assert!(pairs[..32].iter().all(|&b| b == 0));
    }
}
