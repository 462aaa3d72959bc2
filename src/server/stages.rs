//! The stages a grasp request goes through, as the metrics and the latency summary name them.

use crate::grasp::StageTimings;

/// One timed stage of a grasp request.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stage {
    /// Waiting in the queue for a worker.
    Queue,
    /// Image bytes to pixels.
    Decode,
    /// ROI crop, resize, normalisation.
    Preprocess,
    /// The network.
    Inference,
    /// Maps to grasps (and drawing, for the overlay).
    Postprocess,
    /// The whole request as the handler saw it: body read, queue, work, answer.
    Request,
}

impl Stage {
    /// Every stage, in the order of the path.
    pub const ALL: [Stage; 6] = [
        Stage::Queue,
        Stage::Decode,
        Stage::Preprocess,
        Stage::Inference,
        Stage::Postprocess,
        Stage::Request,
    ];

    /// The label value / JSON key.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Queue => "queue",
            Stage::Decode => "decode",
            Stage::Preprocess => "preprocess",
            Stage::Inference => "inference",
            Stage::Postprocess => "postprocess",
            Stage::Request => "request",
        }
    }
}

/// Milliseconds per stage of one request.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageSample {
    /// Time in the queue.
    pub queue_ms: f64,
    /// The detector's stages.
    pub detector: StageTimings,
    /// Extra postprocessing outside the detector (drawing + PNG encoding of an overlay).
    pub extra_postprocess_ms: f64,
    /// The whole request.
    pub request_ms: f64,
}

impl StageSample {
    /// `(stage, milliseconds)` for every stage.
    pub fn iter(&self) -> impl Iterator<Item = (Stage, f64)> {
        let t = &self.detector;
        [
            (Stage::Queue, self.queue_ms),
            (Stage::Decode, t.decode_ms),
            (Stage::Preprocess, t.preprocess_ms),
            (Stage::Inference, t.inference_ms),
            (Stage::Postprocess, t.postprocess_ms + self.extra_postprocess_ms),
            (Stage::Request, self.request_ms),
        ]
        .into_iter()
    }
}
