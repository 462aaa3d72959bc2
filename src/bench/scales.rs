//! `trigrasp bench scales`: what multi-scale detection costs. The whole detector
//! ([`Detector::run`] on a decoded frame: preprocess, network, decoding, the merge) at each
//! set of scales, with the heads at the peaks and dense, timed in one process with the runs of
//! every configuration interleaved (so background load falls on all of them alike); each row's
//! cost per extra scale is its median minus the one-scale median of the same heads, over the
//! scales it adds.

use std::path::PathBuf;
use std::sync::Arc;

use serde::Serialize;
use thiserror::Error;

use super::Spread;
use crate::backend::PrecisionChoice;
use crate::backend::{BackendChoice, BackendError, Engine, HeadEvaluation};
use crate::grasp::{
    decode_image, DetectError, DetectOptions, DetectRequest, Detector, ImageLimits,
};
use crate::model::{Model, ModelError};

/// Errors of the scales benchmark.
#[derive(Debug, Error)]
pub enum ScalesBenchError {
    /// Loading the weights failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Opening the backend failed.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// A detection failed.
    #[error(transparent)]
    Detect(#[from] DetectError),
    /// The frame could not be read or decoded.
    #[error("input image {path}: {message}")]
    Image {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// Nothing to measure.
    #[error("{0}")]
    Config(String),
}

/// What to measure.
#[derive(Clone, Debug)]
pub struct ScalesBenchConfig {
    /// The weights file.
    pub weights: PathBuf,
    /// The backend.
    pub backend: BackendChoice,
    /// The native backend's arithmetic.
    pub precision: PrecisionChoice,
    /// The frame (PNG or JPEG), run with the default region (the centred square).
    pub image: PathBuf,
    /// The sets of scales; the first must be `[1]`, the baseline of the per-scale cost.
    pub scale_sets: Vec<Vec<f32>>,
    /// Head evaluations measured (each with its own engine).
    pub heads: Vec<HeadEvaluation>,
    /// Untimed detections of every configuration first.
    pub warmup: usize,
    /// Timed detections of every configuration.
    pub runs: usize,
}

/// The scale sets `bench/run` measures: one scale, `auto` (1, 0.67), three scales.
pub fn default_scale_sets() -> Vec<Vec<f32>> {
    vec![vec![1.0], crate::grasp::AUTO_SCALES.to_vec(), vec![1.0, 0.75, 0.5]]
}

/// One configuration's times.
#[derive(Clone, Debug, Serialize)]
pub struct ScalesRow {
    /// `peaks` or `dense`.
    pub heads: String,
    /// The scales.
    pub scales: Vec<f32>,
    /// The detection (preprocess + inference + postprocess, no image decoding), milliseconds.
    #[serde(flatten)]
    pub spread: Spread,
    /// Median of the network alone (the detector's `inference_ms`), milliseconds.
    pub inference_median_ms: f64,
    /// This row's median over the one-scale median of the same heads.
    pub ratio_to_one_scale: f64,
    /// `(median - one-scale median) / (scales - 1)`; `None` for the one-scale row.
    pub ms_per_extra_scale: Option<f64>,
}

/// The report.
#[derive(Clone, Debug, Serialize)]
pub struct ScalesBenchReport {
    /// Model id.
    pub model_id: String,
    /// Backend description.
    pub backend: String,
    /// The network's input side.
    pub input_size: usize,
    /// The frame's size.
    pub image_size: [u32; 2],
    /// Every configuration, heads then scale sets in the order asked.
    pub rows: Vec<ScalesRow>,
}

fn heads_name(heads: HeadEvaluation) -> &'static str {
    match heads {
        HeadEvaluation::AtPeaks => "peaks",
        HeadEvaluation::Dense => "dense",
    }
}

/// Runs the benchmark.
pub fn bench_scales(config: &ScalesBenchConfig) -> Result<ScalesBenchReport, ScalesBenchError> {
    if config.scale_sets.first().map(Vec::as_slice) != Some(&[1.0][..]) {
        return Err(ScalesBenchError::Config(
            "the first scale set must be 1 (the baseline)".into(),
        ));
    }
    if config.heads.is_empty() || config.runs == 0 {
        return Err(ScalesBenchError::Config("nothing to measure: no heads or no runs".into()));
    }
    let failed = |message: String| ScalesBenchError::Image { path: config.image.clone(), message };
    let bytes = std::fs::read(&config.image).map_err(|e| failed(e.to_string()))?;
    let image = decode_image(&bytes, &ImageLimits::default()).map_err(|e| failed(e.to_string()))?;
    let model = Arc::new(Model::load(&config.weights)?);
    let mut detectors = Vec::new();
    for &heads in &config.heads {
        let backend = config.backend.open_with(config.precision)?;
        let engine = Engine::new(model.clone(), backend)?.with_head_evaluation(heads);
        detectors.push((heads, Detector::new(engine, ImageLimits::default())));
    }
    let backend = detectors[0].1.engine().backend().describe();
    let options: Vec<DetectOptions> = config
        .scale_sets
        .iter()
        .map(|scales| DetectOptions { scales: scales.clone(), ..DetectOptions::default() })
        .collect();
    for o in &options {
        o.validate()?;
    }
    let requests: Vec<DetectRequest> =
        options.iter().map(|o| DetectRequest::decoded(&image).with_options(o.clone())).collect();
    // times[d][s]: (total, inference) per run.
    let mut times = vec![vec![Vec::new(); options.len()]; detectors.len()];
    for run in 0..config.warmup + config.runs {
        for (d, (_, detector)) in detectors.iter_mut().enumerate() {
            for (s, request) in requests.iter().enumerate() {
                let t = detector.run(request)?.timings;
                if run >= config.warmup {
                    times[d][s].push((t.total_ms(), t.inference_ms));
                }
            }
        }
    }
    let mut rows = Vec::new();
    for (d, (heads, _)) in detectors.iter().enumerate() {
        let mut one = None;
        for (s, scales) in config.scale_sets.iter().enumerate() {
            let total = times[d][s].iter().map(|t| t.0).collect();
            let spread = Spread::from_ms(total).expect("runs > 0");
            let inference =
                Spread::from_ms(times[d][s].iter().map(|t| t.1).collect()).expect("runs > 0");
            let base: f64 = *one.get_or_insert(spread.median_ms);
            let extra = scales.len().saturating_sub(1);
            rows.push(ScalesRow {
                heads: heads_name(*heads).into(),
                scales: scales.clone(),
                spread,
                inference_median_ms: inference.median_ms,
                ratio_to_one_scale: spread.median_ms / base,
                ms_per_extra_scale: (extra > 0).then(|| (spread.median_ms - base) / extra as f64),
            });
        }
    }
    let c = &model.config;
    Ok(ScalesBenchReport {
        model_id: model.model_id.clone(),
        backend,
        input_size: c.input_size,
        image_size: [image.width(), image.height()],
        rows,
    })
}

impl std::fmt::Display for ScalesBenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "model {} on {}, input {}, frame {}x{} (centred square), detections interleaved",
            self.model_id, self.backend, self.input_size, self.image_size[0], self.image_size[1]
        )?;
        writeln!(
            f,
            "{:<6} {:<14} {:>10} {:>8} {:>8} {:>12} {:>8} {:>14}",
            "heads",
            "scales",
            "median ms",
            "p90",
            "runs",
            "inference ms",
            "ratio",
            "ms/extra scale"
        )?;
        for r in &self.rows {
            let scales: Vec<String> = r.scales.iter().map(|s| s.to_string()).collect();
            let extra = r.ms_per_extra_scale.map_or("-".into(), |ms| format!("{ms:.2}"));
            writeln!(
                f,
                "{:<6} {:<14} {:>10.2} {:>8.2} {:>8} {:>12.2} {:>7.2}x {:>14}",
                r.heads,
                scales.join(","),
                r.spread.median_ms,
                r.spread.p90_ms,
                r.spread.runs,
                r.inference_median_ms,
                r.ratio_to_one_scale,
                extra
            )?;
        }
        Ok(())
    }
}
