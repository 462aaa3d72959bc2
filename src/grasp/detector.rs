//! The whole path from an image to grasps in its own pixels: decode, preprocess, the model
//! engine, map decoding, and the mapping back through the region of interest.

use std::time::Instant;

use image::RgbImage;
use thiserror::Error;

use super::decode::{find_grasp_peaks, grasp_at_peak, DecodeConfig, DecodeError};
use super::preprocess::{
    decode_image, preprocess, ImageError, ImageLimits, PreprocessConfig, PreprocessError, Roi,
};
use super::triangle::Grasp;
use crate::backend::{BackendError, Engine};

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
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self { roi: None, top_k: 5, min_confidence: 0.1, base: None }
    }
}

/// Most grasps one request may ask for.
pub const MAX_TOP_K: usize = 100;

/// Milliseconds spent in each stage.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimings {
    /// Image bytes to pixels.
    pub decode_ms: f64,
    /// ROI crop, resize, normalisation.
    pub preprocess_ms: f64,
    /// The network.
    pub inference_ms: f64,
    /// Maps to grasps, mapping back.
    pub postprocess_ms: f64,
}

impl StageTimings {
    /// Sum of the stages.
    pub fn total_ms(&self) -> f64 {
        self.decode_ms + self.preprocess_ms + self.inference_ms + self.postprocess_ms
    }
}

/// The grasps of one image.
#[derive(Clone, Debug)]
pub struct Detection {
    /// Grasps in the image's pixels, best first.
    pub grasps: Vec<Grasp>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// The region of interest used.
    pub roi: Roi,
    /// Where the time went.
    pub timings: StageTimings,
}

/// Why a detection failed. The first three are the caller's fault (bad request), the rest not.
#[derive(Debug, Error)]
pub enum DetectError {
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error(transparent)]
    Preprocess(#[from] PreprocessError),
    #[error("invalid option: {0}")]
    Options(String),
    #[error("model failure: {0}")]
    Model(#[from] BackendError),
    #[error("decoding the network's maps failed: {0}")]
    Decode(#[from] DecodeError),
}

impl DetectError {
    /// True when the request, not the service, is at fault.
    pub fn is_client_error(&self) -> bool {
        matches!(self, Self::Image(_) | Self::Preprocess(_) | Self::Options(_))
    }
}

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
        if let Some(base) = self.base {
            if !(base.is_finite() && base > 0.0 && base <= 100_000.0) {
                return Err(DetectError::Options(format!(
                    "base must be a positive number of pixels, not {base}"
                )));
            }
        }
        Ok(())
    }
}

fn ms_since(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

/// A model engine with the image conventions of its configuration.
pub struct Detector {
    engine: Engine,
    preprocess: PreprocessConfig,
    decode: DecodeConfig,
    /// Limits applied to image bytes.
    pub limits: ImageLimits,
}

impl Detector {
    /// Wraps `engine`, taking input size, normalisation, angle bins, width scale and base from
    /// its model's configuration.
    pub fn new(engine: Engine, limits: ImageLimits) -> Self {
        let c = &engine.model().config;
        let preprocess =
            PreprocessConfig { input_size: c.input_size as u32, mean: c.mean, std: c.std };
        let decode = DecodeConfig {
            angle_bins: c.angle_bins,
            width_scale: c.width_scale,
            base: c.base,
            ..DecodeConfig::default()
        };
        Self { engine, preprocess, decode, limits }
    }

    /// The engine (model and backend).
    pub fn engine(&self) -> &Engine {
        &self.engine
    }

    /// Decodes PNG or JPEG bytes and detects grasps in them.
    pub fn detect_bytes(
        &mut self,
        bytes: &[u8],
        options: &DetectOptions,
    ) -> Result<Detection, DetectError> {
        self.detect_decoded(bytes, options).map(|(detection, _)| detection)
    }

    /// Decodes PNG or JPEG bytes and detects grasps in them; returns the decoded image too (to
    /// draw on). The timings include the decoding.
    pub fn detect_decoded(
        &mut self,
        bytes: &[u8],
        options: &DetectOptions,
    ) -> Result<(Detection, RgbImage), DetectError> {
        options.validate()?;
        let start = Instant::now();
        let image = decode_image(bytes, &self.limits)?;
        let decode_ms = ms_since(start);
        let detection = self.detect_timed(&image, options, decode_ms)?;
        Ok((detection, image))
    }

    /// Detects grasps in a decoded image.
    pub fn detect(
        &mut self,
        image: &RgbImage,
        options: &DetectOptions,
    ) -> Result<Detection, DetectError> {
        self.detect_timed(image, options, 0.0)
    }

    /// [`Self::detect`], its timings saying decoding took `decode_ms`.
    fn detect_timed(
        &mut self,
        image: &RgbImage,
        options: &DetectOptions,
        decode_ms: f64,
    ) -> Result<Detection, DetectError> {
        options.validate()?;
        let roi =
            options.roi.unwrap_or_else(|| Roi::centered_square(image.width(), image.height()));
        let start = Instant::now();
        let (input, transform) = preprocess(image, Some(roi), &self.preprocess)?;
        let preprocess_ms = ms_since(start);

        // Inference is the network up to the confidence map, then the angle and width heads at
        // the peaks (computed there alone on the native backend: see model::peak_heads).
        let start = Instant::now();
        let mut features = self.engine.confidence(&input)?;
        let mut inference_ms = ms_since(start);

        let start = Instant::now();
        let config = DecodeConfig {
            top_k: options.top_k,
            min_confidence: options.min_confidence,
            ..self.decode.clone()
        };
        let peaks = find_grasp_peaks(&features.confidence, 0, &config)?;
        let mut postprocess_ms = ms_since(start);

        let start = Instant::now();
        let points: Vec<(usize, usize)> = peaks.iter().map(|p| (p.x, p.y)).collect();
        let samples = features.heads_at(0, &points)?;
        inference_ms += ms_since(start);

        let start = Instant::now();
        let grasps = peaks
            .iter()
            .zip(&samples)
            .map(|(peak, sample)| {
                let mut mapped =
                    grasp_at_peak(peak, &sample.angle, sample.width, &config)?.mapped(&transform);
                if let Some(base) = options.base {
                    mapped.base = base;
                }
                Ok(mapped)
            })
            .collect::<Result<Vec<_>, DecodeError>>()?;
        postprocess_ms += ms_since(start);
        Ok(Detection {
            grasps,
            width: image.width(),
            height: image.height(),
            roi,
            timings: StageTimings { decode_ms, preprocess_ms, inference_ms, postprocess_ms },
        })
    }
}
