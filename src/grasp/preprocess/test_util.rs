//! What the unit tests of `preprocess` share (test builds only): a tolerance check, a ramp
//! image and a reproducible random generator.

use image::{Rgb, RgbImage};

pub(super) fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol
}

/// A test image whose pixel (x, y) has channels (x, y, x + y) (mod 256).
pub(super) fn ramp(w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| Rgb([x as u8, y as u8, (x + y) as u8]))
}

/// xorshift64*, for reproducible random bytes.
pub(super) struct Rng(pub(super) u64);
impl Rng {
    pub(super) fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
}
