//! The model configuration: every GNAC variant is one of these, stored as JSON in the weights
//! file's metadata (key `trigrasp.config`). See docs/model.md.

use serde::{Deserialize, Serialize};

use super::ModelError;

/// The feature extractor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Backbone {
    /// torchvision's MobileNetV2 (width 1.0): the ImageNet-pretrained backbone at hand.
    #[serde(rename = "mobilenet_v2")]
    MobilenetV2,
    /// Bottleneck ResNet with these blocks per layer (`[3, 4, 23, 3]` is ResNet-101).
    Resnet {
        /// Bottleneck blocks in layers 1..4.
        layers: [usize; 4],
    },
    /// A plain CNN of 4 groups of two 3x3 convolutions.
    Plain {
        /// Channels of groups 1..4.
        channels: [usize; 4],
    },
}

/// A GNAC variant: backbone, ASPP, decoder, heads, input and output conventions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Feature extractor.
    pub backbone: Backbone,
    /// Stride of the high-level features: 8 or 16.
    pub output_stride: usize,
    /// ASPP rates; empty for no ASPP, else `rates[0] == 1` (the 1x1 branch).
    pub aspp_rates: Vec<usize>,
    /// Channels of each ASPP branch and of its projection.
    pub aspp_channels: usize,
    /// Channels of the projected low-level features.
    pub low_level_channels: usize,
    /// Widths of each head's 3x3 layers.
    pub head_channels: Vec<usize>,
    /// Angle bins k over [0, 2*pi); bin j is centred on j * 2*pi / k.
    pub angle_bins: usize,
    /// Side of the square network input.
    pub input_size: usize,
    /// Per-channel mean of the RGB input in [0, 1].
    pub mean: [f32; 3],
    /// Per-channel standard deviation of the RGB input in [0, 1].
    pub std: [f32; 3],
    /// The width map predicts opening / width_scale (network-input pixels).
    pub width_scale: f32,
    /// Default triangle base d in network-input pixels.
    pub base: f32,
    /// `align_corners` of every bilinear upsampling.
    pub align_corners: bool,
}

impl Default for ModelConfig {
    /// The shipped variant: MobileNetV2, output stride 16, ASPP [1, 2, 4, 6].
    fn default() -> Self {
        Self {
            backbone: Backbone::MobilenetV2,
            output_stride: 16,
            aspp_rates: vec![1, 2, 4, 6],
            aspp_channels: 256,
            low_level_channels: 48,
            head_channels: vec![64, 32],
            angle_bins: 36,
            input_size: 224,
            mean: [0.485, 0.456, 0.406],
            std: [0.229, 0.224, 0.225],
            width_scale: 150.0,
            base: 40.0,
            align_corners: false,
        }
    }
}

impl ModelConfig {
    /// Parses and validates the JSON of docs/model.md.
    pub fn from_json(json: &str) -> Result<Self, ModelError> {
        let config: Self =
            serde_json::from_str(json).map_err(|e| ModelError::Config(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// The JSON form.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a config always serialises")
    }

    /// Checks the values that the graph builder relies on.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        if ![8, 16].contains(&self.output_stride) {
            return bad(format!("output_stride must be 8 or 16, not {}", self.output_stride));
        }
        if !self.aspp_rates.is_empty() && self.aspp_rates[0] != 1 {
            return bad(format!(
                "aspp_rates must start with 1 (the 1x1 branch): {:?}",
                self.aspp_rates
            ));
        }
        if self.aspp_rates.contains(&0) {
            return bad(format!("aspp_rates must be positive: {:?}", self.aspp_rates));
        }
        if self.aspp_channels == 0 || self.low_level_channels == 0 || self.angle_bins == 0 {
            return bad("aspp_channels, low_level_channels and angle_bins must be positive".into());
        }
        if self.head_channels.is_empty() || self.head_channels.contains(&0) {
            return bad(format!(
                "head_channels must be non-empty and positive: {:?}",
                self.head_channels
            ));
        }
        if self.input_size < 16 {
            return bad(format!("input_size {} is below 16", self.input_size));
        }
        // Written as negations so that NaN fails too.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        let not_positive =
            self.std.iter().any(|s| !(*s > 0.0)) || !(self.width_scale > 0.0) || !(self.base > 0.0);
        if not_positive {
            return bad("std, width_scale and base must be positive".into());
        }
        match self.backbone {
            Backbone::Resnet { layers } if layers.contains(&0) => {
                bad(format!("resnet layers must be positive: {layers:?}"))
            }
            Backbone::Plain { channels } if channels.contains(&0) => {
                bad(format!("plain channels must be positive: {channels:?}"))
            }
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_of_docs_model_md_round_trips() {
        let json = r#"{"backbone": {"kind": "mobilenet_v2"}, "output_stride": 16, "aspp_rates": [1, 2, 4, 6],
            "aspp_channels": 256, "low_level_channels": 48, "head_channels": [64, 32], "angle_bins": 36,
            "input_size": 224, "mean": [0.485, 0.456, 0.406], "std": [0.229, 0.224, 0.225],
            "width_scale": 150.0, "base": 40.0, "align_corners": false}"#;
        let config = ModelConfig::from_json(json).unwrap();
        assert_eq!(config, ModelConfig::default());
        assert_eq!(ModelConfig::from_json(&config.to_json()).unwrap(), config);
        let resnet = r#"{"kind": "resnet", "layers": [3, 4, 23, 3]}"#;
        assert_eq!(
            serde_json::from_str::<Backbone>(resnet).unwrap(),
            Backbone::Resnet { layers: [3, 4, 23, 3] }
        );
    }

    #[test]
    fn invalid_configs_are_refused_with_reasons() {
        let c = ModelConfig { aspp_rates: vec![6, 12], ..ModelConfig::default() };
        assert!(matches!(c.validate(), Err(ModelError::Config(m)) if m.contains("start with 1")));
        let c = ModelConfig { output_stride: 4, ..ModelConfig::default() };
        assert!(c.validate().is_err());
        assert!(ModelConfig::from_json(r#"{"backbone": {"kind": "vgg"}}"#).is_err());
    }
}
