//! Deterministic inputs for the native kernels' unit tests.

/// `len` values in [-1, 1) from a linear congruential stream started at `seed`.
pub(super) fn values(len: usize, seed: u32) -> Vec<f32> {
    let mut state = seed;
    (0..len)
        .map(|_| {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (state >> 8) as f32 / (1u32 << 23) as f32 - 1.0
        })
        .collect()
}
