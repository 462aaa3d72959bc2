//! The answer of `GET /v1/model`: weights id and file, backend and adapter (and how `auto`
//! chose it), the model configuration and card. The configuration is mirrored field by field from
//! [`ModelConfig`] (built by destructuring it, so that a field added inside does not compile
//! until it is shown here or left out on purpose, and a field renamed inside keeps its name on
//! the wire).

use serde::Serialize;

use crate::backend::wgpu::AdapterSummary;
use crate::backend::{AutoChoice, Backend, CandidateTiming};
use crate::model::{Backbone, Model, ModelConfig};

/// The GPU adapter, on the wire.
#[derive(Clone, Debug, Serialize)]
pub struct AdapterJson {
    /// Adapter name.
    pub name: String,
    /// Graphics API.
    pub api: String,
    /// Device type.
    pub device_type: String,
    /// Driver.
    pub driver: String,
    /// A software adapter (lavapipe)?
    pub is_software: bool,
}

impl From<AdapterSummary> for AdapterJson {
    fn from(a: AdapterSummary) -> Self {
        let AdapterSummary { name, api, device_type, driver, is_software } = a;
        Self { name, api, device_type, driver, is_software }
    }
}

/// How `--backend auto` chose the backend, on the wire.
#[derive(Clone, Debug, Serialize)]
pub struct AutoChoiceJson {
    /// The backend serving, as `--backend` names it (`gpu` or `cpu`).
    pub chosen: String,
    /// Why, with each candidate's time.
    pub reason: String,
    /// Each candidate's timed detection, the GPU first (empty: there was no GPU to time).
    pub timings: Vec<CandidateTimingJson>,
}

/// One candidate of `auto`, on the wire.
#[derive(Clone, Debug, Serialize)]
pub struct CandidateTimingJson {
    /// As `--backend` names it.
    pub backend: String,
    /// As the backend describes itself.
    pub description: String,
    /// Milliseconds of its timed detection; null when it failed.
    pub ms: Option<f64>,
    /// Why it failed; null when it ran.
    pub error: Option<String>,
}

impl From<&AutoChoice> for AutoChoiceJson {
    fn from(a: &AutoChoice) -> Self {
        let AutoChoice { chosen, reason, timings } = a;
        let timing = |t: &CandidateTiming| {
            let CandidateTiming { backend, description, ms } = t;
            CandidateTimingJson {
                backend: backend.to_string(),
                description: description.clone(),
                ms: ms.as_ref().ok().copied(),
                error: ms.as_ref().err().cloned(),
            }
        };
        Self {
            chosen: chosen.to_string(),
            reason: reason.clone(),
            timings: timings.iter().map(timing).collect(),
        }
    }
}

/// The feature extractor, on the wire: `{"kind": "mobilenet_v2"}`, `{"kind": "resnet",
/// "layers": [..]}` or `{"kind": "plain", "channels": [..]}`.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum BackboneJson {
    /// MobileNetV2.
    #[serde(rename = "mobilenet_v2")]
    MobilenetV2,
    /// Bottleneck ResNet.
    Resnet {
        /// Bottleneck blocks in layers 1..4.
        layers: [usize; 4],
    },
    /// A plain CNN.
    Plain {
        /// Channels of groups 1..4.
        channels: [usize; 4],
    },
}

impl From<&Backbone> for BackboneJson {
    fn from(b: &Backbone) -> Self {
        match *b {
            Backbone::MobilenetV2 => BackboneJson::MobilenetV2,
            Backbone::Resnet { layers } => BackboneJson::Resnet { layers },
            Backbone::Plain { channels } => BackboneJson::Plain { channels },
        }
    }
}

/// The model configuration on the wire (docs/model.md names each field).
#[derive(Clone, Debug, Serialize)]
pub struct ModelConfigJson {
    /// Feature extractor.
    pub backbone: BackboneJson,
    /// Stride of the high-level features.
    pub output_stride: usize,
    /// ASPP rates.
    pub aspp_rates: Vec<usize>,
    /// Channels of each ASPP branch and of its projection.
    pub aspp_channels: usize,
    /// Channels of the projected low-level features.
    pub low_level_channels: usize,
    /// Widths of each head's 3x3 layers.
    pub head_channels: Vec<usize>,
    /// Angle bins.
    pub angle_bins: usize,
    /// Side of the square network input.
    pub input_size: usize,
    /// Per-channel mean of the RGB input in [0, 1].
    pub mean: [f32; 3],
    /// Per-channel standard deviation of the RGB input in [0, 1].
    pub std: [f32; 3],
    /// The width map predicts opening / width_scale.
    pub width_scale: f32,
    /// Default triangle base d in network-input pixels.
    pub base: f32,
    /// `align_corners` of every bilinear upsampling.
    pub align_corners: bool,
}

impl From<&ModelConfig> for ModelConfigJson {
    fn from(config: &ModelConfig) -> Self {
        let ModelConfig {
            backbone,
            output_stride,
            aspp_rates,
            aspp_channels,
            low_level_channels,
            head_channels,
            angle_bins,
            input_size,
            mean,
            std,
            width_scale,
            base,
            align_corners,
        } = config;
        Self {
            backbone: backbone.into(),
            output_stride: *output_stride,
            aspp_rates: aspp_rates.clone(),
            aspp_channels: *aspp_channels,
            low_level_channels: *low_level_channels,
            head_channels: head_channels.clone(),
            angle_bins: *angle_bins,
            input_size: *input_size,
            mean: *mean,
            std: *std,
            width_scale: *width_scale,
            base: *base,
            align_corners: *align_corners,
        }
    }
}

/// The answer of `GET /v1/model`.
#[derive(Clone, Debug, Serialize)]
pub struct ModelJson {
    /// Weights id.
    pub model_id: String,
    /// Weights file served.
    pub weights: String,
    /// The backend running the network (its description names the precision too).
    pub backend: String,
    /// The precision the backend runs: `f32`, `bf16` or `f16`.
    pub precision: String,
    /// The GPU adapter, for wgpu backends.
    pub adapter: Option<AdapterJson>,
    /// How `--backend auto` chose the backend; null for a backend named.
    pub auto: Option<AutoChoiceJson>,
    /// The model configuration (docs/model.md).
    pub config: ModelConfigJson,
    /// The `accuracy` entry of the model card, when it has one.
    pub accuracy: Option<serde_json::Value>,
    /// The whole model card (free-form JSON from the weights file, passed on as it is).
    pub card: Option<serde_json::Value>,
    /// Inference workers.
    pub workers: usize,
    /// Most requests a worker runs as one batch (`--max-batch`, `auto` resolved).
    pub max_batch: usize,
    /// Microseconds a worker waits for more requests to fill a batch (`--batch-wait-us`).
    pub batch_wait_us: u64,
}

impl ModelJson {
    /// What is known of `model` served from `weights` on `backend` (chosen as `auto` says,
    /// when it was) by `workers` workers; no batching (`max_batch` 1, `batch_wait_us` 0) until
    /// the caller sets it.
    pub fn new(
        model: &Model,
        weights: String,
        backend: &dyn Backend,
        auto: Option<&AutoChoice>,
        workers: usize,
    ) -> Self {
        Self {
            model_id: model.model_id.clone(),
            weights,
            backend: backend.describe(),
            precision: backend.precision().into(),
            adapter: backend.adapter().map(AdapterJson::from),
            auto: auto.map(AutoChoiceJson::from),
            config: ModelConfigJson::from(&model.config),
            accuracy: model.card.as_ref().and_then(|c| c.get("accuracy")).cloned(),
            card: model.card.clone(),
            workers,
            max_batch: 1,
            batch_wait_us: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_configuration_on_the_wire() {
        let json = serde_json::to_string(&ModelConfigJson::from(&ModelConfig::default())).unwrap();
        assert_eq!(
            json,
            concat!(
                r#"{"backbone":{"kind":"mobilenet_v2"},"output_stride":16,"aspp_rates":[1,2,4,6],"#,
                r#""aspp_channels":256,"low_level_channels":48,"head_channels":[64,32],"#,
                r#""angle_bins":36,"input_size":224,"mean":[0.485,0.456,0.406],"#,
                r#""std":[0.229,0.224,0.225],"width_scale":150.0,"base":40.0,"align_corners":false}"#
            )
        );
    }

    #[test]
    fn auto_choice_on_the_wire() {
        let auto = AutoChoice {
            chosen: "cpu",
            reason: "gpu (g) failed: lost, cpu (c) 3.00 ms per detection: serving on cpu".into(),
            timings: vec![
                CandidateTiming { backend: "gpu", description: "g".into(), ms: Err("lost".into()) },
                CandidateTiming { backend: "cpu", description: "c".into(), ms: Ok(3.0) },
            ],
        };
        let json = serde_json::to_value(AutoChoiceJson::from(&auto)).unwrap();
        assert_eq!(json["chosen"], "cpu");
        assert_eq!(json["reason"], auto.reason.as_str());
        assert_eq!(
            json["timings"],
            serde_json::json!([
                {"backend": "gpu", "description": "g", "ms": null, "error": "lost"},
                {"backend": "cpu", "description": "c", "ms": 3.0, "error": null}
            ])
        );
    }

    #[test]
    fn every_backbone_on_the_wire() {
        let json = |b: Backbone| serde_json::to_string(&BackboneJson::from(&b)).unwrap();
        assert_eq!(json(Backbone::MobilenetV2), r#"{"kind":"mobilenet_v2"}"#);
        assert_eq!(
            json(Backbone::Resnet { layers: [3, 4, 23, 3] }),
            r#"{"kind":"resnet","layers":[3,4,23,3]}"#
        );
        assert_eq!(
            json(Backbone::Plain { channels: [8, 16, 32, 64] }),
            r#"{"kind":"plain","channels":[8,16,32,64]}"#
        );
    }
}
