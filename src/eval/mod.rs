//! Accuracy of the product's own inference path ([`Detector`]) on the test images of a split:
//! the paper's top-1 triangle metric and the rectangle metric (SPEC section 3). `trigrasp eval`
//! is its command line; docs/accuracy.md ("How `trigrasp eval` scores") says what is counted.
//!
//! - [`dataset`]: label files, split files, the list of test images ([`Sample`]).
//! - [`distance`]: raw frames as a farther or nearer camera would see them
//!   ([`distance::FartherCamera`], `--camera-distance`).
//! - [`metric`]: one prediction against its labels ([`score`]), and the tally ([`Report`]).
//!
//! Each image is decoded, run through [`Detector::run`] with the image's region of interest
//! (the whole crop, or [`dataset::RAW_ROI`] of a raw frame), top-1 and no confidence threshold,
//! and its best grasp scored. A failing image is counted wrong and the run goes on.

pub mod dataset;
pub mod distance;
pub mod metric;

pub use dataset::{
    data_root, list_samples, parse_crop_labels, parse_raw_labels, splits_dir, DatasetError,
    EvalSet, RawLabels, RoiPolicy, Sample, Split, SplitKind, CORNELL_INTRINSICS, RAW_ROI,
    SWEEP_SCALES,
};
pub use metric::{score, JawSize, Outcome, Ratio, Report, ScoringConfig, Verdict};

use crate::grasp::depth_roi::{roi_from_depth, DepthRoiConfig};
use crate::grasp::spatial::DepthImage;
use crate::grasp::{decode_image, DetectOptions, DetectRequest, Detector, MatchCriteria, Roi};
use distance::FartherCamera;

/// How a run is done.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalConfig {
    /// Thresholds of a match.
    pub criteria: MatchCriteria,
    /// Jaw size of the predicted rectangle.
    pub jaw: JawSize,
    /// Base d of the triangle metric in network-input pixels, instead of the model's
    /// configured `base` (`trigrasp eval --base D`).
    pub base: Option<f32>,
    /// The region of interest of raw frames.
    pub raw_roi: RoiPolicy,
    /// The detector's scales ([`DetectOptions::scales`]).
    pub scales: Vec<f32>,
    /// Raw frames as a camera this many times as far away sees them (`None`: as taken).
    pub camera: Option<FartherCamera>,
    /// A progress event every this many images (0: none).
    pub progress_every: usize,
}

impl Default for EvalConfig {
    /// 30 degrees / 0.25, jaw w/2, progress every 50 images.
    fn default() -> Self {
        Self {
            criteria: MatchCriteria::default(),
            jaw: JawSize::default(),
            base: None,
            raw_roi: RoiPolicy::Window,
            scales: vec![1.0],
            camera: None,
            progress_every: 50,
        }
    }
}

/// What a run tells its caller as it goes.
#[derive(Debug)]
pub enum Event<'a> {
    /// One image is done.
    Image {
        /// The image.
        sample: &'a Sample,
        /// What became of it.
        outcome: &'a Outcome,
    },
    /// Every [`EvalConfig::progress_every`] images.
    Progress {
        /// Images done.
        done: usize,
        /// Images in the run.
        total: usize,
        /// The tally so far.
        report: &'a Report,
    },
}

/// The splits whose test ids the weights were not trained on, as their model card says: its
/// `held_out` list, else the splits its `accuracy` was measured on (cards before `held_out`
/// existed validated on exactly the test sets they held out). `None`: the card does not say
/// (no card, or one without either entry).
pub fn held_out_splits(card: Option<&serde_json::Value>) -> Option<Vec<String>> {
    let card = card?;
    if let Some(list) = card.get("held_out").and_then(|v| v.as_array()) {
        return Some(list.iter().filter_map(|v| v.as_str().map(str::to_owned)).collect());
    }
    card.get("accuracy").and_then(|a| a.as_object()).map(|a| a.keys().cloned().collect())
}

/// The base d, in the pixels of an image whose region of interest is `roi`, of a model whose
/// `base` is `model_base` network-input pixels at input side `input_size` (the scale the
/// detector maps its grasps by).
pub fn base_in_image(model_base: f32, input_size: usize, roi: &Roi) -> f32 {
    model_base * roi.w as f32 / input_size as f32
}

/// Detects and scores one image. Any failure (image, labels, detection) is an
/// [`Outcome::Failed`] naming it; an image without ground truth is [`Outcome::Unlabelled`] and is
/// not run.
pub fn evaluate_sample(detector: &mut Detector, sample: &Sample, config: &EvalConfig) -> Outcome {
    let camera = config.camera.filter(|_| sample.set == EvalSet::Raw);
    let truths = match sample.read_labels() {
        Ok(t) if t.is_empty() => return Outcome::Unlabelled,
        Ok(t) => match &camera {
            Some(c) => t.iter().map(|r| c.rectangle(r)).collect(),
            None => t,
        },
        Err(e) => return Outcome::Failed(e.to_string()),
    };
    let bytes = match std::fs::read(&sample.image) {
        Ok(b) => b,
        Err(e) => return Outcome::Failed(format!("cannot read {}: {e}", sample.image.display())),
    };
    let image = match decode_image(&bytes, &detector.limits) {
        Ok(img) => match &camera {
            Some(c) => c.image(&img),
            None => img,
        },
        Err(e) => return Outcome::Failed(format!("{}: {e}", sample.image.display())),
    };
    let mut roi = sample.roi(image.width(), image.height(), config.raw_roi);
    if sample.set == EvalSet::Raw && config.raw_roi == RoiPolicy::Depth {
        roi = match depth_roi(sample, roi, camera.as_ref()) {
            Ok(roi) => roi,
            Err(why) => return Outcome::Failed(why),
        };
    }
    let model = &detector.engine().model().config;
    let base = base_in_image(config.base.unwrap_or(model.base), model.input_size, &roi);
    let options = DetectOptions {
        roi: Some(roi),
        top_k: 1,
        min_confidence: 0.0,
        base: Some(base),
        scales: config.scales.clone(),
    };
    match detector.run(&DetectRequest::decoded(&image).with_options(options)) {
        Ok(detection) => {
            let grasp = detection.grasps.first().copied();
            let scoring = ScoringConfig { criteria: config.criteria, base, jaw: config.jaw };
            Outcome::Scored { grasp, verdict: score(grasp.as_ref(), &truths, &scoring) }
        }
        Err(e) => Outcome::Failed(format!("{}: {e}", sample.image.display())),
    }
}

/// The region of a raw frame chosen from its depth ([`RoiPolicy::Depth`]), the table looked for
/// in `around`, the depth as `camera` sees it where one is given; the error names the file.
pub fn depth_roi(
    sample: &Sample,
    around: Roi,
    camera: Option<&FartherCamera>,
) -> Result<Roi, String> {
    let path = sample.depth.as_ref().ok_or_else(|| format!("{}: no depth image", sample.name))?;
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let depth =
        DepthImage::from_png(&bytes, 0.001).map_err(|e| format!("{}: {e}", path.display()))?;
    let depth = match camera {
        Some(c) => c.depth(&depth).map_err(|e| format!("{}: {e}", path.display()))?,
        None => depth,
    };
    roi_from_depth(&depth, &CORNELL_INTRINSICS, &around, &DepthRoiConfig::default())
        .map(|chosen| chosen.roi)
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// Evaluates every sample in order, telling `observer` about each image and the progress.
pub fn evaluate(
    detector: &mut Detector,
    samples: &[Sample],
    config: &EvalConfig,
    observer: &mut dyn FnMut(Event<'_>),
) -> Report {
    let mut report = Report::default();
    for (i, sample) in samples.iter().enumerate() {
        let outcome = evaluate_sample(detector, sample, config);
        report.record(&outcome);
        observer(Event::Image { sample, outcome: &outcome });
        let done = i + 1;
        if config.progress_every > 0 && (done % config.progress_every == 0 || done == samples.len())
        {
            observer(Event::Progress { done, total: samples.len(), report: &report });
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::held_out_splits;
    use serde_json::json;

    #[test]
    fn held_out_comes_from_the_card() {
        assert_eq!(held_out_splits(None), None);
        assert_eq!(held_out_splits(Some(&json!({"golden": true}))), None);
        let old = json!({"accuracy": {"iw": {}, "ow": {}}});
        assert_eq!(held_out_splits(Some(&old)), Some(vec!["iw".to_string(), "ow".to_string()]));
        let all_data = json!({"held_out": [], "accuracy": {"iw": {}}});
        assert_eq!(held_out_splits(Some(&all_data)), Some(vec![]));
        let per_split = json!({"held_out": ["ow"]});
        assert_eq!(held_out_splits(Some(&per_split)), Some(vec!["ow".to_string()]));
    }
}
