//! Reading weights files: safetensors with f32 or f16 tensors (upcast at load) and the model's
//! configuration in the metadata. Batch norm is already folded by the exporter, so each
//! convolution is `{path}.weight` and `{path}.bias`.

use std::collections::BTreeMap;
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use super::{ModelConfig, ModelError};
use crate::ops::conv2d::{Conv2dSpec, Conv2dWeights};

/// Metadata key holding the configuration JSON.
pub const CONFIG_KEY: &str = "trigrasp.config";
/// Metadata key holding the model's short name.
pub const MODEL_ID_KEY: &str = "trigrasp.model_id";
/// Metadata key holding the model card JSON (training facts, accuracy).
pub const CARD_KEY: &str = "trigrasp.card";

/// One tensor, upcast to f32.
#[derive(Clone, Debug)]
pub struct StoredTensor {
    /// Its shape, as stored.
    pub shape: Vec<usize>,
    /// Its values, row-major.
    pub values: Vec<f32>,
}

/// The decoded contents of a weights file: configuration, identity and tensors.
#[derive(Clone, Debug)]
pub struct WeightsFile {
    /// The model configuration.
    pub config: ModelConfig,
    /// Short model name (`trigrasp.model_id`), or "unnamed".
    pub model_id: String,
    /// Model card JSON, when the file has one.
    pub card: Option<serde_json::Value>,
    tensors: BTreeMap<String, StoredTensor>,
}

impl WeightsFile {
    /// Reads a weights file.
    pub fn open(path: &Path) -> Result<Self, ModelError> {
        let bytes = std::fs::read(path).map_err(|e| ModelError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_bytes(&bytes)
    }

    /// Decodes a weights file held in memory.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ModelError> {
        let (_, metadata) =
            SafeTensors::read_metadata(bytes).map_err(|e| ModelError::Format(e.to_string()))?;
        let meta = metadata.metadata().clone().unwrap_or_default();
        let config_json = meta
            .get(CONFIG_KEY)
            .ok_or_else(|| ModelError::Format(format!("metadata has no {CONFIG_KEY} entry")))?;
        let config = ModelConfig::from_json(config_json)?;
        let model_id = meta.get(MODEL_ID_KEY).cloned().unwrap_or_else(|| "unnamed".into());
        let card = match meta.get(CARD_KEY) {
            Some(json) => Some(
                serde_json::from_str(json)
                    .map_err(|e| ModelError::Format(format!("{CARD_KEY} is not JSON: {e}")))?,
            ),
            None => None,
        };
        let file =
            SafeTensors::deserialize(bytes).map_err(|e| ModelError::Format(e.to_string()))?;
        let mut tensors = BTreeMap::new();
        for (name, view) in file.tensors() {
            let values = match view.dtype() {
                Dtype::F32 => view
                    .data()
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect(),
                Dtype::F16 => view
                    .data()
                    .chunks_exact(2)
                    .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
                    .collect(),
                Dtype::BF16 => view
                    .data()
                    .chunks_exact(2)
                    .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32())
                    .collect(),
                other => {
                    return Err(ModelError::Format(format!(
                        "tensor {name} has dtype {other:?}; only F32, F16 and BF16 are read"
                    )))
                }
            };
            tensors.insert(name, StoredTensor { shape: view.shape().to_vec(), values });
        }
        Ok(Self { config, model_id, card, tensors })
    }

    /// Names of all tensors in the file.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// One tensor by name.
    pub fn tensor(&self, name: &str) -> Option<&StoredTensor> {
        self.tensors.get(name)
    }

    /// The weight and bias of convolution `path`, checked against `spec`.
    pub fn conv(&self, path: &str, spec: &Conv2dSpec) -> Result<Conv2dWeights, ModelError> {
        let expect_w = vec![spec.out_channels, spec.in_per_group(), spec.kernel.0, spec.kernel.1];
        let weight = self.expect(&format!("{path}.weight"), &expect_w)?;
        let bias = self.expect(&format!("{path}.bias"), &[spec.out_channels])?;
        Ok(Conv2dWeights { weight, bias })
    }

    fn expect(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, ModelError> {
        let t =
            self.tensors.get(name).ok_or_else(|| ModelError::MissingTensor(name.to_string()))?;
        if t.shape != shape {
            return Err(ModelError::TensorShape {
                name: name.to_string(),
                expected: shape.to_vec(),
                actual: t.shape.clone(),
            });
        }
        Ok(t.values.clone())
    }
}
