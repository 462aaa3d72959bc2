//! Scoring one top-1 prediction against an image's ground-truth rectangles, with the paper's
//! triangle metric and the standard rectangle metric (SPEC section 3), and the tally of a run.
//!
//! - **triangle**: the predicted triangle (its base set to [`ScoringConfig::base`]) matches at
//!   least one of the two triangles (theta and theta + pi, the same base) of at least one
//!   ground-truth rectangle: angle difference on the circle under 30 degrees and triangle IoU
//!   over 0.25 ([`Grasp::matches_any`]).
//! - **triangle strict**: the same, except that against each ground-truth rectangle both
//!   triangles take that rectangle's own jaw size (its edge p2->p3) as their base: the paper
//!   does not give d, and a base larger than the jaws makes the IoU kinder (SPEC section 3).
//! - **rectangle**: the prediction as a parallel-jaw rectangle (centre, axis theta mod pi,
//!   opening w, jaw size by [`JawSize`]) matches at least one ground-truth rectangle: axis
//!   difference mod pi under 30 degrees and rectangle IoU over 0.25 ([`GraspRectangle::matches`]).
//!
//! No prediction at all is wrong under both.

use std::fmt;

use crate::grasp::{Grasp, GraspRectangle, MatchCriteria};

/// The jaw size given to the predicted rectangle (the network predicts no jaw size).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum JawSize {
    /// Half the predicted opening, `w / 2` (the GG-CNN convention, and what the Python
    /// evaluator `train/gnac/metric.py` uses): the default, so both evaluators agree.
    #[default]
    HalfOpening,
    /// The jaw size of each ground-truth rectangle it is compared with (kinder: a jaw size
    /// mismatch cannot cost IoU).
    Truth,
}

/// How predictions are scored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScoringConfig {
    /// Angle and IoU thresholds (default 30 degrees, 0.25).
    pub criteria: MatchCriteria,
    /// Base d of every triangle, predicted and ground truth, in the image's pixels: the model
    /// configuration's `base` scaled from network-input pixels to the image.
    pub base: f32,
    /// Jaw size of the predicted rectangle.
    pub jaw: JawSize,
}

impl ScoringConfig {
    /// Default thresholds and jaw rule, with base `base`.
    pub fn with_base(base: f32) -> Self {
        Self { criteria: MatchCriteria::default(), base, jaw: JawSize::default() }
    }
}

/// Whether one prediction is correct under each metric.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Verdict {
    /// Correct under the paper's triangle metric with the configured base.
    pub triangle: bool,
    /// Correct under the triangle metric with each ground-truth rectangle's jaw as the base.
    pub triangle_strict: bool,
    /// Correct under the rectangle metric.
    pub rectangle: bool,
}

/// The predicted grasp as a parallel-jaw rectangle with jaw size `jaw`.
pub fn grasp_rectangle(grasp: &Grasp, jaw: f32) -> GraspRectangle {
    GraspRectangle { x: grasp.x, y: grasp.y, theta: grasp.theta, opening: grasp.width, jaw }
}

/// Scores the top-1 `prediction` (None: the detector found no grasp) against `truths`.
pub fn score(
    prediction: Option<&Grasp>,
    truths: &[GraspRectangle],
    config: &ScoringConfig,
) -> Verdict {
    let Some(pred) = prediction else { return Verdict::default() };
    let crit = &config.criteria;
    let triangle_pred = Grasp { base: config.base, ..*pred };
    let triangle =
        truths.iter().any(|t| triangle_pred.matches_any(&t.to_triangles(config.base), crit));
    let triangle_strict = truths
        .iter()
        .any(|t| Grasp { base: t.jaw, ..*pred }.matches_any(&t.to_triangles(t.jaw), crit));
    let rectangle = truths.iter().any(|t| {
        let jaw = match config.jaw {
            JawSize::HalfOpening => pred.width / 2.0,
            JawSize::Truth => t.jaw,
        };
        grasp_rectangle(pred, jaw).matches(t, crit)
    });
    Verdict { triangle, triangle_strict, rectangle }
}

/// What became of one image.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// No ground-truth rectangle: nothing to be right against; left out of n.
    Unlabelled,
    /// The image or its labels could not be read, or detection failed: counted wrong.
    Failed(String),
    /// Scored: the top-1 grasp (None when there was no peak, counted wrong) and the verdict.
    Scored {
        /// The top-1 grasp, in the image's pixels.
        grasp: Option<Grasp>,
        /// Its verdict.
        verdict: Verdict,
    },
}

/// `k/n` as a percentage with two decimals: `97.50% (39/40)`; 0 of 0 is `0.00%`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Ratio {
    /// Correct images.
    pub k: usize,
    /// Images counted.
    pub n: usize,
}

impl Ratio {
    /// `100 k / n`, 0 when n is 0.
    pub fn percent(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            100.0 * self.k as f64 / self.n as f64
        }
    }
}

impl fmt::Display for Ratio {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:.2}% ({}/{})", self.percent(), self.k, self.n)
    }
}

/// The tally of an evaluation run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Report {
    /// Images looked at (every outcome).
    pub images: usize,
    /// Images counted, n: the labelled ones (failures included, as wrong).
    pub evaluated: usize,
    /// Correct under the triangle metric (configured base).
    pub triangle_correct: usize,
    /// Correct under the triangle metric with each label's jaw as the base.
    pub triangle_strict_correct: usize,
    /// Correct under the rectangle metric.
    pub rectangle_correct: usize,
    /// Images without ground truth, left out of n.
    pub skipped: usize,
    /// Images that failed (unreadable image or labels, detection error), in n as wrong.
    pub failed: usize,
    /// Labelled images where the detector found no grasp, in n as wrong.
    pub no_grasp: usize,
}

impl Report {
    /// Adds one image's outcome.
    pub fn record(&mut self, outcome: &Outcome) {
        self.images += 1;
        match outcome {
            Outcome::Unlabelled => self.skipped += 1,
            Outcome::Failed(_) => {
                self.failed += 1;
                self.evaluated += 1;
            }
            Outcome::Scored { grasp, verdict } => {
                self.evaluated += 1;
                self.no_grasp += usize::from(grasp.is_none());
                self.triangle_correct += usize::from(verdict.triangle);
                self.triangle_strict_correct += usize::from(verdict.triangle_strict);
                self.rectangle_correct += usize::from(verdict.rectangle);
            }
        }
    }

    /// The paper's metric.
    pub fn triangle(&self) -> Ratio {
        Ratio { k: self.triangle_correct, n: self.evaluated }
    }

    /// The triangle metric with each ground-truth rectangle's jaw size as the base.
    pub fn triangle_strict(&self) -> Ratio {
        Ratio { k: self.triangle_strict_correct, n: self.evaluated }
    }

    /// The rectangle metric.
    pub fn rectangle(&self) -> Ratio {
        Ratio { k: self.rectangle_correct, n: self.evaluated }
    }

    /// The three closing lines, `triangle: P% (k/n)`, `triangle strict: P% (k/n)` and
    /// `rectangle: P% (k/n)`: the same lines the Python evaluator prints.
    pub fn metric_lines(&self) -> [String; 3] {
        [
            format!("triangle: {}", self.triangle()),
            format!("triangle strict: {}", self.triangle_strict()),
            format!("rectangle: {}", self.rectangle()),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::PI;

    fn truth() -> GraspRectangle {
        GraspRectangle { x: 100.0, y: 80.0, theta: 0.3, opening: 50.0, jaw: 20.0 }
    }

    fn config() -> ScoringConfig {
        ScoringConfig::with_base(40.0)
    }

    fn pred(theta: f32) -> Grasp {
        let t = truth();
        Grasp::new(t.x, t.y, theta, t.opening, 40.0, 0.9)
    }

    #[test]
    fn the_truths_own_triangle_is_correct_under_both() {
        let [a, b] = truth().to_triangles(40.0);
        for g in [a, b] {
            assert_eq!(
                score(Some(&g), &[truth()], &config()),
                Verdict { triangle: true, triangle_strict: true, rectangle: true }
            );
        }
    }

    #[test]
    fn forty_degrees_off_is_wrong_under_both() {
        let g = pred(0.3 + 40f32.to_radians());
        assert_eq!(score(Some(&g), &[truth()], &config()), Verdict::default());
        let g = pred(0.3 + PI - 40f32.to_radians());
        assert_eq!(score(Some(&g), &[truth()], &config()), Verdict::default());
    }

    #[test]
    fn twenty_degrees_off_and_flipped_is_correct() {
        let g = pred(0.3 + PI + 20f32.to_radians());
        assert_eq!(
            score(Some(&g), &[truth()], &config()),
            Verdict { triangle: true, triangle_strict: true, rectangle: true }
        );
    }

    #[test]
    fn the_prediction_base_is_the_configured_one() {
        // A prediction carrying a tiny base still scores with the configured base.
        let g = Grasp { base: 1.0, ..pred(0.3) };
        assert!(score(Some(&g), &[truth()], &config()).triangle);
    }

    #[test]
    fn any_truth_is_enough_and_none_is_wrong() {
        let far = GraspRectangle { x: 10.0, y: 10.0, ..truth() };
        let g = pred(0.3);
        assert!(score(Some(&g), &[far, truth()], &config()).triangle);
        assert_eq!(score(Some(&g), &[far], &config()), Verdict::default());
        assert_eq!(score(None, &[truth()], &config()), Verdict::default());
        assert_eq!(score(Some(&g), &[], &config()), Verdict::default());
    }

    #[test]
    fn jaw_rule_decides_a_thin_truth() {
        // A thin ground-truth rectangle (jaw 4) shifted sideways by 8 px: with the prediction's
        // jaw w/2 = 25 the IoU is 4/25 < 0.25; with the truth's jaw the two rectangles overlap
        // by (50 - 8)/(50 + 8) > 0.25 along the opening.
        let thin = GraspRectangle { jaw: 4.0, ..truth() };
        let g = Grasp {
            x: truth().x + 8.0 * 0.3f32.cos(),
            y: truth().y - 8.0 * 0.3f32.sin(),
            ..pred(0.3)
        };
        assert!(!score(Some(&g), &[thin], &config()).rectangle);
        let kind = ScoringConfig { jaw: JawSize::Truth, ..config() };
        assert!(score(Some(&g), &[thin], &kind).rectangle);
    }

    #[test]
    fn the_strict_base_is_each_labels_jaw() {
        // A thin label (jaw 4) and a prediction 6 px beside it along the jaw: with base 40 the
        // triangles overlap mostly, with base 4 they barely touch.
        let thin = GraspRectangle { jaw: 4.0, ..truth() };
        let (ux, uy) = (0.3f32.sin(), 0.3f32.cos()); // the jaw direction (normal to theta)
        let g = Grasp { x: truth().x + 6.0 * ux, y: truth().y + 6.0 * uy, ..pred(0.3) };
        let v = score(Some(&g), &[thin], &config());
        assert!(v.triangle && !v.triangle_strict, "{v:?}");
        // The label's own triangles pass both, whatever base the prediction carries.
        let [own, _] = thin.to_triangles(4.0);
        let v = score(Some(&Grasp { base: 40.0, ..own }), &[thin], &config());
        assert!(v.triangle && v.triangle_strict, "{v:?}");
    }

    #[test]
    fn report_counts_add_up() {
        let mut r = Report::default();
        let ok = Verdict { triangle: true, triangle_strict: false, rectangle: false };
        let strict = Verdict { triangle: true, triangle_strict: true, rectangle: true };
        r.record(&Outcome::Scored { grasp: Some(pred(0.3)), verdict: ok });
        r.record(&Outcome::Scored { grasp: None, verdict: Verdict::default() });
        r.record(&Outcome::Unlabelled);
        r.record(&Outcome::Failed("broken".into()));
        r.record(&Outcome::Scored { grasp: Some(pred(0.3)), verdict: strict });
        assert_eq!((r.images, r.evaluated, r.skipped, r.failed, r.no_grasp), (5, 4, 1, 1, 1));
        assert_eq!(
            r.metric_lines(),
            [
                "triangle: 50.00% (2/4)".to_string(),
                "triangle strict: 25.00% (1/4)".to_string(),
                "rectangle: 25.00% (1/4)".to_string()
            ]
        );
        assert_eq!(Report::default().triangle().to_string(), "0.00% (0/0)");
        assert_eq!(Ratio { k: 2, n: 3 }.to_string(), "66.67% (2/3)");
    }
}
