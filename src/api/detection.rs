//! The answer to a detection (`POST /v1/grasps`, `trigrasp predict --json`; SPEC section 4),
//! built from a [`Detection`].

use serde::Serialize;

use super::spatial::SpatialJson;
use crate::grasp::{Detection, Grasp};

/// One grasp on the wire.
#[derive(Debug, Serialize)]
pub struct GraspJson {
    /// Grasp point, x (column) in image pixels.
    pub x: f32,
    /// Grasp point, y (row, downwards) in image pixels.
    pub y: f32,
    /// Radians in [0, 2*pi), counter-clockwise on screen from +x, apex towards base.
    pub theta: f32,
    /// The same in degrees.
    pub theta_deg: f32,
    /// Opening: apex to base line, pixels.
    pub w: f32,
    /// Base: distance between the two base fingers, pixels.
    pub d: f32,
    /// In [0, 1].
    pub confidence: f32,
    /// The single finger, [x, y].
    pub apex: [f32; 2],
    /// The two base fingers, [[x, y], [x, y]].
    pub fingers: [[f32; 2]; 2],
    /// The scale of the region it was found at (multi-scale detections only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale: Option<f32>,
    /// The grasp in metres (requests with depth only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spatial: Option<SpatialJson>,
}

impl From<&Grasp> for GraspJson {
    fn from(g: &Grasp) -> Self {
        let apex = g.apex();
        let [f1, f2] = g.fingers();
        Self {
            x: g.x,
            y: g.y,
            theta: g.theta,
            theta_deg: g.theta.to_degrees(),
            w: g.width,
            d: g.base,
            confidence: g.confidence,
            apex: [apex.x, apex.y],
            fingers: [[f1.x, f1.y], [f2.x, f2.y]],
            scale: None,
            spatial: None,
        }
    }
}

/// Image size on the wire.
#[derive(Debug, Serialize)]
pub struct ImageJson {
    /// Width of the decoded image, pixels.
    pub width: u32,
    /// Height of the decoded image, pixels.
    pub height: u32,
}

/// Per-stage milliseconds on the wire.
#[derive(Debug, Serialize)]
pub struct TimingsJson {
    /// Image bytes to pixels, ms.
    pub decode: f64,
    /// ROI crop, resize and normalisation (and choosing the ROI from depth), ms.
    pub preprocess: f64,
    /// The network, ms.
    pub inference: f64,
    /// Maps to grasps and mapping them back to the image, ms.
    pub postprocess: f64,
    /// Sum of the four stages, ms.
    pub total: f64,
}

/// The answer to one detection request.
#[derive(Debug, Serialize)]
pub struct DetectionJson {
    /// The grasps found, in image pixels, best first.
    pub grasps: Vec<GraspJson>,
    /// Size of the image the grasps are in.
    pub image: ImageJson,
    /// Region of interest used, [x, y, w, h].
    pub roi: [u32; 4],
    /// Model id of the weights.
    pub model: String,
    /// Backend that ran the network.
    pub backend: String,
    /// Where the time went, per stage, in milliseconds.
    pub timings_ms: TimingsJson,
    /// Requests in the batch of the network this one ran in (1: alone; `--max-batch`).
    pub batch_size: usize,
}

impl DetectionJson {
    /// The wire form of `detection`, made by `model` on `backend`.
    pub fn new(detection: &Detection, model: &str, backend: &str) -> Self {
        let t = &detection.timings;
        let r = detection.roi;
        Self {
            grasps: detection
                .grasps
                .iter()
                .enumerate()
                .map(|(i, g)| GraspJson {
                    scale: detection.scales.get(i).copied(),
                    spatial: detection
                        .spatial
                        .as_ref()
                        .map(|s| SpatialJson::new(s.get(i).and_then(Option::as_ref))),
                    ..GraspJson::from(g)
                })
                .collect(),
            image: ImageJson { width: detection.width, height: detection.height },
            roi: [r.x, r.y, r.w, r.h],
            model: model.to_string(),
            backend: backend.to_string(),
            timings_ms: TimingsJson {
                decode: t.decode_ms,
                preprocess: t.preprocess_ms,
                inference: t.inference_ms,
                postprocess: t.postprocess_ms,
                total: t.total_ms(),
            },
            batch_size: detection.batch_size,
        }
    }
}
