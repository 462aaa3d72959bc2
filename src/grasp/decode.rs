//! From GNAC's per-pixel output maps to ranked grasps (docs/model.md, "Outputs").
//!
//! Pipeline per batch item: graspable probability `p = softmax(confidence)[1]`, Gaussian
//! smoothing of `p`, local maxima above a threshold, greedy non-maximum suppression by distance,
//! top-k by smoothed confidence; then at each peak the angle from the k bin logits (sigmoid,
//! parabolic sub-bin refinement on the circle) and the opening from the width map.
//!
//! Grasps come out in *map pixel coordinates*: the centre of pixel column `c`, row `r` is
//! `(x, y) = (c, r)`. Map them to the client's image with
//! [`Grasp::mapped`](super::Grasp::mapped) and the [`Transform`](super::Transform) from
//! preprocessing.

use super::triangle::{normalize_angle, Grasp};
pub use crate::ops::peaks::Peak;
use crate::ops::peaks::PeakSearch;
use crate::tensor::{Shape, Tensor};
use serde::{Deserialize, Serialize};
use std::f32::consts::TAU;
use thiserror::Error;

/// Settings of decoding ([`find_grasp_peaks`], [`grasp_at_peak`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DecodeConfig {
    /// Most grasps returned per image.
    pub top_k: usize,
    /// Smallest (smoothed) graspable probability of a peak, in `[0, 1]`.
    pub min_confidence: f32,
    /// Peaks closer than this (Euclidean, map pixels) to a better peak are suppressed.
    /// 0 keeps every local maximum.
    pub min_distance: f32,
    /// Standard deviation (map pixels) of the Gaussian that smooths the graspable probability
    /// before peak finding; 0 disables smoothing. The kernel spans `ceil(3 sigma)` pixels each
    /// side and replicates edge pixels. At most 100.
    pub sigma: f32,
    /// Number of angle bins k the model was built with (`angle_bins` of the model config);
    /// the angle map must have this many channels.
    pub angle_bins: usize,
    /// Multiplier from the width map to the opening in map pixels (`width_scale` of the model).
    pub width_scale: f32,
    /// Base d given to every grasp, map pixels (`base` of the model, or the request's).
    pub base: f32,
}

impl DecodeConfig {
    /// The peak search part of the configuration (the first half of decoding, which backends
    /// may run next to the network).
    pub fn peak_search(&self) -> PeakSearch {
        PeakSearch {
            top_k: self.top_k,
            min_confidence: self.min_confidence,
            min_distance: self.min_distance,
            sigma: self.sigma,
        }
    }
}

impl Default for DecodeConfig {
    /// Defaults matching the model defaults of docs/model.md (k = 36, width_scale 150, base 40).
    fn default() -> Self {
        Self {
            top_k: 5,
            min_confidence: 0.5,
            min_distance: 10.0,
            sigma: 2.0,
            angle_bins: 36,
            width_scale: 150.0,
            base: 40.0,
        }
    }
}

/// Why output maps could not be decoded.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum DecodeError {
    /// A map has the wrong number of channels.
    #[error("the {map} map has {actual} channels, expected {expected}")]
    Channels {
        /// Which map: "confidence", "angle" or "width".
        map: &'static str,
        /// Channels it must have (confidence 2, angle the configured bins, width 1).
        expected: usize,
        /// Channels it has.
        actual: usize,
    },
    /// The maps do not share batch size and spatial size.
    #[error("map shapes disagree: confidence {confidence}, angle {angle}, width {width}")]
    ShapeMismatch {
        /// Shape of the confidence map.
        confidence: Shape,
        /// Shape of the angle map.
        angle: Shape,
        /// Shape of the width map.
        width: Shape,
    },
    /// The requested batch item does not exist.
    #[error("batch item {index} requested but the maps hold {batch}")]
    BatchIndex {
        /// The batch item asked for.
        index: usize,
        /// Items the maps hold.
        batch: usize,
    },
    /// The configuration cannot be used.
    #[error("invalid decode configuration: {0}")]
    Config(&'static str),
    /// The peak search refused its input.
    #[error("{0}")]
    Search(String),
}

/// The first half of decoding: the grasp points of batch item `index`, best first, from
/// the confidence logits alone. The angle and width are then needed only at these pixels
/// ([`grasp_at_peak`]).
pub fn find_grasp_peaks(
    confidence_logits: &Tensor,
    index: usize,
    cfg: &DecodeConfig,
) -> Result<Vec<Peak>, DecodeError> {
    let cs = confidence_logits.shape();
    cfg.validate()?;
    expect_channels("confidence", 2, cs.c)?;
    if index >= cs.n {
        return Err(DecodeError::BatchIndex { index, batch: cs.n });
    }
    crate::backend::reference::peaks::find_peaks(confidence_logits, index, &cfg.peak_search())
        .map_err(|e| DecodeError::Search(e.to_string()))
}

/// The second half of decoding: the grasp at `peak` from the k angle-bin logits and the
/// width value there.
pub fn grasp_at_peak(
    peak: &Peak,
    angle_logits: &[f32],
    width: f32,
    cfg: &DecodeConfig,
) -> Result<Grasp, DecodeError> {
    expect_channels("angle", cfg.angle_bins, angle_logits.len())?;
    let scores: Vec<f32> = angle_logits.iter().map(|&l| sigmoid(l)).collect();
    let opening = (width * cfg.width_scale).max(0.0);
    Ok(Grasp::new(
        peak.x as f32,
        peak.y as f32,
        refine_angle(&scores),
        opening,
        cfg.base,
        peak.confidence,
    ))
}

fn expect_channels(map: &'static str, expected: usize, actual: usize) -> Result<(), DecodeError> {
    if expected == actual {
        Ok(())
    } else {
        Err(DecodeError::Channels { map, expected, actual })
    }
}

impl DecodeConfig {
    /// Refuses settings no decoding can use.
    pub fn validate(&self) -> Result<(), DecodeError> {
        check_config(self)
    }
}

fn check_config(cfg: &DecodeConfig) -> Result<(), DecodeError> {
    if cfg.angle_bins == 0 {
        return Err(DecodeError::Config("angle_bins must be at least 1"));
    }
    if !(0.0..=100.0).contains(&cfg.sigma) {
        return Err(DecodeError::Config("sigma must be a number in [0, 100]"));
    }
    if cfg.min_distance.is_nan() || cfg.min_distance < 0.0 {
        return Err(DecodeError::Config("min_distance must be >= 0"));
    }
    if cfg.min_confidence.is_nan() || cfg.width_scale.is_nan() || cfg.base.is_nan() {
        return Err(DecodeError::Config("min_confidence, width_scale and base must be numbers"));
    }
    Ok(())
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Angle from the k bin scores (bin j centred on `j * 2 pi / k`): the best bin, moved by the
/// vertex of the parabola through it and its two neighbours on the circle (offset clamped to
/// half a bin; none when the best bin is not a strict peak). Result in `[0, 2 pi)`.
fn refine_angle(scores: &[f32]) -> f32 {
    let k = scores.len();
    let best = (0..k).fold(0, |b, j| if scores[j] > scores[b] { j } else { b });
    let step = TAU / k as f32;
    if k < 3 {
        return normalize_angle(best as f32 * step);
    }
    let (prev, cur, next) = (scores[(best + k - 1) % k], scores[best], scores[(best + 1) % k]);
    let curvature = prev - 2.0 * cur + next;
    let offset =
        if curvature < 0.0 { (0.5 * (prev - next) / curvature).clamp(-0.5, 0.5) } else { 0.0 };
    normalize_angle((best as f32 + offset) * step)
}

#[cfg(test)]
mod tests {
    use super::*;

    // The whole-map decoding (confidence peaks, then the heads read from the maps), as a
    // backend computing dense maps is decoded: these tests drive the two halves through it.
    /// Decodes the grasps of batch item 0 (see [`decode_item`]).
    fn decode(
        confidence_logits: &Tensor,
        angle_logits: &Tensor,
        width: &Tensor,
        cfg: &DecodeConfig,
    ) -> Result<Vec<Grasp>, DecodeError> {
        decode_item(confidence_logits, angle_logits, width, 0, cfg)
    }

    /// Decodes the grasps of every batch item, one list per item.
    fn decode_batch(
        confidence_logits: &Tensor,
        angle_logits: &Tensor,
        width: &Tensor,
        cfg: &DecodeConfig,
    ) -> Result<Vec<Vec<Grasp>>, DecodeError> {
        (0..confidence_logits.shape().n)
            .map(|n| decode_item(confidence_logits, angle_logits, width, n, cfg))
            .collect()
    }

    /// Decodes the grasps of batch item `index` from the three output maps: `confidence_logits`
    /// `[N, 2, H, W]` (class 1 = graspable), `angle_logits` `[N, k, H, W]`, `width` `[N, 1, H, W]`.
    ///
    /// Returns at most `cfg.top_k` grasps, best first, in map pixel coordinates. A grasp's
    /// `confidence` is the smoothed graspable probability at its peak (the value it was ranked by).
    fn decode_item(
        confidence_logits: &Tensor,
        angle_logits: &Tensor,
        width: &Tensor,
        index: usize,
        cfg: &DecodeConfig,
    ) -> Result<Vec<Grasp>, DecodeError> {
        let (cs, as_, ws) = (confidence_logits.shape(), angle_logits.shape(), width.shape());
        check_config(cfg)?;
        expect_channels("confidence", 2, cs.c)?;
        expect_channels("angle", cfg.angle_bins, as_.c)?;
        expect_channels("width", 1, ws.c)?;
        let same = |s: Shape| (s.n, s.h, s.w) == (cs.n, cs.h, cs.w);
        if !same(as_) || !same(ws) {
            return Err(DecodeError::ShapeMismatch { confidence: cs, angle: as_, width: ws });
        }
        let peaks = find_grasp_peaks(confidence_logits, index, cfg)?;
        peaks
            .iter()
            .map(|p| {
                let logits: Vec<f32> =
                    (0..cfg.angle_bins).map(|j| angle_logits.at(index, j, p.y, p.x)).collect();
                grasp_at_peak(p, &logits, width.at(index, 0, p.y, p.x), cfg)
            })
            .collect()
    }
    use crate::grasp::triangle::angle_distance;
    use std::f32::consts::PI;

    /// Synthetic maps of size h x w with k angle bins: graspable logit `conf(y, x)`,
    /// angle logit `ang(j)` everywhere, width map `wid` everywhere.
    struct Maps {
        conf: Tensor,
        angle: Tensor,
        width: Tensor,
    }

    fn maps(
        h: usize,
        w: usize,
        k: usize,
        conf: impl Fn(usize, usize) -> f32,
        ang: impl Fn(usize) -> f32,
        wid: f32,
    ) -> Maps {
        let mut c = Tensor::zeros(Shape::new(1, 2, h, w));
        let s = c.shape();
        for y in 0..h {
            for x in 0..w {
                c.data_mut()[s.index(0, 1, y, x)] = conf(y, x);
            }
        }
        let mut a = Tensor::zeros(Shape::new(1, k, h, w));
        for j in 0..k {
            let plane = Shape::new(1, k, h, w).index(0, j, 0, 0);
            a.data_mut()[plane..plane + h * w].fill(ang(j));
        }
        let width = Tensor::from_vec(Shape::new(1, 1, h, w), vec![wid; h * w]).unwrap();
        Maps { conf: c, angle: a, width }
    }

    /// Logit of a Gaussian bump of height `peak` (probability) at (cy, cx); background prob ~0.
    fn bump(cy: f32, cx: f32, peak: f32, spread: f32) -> impl Fn(usize, usize) -> f32 {
        move |y, x| {
            let d2 = (y as f32 - cy).powi(2) + (x as f32 - cx).powi(2);
            let p = (peak * (-d2 / (2.0 * spread * spread)).exp()).clamp(1e-6, 1.0 - 1e-6);
            (p / (1.0 - p)).ln()
        }
    }

    fn cfg(k: usize) -> DecodeConfig {
        DecodeConfig {
            angle_bins: k,
            top_k: 10,
            min_confidence: 0.3,
            min_distance: 5.0,
            sigma: 1.0,
            width_scale: 100.0,
            base: 12.0,
        }
    }

    #[test]
    fn single_peak_where_put() {
        let m =
            maps(32, 40, 8, bump(11.0, 27.0, 0.95, 2.0), |j| if j == 2 { 3.0 } else { -3.0 }, 0.3);
        let g = decode(&m.conf, &m.angle, &m.width, &cfg(8)).unwrap();
        assert_eq!(g.len(), 1, "{g:?}");
        assert_eq!((g[0].x, g[0].y), (27.0, 11.0));
        assert!((g[0].theta - PI / 2.0).abs() < 1e-5, "bin 2 of 8 is pi/2: {}", g[0].theta);
        assert!((g[0].width - 30.0).abs() < 1e-4);
        assert_eq!(g[0].base, 12.0);
        assert!(g[0].confidence > 0.3 && g[0].confidence < 0.95);
    }

    #[test]
    fn softmax_uses_both_channels() {
        // Class-1 logit high everywhere but class-0 logit higher: nothing graspable.
        let mut m = maps(16, 16, 4, |_, _| 2.0, |_| 0.0, 0.1);
        let s = m.conf.shape();
        for y in 0..16 {
            for x in 0..16 {
                m.conf.data_mut()[s.index(0, 0, y, x)] = if (y, x) == (8, 8) { -5.0 } else { 4.0 };
            }
        }
        let g =
            decode(&m.conf, &m.angle, &m.width, &DecodeConfig { sigma: 0.0, ..cfg(4) }).unwrap();
        assert_eq!(g.len(), 1);
        assert_eq!((g[0].x, g[0].y), (8.0, 8.0));
        assert!((g[0].confidence - sigmoid(7.0)).abs() < 1e-6);
    }

    #[test]
    fn nothing_above_threshold_is_empty() {
        let m = maps(20, 20, 6, bump(10.0, 10.0, 0.2, 2.0), |_| 0.0, 0.2);
        assert!(decode(&m.conf, &m.angle, &m.width, &cfg(6)).unwrap().is_empty());
        // All-equal probability 0.5 with threshold 0.5: every pixel a (plateau) local maximum,
        // NMS keeps a spaced subset; with threshold above 0.5, none.
        let flat = maps(20, 20, 6, |_, _| 0.0, |_| 0.0, 0.2);
        let c = DecodeConfig { min_confidence: 0.51, ..cfg(6) };
        assert!(decode(&flat.conf, &flat.angle, &flat.width, &c).unwrap().is_empty());
    }

    #[test]
    fn min_distance_suppresses_neighbour() {
        // Two peaks 4 px apart (both local maxima without smoothing), the left one stronger.
        let conf = |y: usize, x: usize| match (y, x) {
            (10, 10) => 3.0,
            (10, 14) => 2.0,
            (3, 30) => 1.0,
            _ => -5.0,
        };
        let m = maps(20, 40, 4, conf, |_| 0.0, 0.2);
        let base = DecodeConfig { sigma: 0.0, min_confidence: 0.5, ..cfg(4) };
        let near = decode(
            &m.conf,
            &m.angle,
            &m.width,
            &DecodeConfig { min_distance: 5.0, ..base.clone() },
        )
        .unwrap();
        let pts: Vec<(f32, f32)> = near.iter().map(|g| (g.x, g.y)).collect();
        assert_eq!(pts, vec![(10.0, 10.0), (30.0, 3.0)]);
        let loose = decode(
            &m.conf,
            &m.angle,
            &m.width,
            &DecodeConfig { min_distance: 4.0, ..base.clone() },
        )
        .unwrap();
        let pts: Vec<(f32, f32)> = loose.iter().map(|g| (g.x, g.y)).collect();
        assert_eq!(pts, vec![(10.0, 10.0), (14.0, 10.0), (30.0, 3.0)]);
        // Sorted by confidence, top-k truncates.
        assert!(loose.windows(2).all(|p| p[0].confidence >= p[1].confidence));
        let top1 = decode(&m.conf, &m.angle, &m.width, &DecodeConfig { top_k: 1, ..base }).unwrap();
        assert_eq!(top1.len(), 1);
        assert_eq!((top1[0].x, top1[0].y), (10.0, 10.0));
    }

    #[test]
    fn smoothing_merges_split_peak() {
        // Two strong pixels with a dip between them: two raw peaks, one smoothed peak in the
        // middle (with sigma 1.5 the middle gets 1.8 g(1) + 0.5 g(0) > 0.9 g(0) + 0.5 g(1) + 0.9 g(2)).
        let logit = |p: f32| (p / (1.0 - p)).ln();
        let conf = move |y: usize, x: usize| match (y, x) {
            (15, 14) | (15, 16) => logit(0.9),
            (15, 15) => logit(0.5),
            _ => logit(1e-6),
        };
        let m = maps(31, 31, 4, conf, |_| 0.0, 0.2);
        let c = DecodeConfig { min_distance: 0.0, min_confidence: 0.1, ..cfg(4) };
        let raw =
            decode(&m.conf, &m.angle, &m.width, &DecodeConfig { sigma: 0.0, ..c.clone() }).unwrap();
        let pts: Vec<(f32, f32)> = raw.iter().map(|g| (g.x, g.y)).collect();
        assert_eq!(pts, vec![(14.0, 15.0), (16.0, 15.0)], "equal peaks in raster order");
        let smooth =
            decode(&m.conf, &m.angle, &m.width, &DecodeConfig { sigma: 1.5, ..c }).unwrap();
        let pts: Vec<(f32, f32)> = smooth.iter().map(|g| (g.x, g.y)).collect();
        assert_eq!(pts, vec![(15.0, 15.0)]);
    }

    #[test]
    fn angle_refined_between_two_bins() {
        // k = 8, bins 1 and 2 equally strong: the parabola through bins 0..3 (1 and 2 equal)
        // cannot pick between them exactly; with bin 2 slightly below bin 1 the angle lies
        // between bin 1 (pi/4) and the midpoint (3 pi / 8).
        let s = [0.1, 0.8, 0.75, 0.1, 0.0, 0.0, 0.0, 0.0];
        let t = refine_angle(&s);
        assert!(t > PI / 4.0 && t < 3.0 * PI / 8.0, "{t}");
        // Exact parabola: scores sampled from -(x - 1.3)^2 at bins 0, 1, 2 (others low) put the
        // vertex at 1.3 bins.
        let f = |x: f32| 5.0 - (x - 1.3).powi(2);
        let s = [f(0.0), f(1.0), f(2.0), -10.0, -10.0, -10.0, -10.0, -10.0];
        assert!((refine_angle(&s) - 1.3 * TAU / 8.0).abs() < 1e-5);
        // Symmetric neighbours: exactly the bin centre.
        let s = [0.0, 0.0, 0.5, 0.9, 0.5, 0.0];
        assert!((refine_angle(&s) - 3.0 * TAU / 6.0).abs() < 1e-6);
    }

    #[test]
    fn angle_refinement_wraps_around_zero() {
        // k = 36: bin 0 best, bin 35 (at -10 degrees) stronger than bin 1: angle just below 2 pi.
        let mut s = [0.0f32; 36];
        s[0] = 0.9;
        s[35] = 0.7;
        s[1] = 0.3;
        let t = refine_angle(&s);
        assert!(t > TAU - 5f32.to_radians() && t < TAU, "{t}");
        // And the other way: best bin 35, bin 0 second: between 350 and 360 degrees.
        let mut s = [0.0f32; 36];
        s[35] = 0.9;
        s[0] = 0.8;
        s[34] = 0.2;
        let t = refine_angle(&s).to_degrees();
        assert!(t > 350.0 && t < 355.0, "{t}");
    }

    #[test]
    fn angle_through_decode_uses_sigmoid_of_logits() {
        // Logits whose sigmoids are the exact-parabola samples above.
        let f = |x: f32| 0.6 - 0.1 * (x - 2.4).powi(2);
        let logit = |p: f32| (p / (1.0 - p)).ln();
        let ang = move |j: usize| if (1..=3).contains(&j) { logit(f(j as f32)) } else { -8.0 };
        let m = maps(9, 9, 12, bump(4.0, 4.0, 0.9, 1.5), ang, 0.25);
        let g = decode(&m.conf, &m.angle, &m.width, &cfg(12)).unwrap();
        assert_eq!(g.len(), 1);
        assert!((g[0].theta - 2.4 * TAU / 12.0).abs() < 1e-4, "{}", g[0].theta);
    }

    #[test]
    fn any_bin_count_works() {
        for k in [1usize, 2, 3, 4, 7, 18, 36, 72] {
            // Put the strongest bin on the one nearest 100 degrees.
            let target = (100f32.to_radians() / (TAU / k as f32)).round() as usize % k;
            let m = maps(
                12,
                12,
                k,
                bump(6.0, 5.0, 0.9, 1.5),
                |j| if j == target { 4.0 } else { -4.0 },
                0.2,
            );
            let g = decode(&m.conf, &m.angle, &m.width, &cfg(k)).unwrap();
            assert_eq!(g.len(), 1, "k = {k}");
            let expect = target as f32 * TAU / k as f32;
            assert!(
                angle_distance(g[0].theta, expect) < 1e-5,
                "k = {k}: {} vs {expect}",
                g[0].theta
            );
            assert!((0.0..TAU).contains(&g[0].theta));
        }
    }

    #[test]
    fn width_scaled_and_clamped() {
        let m = maps(9, 9, 4, bump(4.0, 4.0, 0.9, 1.5), |_| 0.0, -0.4);
        let g = decode(&m.conf, &m.angle, &m.width, &cfg(4)).unwrap();
        assert_eq!(g[0].width, 0.0);
        let m = maps(9, 9, 4, bump(4.0, 4.0, 0.9, 1.5), |_| 0.0, 0.37);
        let g = decode(&m.conf, &m.angle, &m.width, &DecodeConfig { width_scale: 150.0, ..cfg(4) })
            .unwrap();
        assert!((g[0].width - 55.5).abs() < 1e-3);
    }

    #[test]
    fn batch_items_decoded_separately() {
        let (h, w, k) = (10, 10, 4);
        let a = maps(h, w, k, bump(2.0, 3.0, 0.9, 1.0), |_| 0.0, 0.1);
        let b = maps(h, w, k, bump(7.0, 6.0, 0.9, 1.0), |_| 0.0, 0.1);
        let cat = |x: &Tensor, y: &Tensor| {
            let s = x.shape();
            Tensor::from_vec(Shape::new(2, s.c, s.h, s.w), [x.data(), y.data()].concat()).unwrap()
        };
        let (c, an, wd) = (cat(&a.conf, &b.conf), cat(&a.angle, &b.angle), cat(&a.width, &b.width));
        let all = decode_batch(&c, &an, &wd, &cfg(k)).unwrap();
        assert_eq!(all.len(), 2);
        assert_eq!((all[0][0].x, all[0][0].y), (3.0, 2.0));
        assert_eq!((all[1][0].x, all[1][0].y), (6.0, 7.0));
        assert_eq!(decode_item(&c, &an, &wd, 1, &cfg(k)).unwrap(), all[1]);
        assert_eq!(
            decode_item(&c, &an, &wd, 2, &cfg(k)),
            Err(DecodeError::BatchIndex { index: 2, batch: 2 })
        );
    }

    #[test]
    fn shape_errors() {
        let m = maps(8, 8, 4, |_, _| 0.0, |_| 0.0, 0.1);
        assert_eq!(
            decode(&m.conf, &m.angle, &m.width, &cfg(36)),
            Err(DecodeError::Channels { map: "angle", expected: 36, actual: 4 })
        );
        assert!(matches!(
            decode(&m.angle, &m.angle, &m.width, &cfg(4)),
            Err(DecodeError::Channels { map: "confidence", .. })
        ));
        assert!(matches!(
            decode(&m.conf, &m.angle, &m.conf, &cfg(4)),
            Err(DecodeError::Channels { map: "width", .. })
        ));
        let small = Tensor::zeros(Shape::new(1, 1, 4, 8));
        assert!(matches!(
            decode(&m.conf, &m.angle, &small, &cfg(4)),
            Err(DecodeError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            decode(&m.conf, &m.angle, &m.width, &DecodeConfig { sigma: f32::NAN, ..cfg(4) }),
            Err(DecodeError::Config(_))
        ));
        assert!(matches!(
            decode(&m.conf, &m.angle, &m.width, &DecodeConfig { angle_bins: 0, ..cfg(4) }),
            Err(DecodeError::Config(_))
        ));
        let msg = DecodeError::Channels { map: "angle", expected: 36, actual: 4 }.to_string();
        assert_eq!(msg, "the angle map has 4 channels, expected 36");
    }

    #[test]
    fn nan_maps_do_not_panic_or_produce_peaks() {
        let m = maps(8, 8, 4, |_, _| f32::NAN, |_| f32::NAN, f32::NAN);
        assert!(decode(&m.conf, &m.angle, &m.width, &cfg(4)).unwrap().is_empty());
        // A NaN angle map and width at a real peak still give finite, valid numbers.
        let m = maps(9, 9, 4, bump(4.0, 4.0, 0.9, 1.5), |_| f32::NAN, f32::NAN);
        let g = decode(&m.conf, &m.angle, &m.width, &cfg(4)).unwrap();
        assert_eq!(g.len(), 1);
        assert!((0.0..TAU).contains(&g[0].theta) && g[0].width == 0.0);
    }
}
