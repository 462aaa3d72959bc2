//! Peak search: the first half of decoding, as an operation every backend can run next to the
//! network (the CPU twin in `backend::reference::peaks`, the WGSL one where a backend has it).
//!
//! From the confidence logits `[N, 2, H, W]` of one batch item: the graspable probability
//! `p = softmax(logits)[1]`, a Gaussian smoothing of `p` (radius `ceil(3 sigma)`, edge pixels
//! replicated), the local maxima (`>=` their 8 neighbours) at or above `min_confidence`, ranked
//! by smoothed probability (ties in raster order), each kept when at least `min_distance` from
//! every better kept peak, at most `top_k`.

use super::OpError;

const OP: &str = "peak search";

/// Largest smoothing sigma, in map pixels.
pub const MAX_SIGMA: f32 = 100.0;

/// What a peak search looks for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PeakSearch {
    /// Most peaks returned.
    pub top_k: usize,
    /// Smallest smoothed graspable probability of a peak.
    pub min_confidence: f32,
    /// Peaks closer than this (Euclidean, map pixels) to a better peak are suppressed; 0 keeps
    /// every local maximum.
    pub min_distance: f32,
    /// Standard deviation of the smoothing Gaussian, map pixels, in `[0, MAX_SIGMA]`; 0 smooths
    /// nothing.
    pub sigma: f32,
}

impl PeakSearch {
    /// Refuses settings no search can use (NaN, a negative distance, sigma out of range).
    pub fn validate(&self) -> Result<(), OpError> {
        let bad = |detail: &str| Err(OpError::Spec { op: OP, detail: detail.to_string() });
        if !(0.0..=MAX_SIGMA).contains(&self.sigma) {
            return bad("sigma must be a number in [0, 100]");
        }
        if self.min_distance.is_nan() || self.min_distance < 0.0 {
            return bad("min_distance must be >= 0");
        }
        if self.min_confidence.is_nan() {
            return bad("min_confidence must be a number");
        }
        Ok(())
    }

    /// The normalised 1-D smoothing kernel, `2 ceil(3 sigma) + 1` taps (one tap of 1 when
    /// sigma is 0).
    pub fn gaussian_kernel(&self) -> Vec<f32> {
        let sigma = self.sigma;
        if sigma == 0.0 {
            return vec![1.0];
        }
        let r = (3.0 * sigma).ceil() as i64;
        let k: Vec<f32> =
            (-r..=r).map(|i| (-((i * i) as f32) / (2.0 * sigma * sigma)).exp()).collect();
        let sum: f32 = k.iter().sum();
        k.into_iter().map(|v| v / sum).collect()
    }
}

/// A confidence peak: map pixel and smoothed graspable probability.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Peak {
    /// Column.
    pub x: usize,
    /// Row.
    pub y: usize,
    /// Smoothed graspable probability there.
    pub confidence: f32,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn search(sigma: f32) -> PeakSearch {
        PeakSearch { top_k: 5, min_confidence: 0.5, min_distance: 10.0, sigma }
    }

    #[test]
    fn kernel_is_normalised_and_sized_by_sigma() {
        assert_eq!(search(0.0).gaussian_kernel(), vec![1.0]);
        let k = search(2.0).gaussian_kernel();
        assert_eq!(k.len(), 13);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((k[7] / k[6] - (-1.0f32 / 8.0).exp()).abs() < 1e-5);
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(search(2.0).validate().is_ok());
        assert!(search(f32::NAN).validate().is_err());
        assert!(search(101.0).validate().is_err());
        assert!(PeakSearch { min_distance: -1.0, ..search(1.0) }.validate().is_err());
        assert!(PeakSearch { min_confidence: f32::NAN, ..search(1.0) }.validate().is_err());
    }
}
