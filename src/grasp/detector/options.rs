//! What a caller may ask of one detection ([`DetectOptions`]), the limits each option is
//! checked against, and the scales of multi-scale detection ([`parse_scales`]).

use super::super::preprocess::Roi;
use super::DetectError;

/// What a caller may ask of one detection.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectOptions {
    /// Region of interest in image pixels; `None` is the centred square.
    pub roi: Option<Roi>,
    /// Most grasps returned.
    pub top_k: usize,
    /// Smallest confidence returned, in [0, 1].
    pub min_confidence: f32,
    /// Base d in image pixels; `None` uses the model's (scaled to the image).
    pub base: Option<f32>,
    /// Multi-scale detection: the region of interest scaled by each factor around its centre
    /// (0.67: a tighter region, objects shown larger), the network run on each, the grasps
    /// merged with non-maximum suppression in the image's pixels. `[1.0]`: one pass.
    pub scales: Vec<f32>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self { roi: None, top_k: 5, min_confidence: 0.1, base: None, scales: vec![1.0] }
    }
}

/// Most scales one detection may ask for.
pub const MAX_SCALES: usize = 4;

/// The scales `scales=auto` (`--scales auto`) stands for: the region and its inner 0.67, so
/// objects of a whole frame's default region (0.67 of the training scale) are also seen at the
/// training scale. Chosen by docs/accuracy.md's scale table (the whole frame gains 12-14 strict
/// points with it) against the cost per extra scale in docs/benchmarks.md (one more pass of the
/// network).
pub const AUTO_SCALES: [f32; 2] = [1.0, 0.67];

/// Parses the scales of a detection: `auto` ([`AUTO_SCALES`]) or comma-separated factors, each
/// in [0.25, 4] written as a plain decimal (one integer digit, at most 6 decimals: `1`, `0.67`),
/// 1 to [`MAX_SCALES`] of them. As strict as the OpenAPI pattern of `scales`.
pub fn parse_scales(text: &str) -> Result<Vec<f32>, DetectError> {
    let shown: String = text.chars().take(64).collect();
    let plain = |s: &str| {
        let (int, frac) = s.split_once('.').unwrap_or((s, ""));
        let ok = int.len() == 1
            && int.bytes().all(|b| b.is_ascii_digit())
            && (s.len() == 1 || (1..=6).contains(&frac.len()))
            && frac.bytes().all(|b| b.is_ascii_digit());
        ok.then(|| s.parse::<f32>().ok()).flatten()
    };
    let scales = if text == "auto" {
        AUTO_SCALES.to_vec()
    } else {
        text.split(',').map(plain).collect::<Option<Vec<f32>>>().ok_or_else(|| {
            DetectError::Options(format!(
                "scales must be \"auto\" or comma-separated factors in [0.25, 4] (e.g. 1,0.67), not {shown:?}"
            ))
        })?
    };
    check_scales(&scales)?;
    Ok(scales)
}

fn check_scales(scales: &[f32]) -> Result<(), DetectError> {
    if scales.is_empty() || scales.len() > MAX_SCALES {
        return Err(DetectError::Options(format!(
            "scales takes 1 to {MAX_SCALES} factors, not {}",
            scales.len()
        )));
    }
    if let Some(bad) = scales.iter().find(|s| !(s.is_finite() && (0.25..=4.0).contains(*s))) {
        return Err(DetectError::Options(format!("a scale must be in [0.25, 4], not {bad}")));
    }
    Ok(())
}

/// Most grasps one request may ask for.
pub const MAX_TOP_K: usize = 100;
/// Smallest base d a request may ask for, pixels (a hundredth of a pixel: below it the
/// triangle is a line).
pub const MIN_BASE_PX: f32 = 0.01;
/// Largest base d a request may ask for, pixels.
pub const MAX_BASE_PX: f32 = 100_000.0;

impl DetectOptions {
    /// Checks the values a client controls.
    pub fn validate(&self) -> Result<(), DetectError> {
        if self.top_k == 0 || self.top_k > MAX_TOP_K {
            return Err(DetectError::Options(format!(
                "top_k must be between 1 and {MAX_TOP_K}, not {}",
                self.top_k
            )));
        }
        if !(0.0..=1.0).contains(&self.min_confidence) {
            return Err(DetectError::Options(format!(
                "min_confidence must be in [0, 1], not {}",
                self.min_confidence
            )));
        }
        check_scales(&self.scales)?;
        if let Some(base) = self.base {
            if !(MIN_BASE_PX..=MAX_BASE_PX).contains(&base) {
                return Err(DetectError::Options(format!(
                    "base must be from {MIN_BASE_PX} to {MAX_BASE_PX} pixels, not {base}"
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scales_are_checked() {
        let with = |scales: Vec<f32>| DetectOptions { scales, ..DetectOptions::default() };
        assert!(with(vec![1.0, 0.67]).validate().is_ok());
        for bad in [vec![], vec![1.0; 5], vec![0.1], vec![f32::NAN], vec![1.0, 9.0]] {
            assert!(
                matches!(with(bad.clone()).validate(), Err(DetectError::Options(_))),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn a_scaled_region_keeps_its_centre_inside_the_image() {
        let roi = Roi { x: 80, y: 0, w: 480, h: 480 };
        assert_eq!(roi.scaled(0.5, 640, 480), Roi { x: 200, y: 120, w: 240, h: 240 });
        assert_eq!(roi.scaled(1.0, 640, 480), roi);
        // Larger than the image: the largest square that fits, centred (before the aspect was
        // kept this was the whole 640x480 frame, which squashed objects by 3/4 across).
        assert_eq!(roi.scaled(2.0, 640, 480), Roi { x: 80, y: 0, w: 480, h: 480 });
        let corner = Roi { x: 0, y: 0, w: 100, h: 100 };
        assert_eq!(corner.scaled(1.5, 640, 480), Roi { x: 0, y: 0, w: 150, h: 150 });
    }
}
