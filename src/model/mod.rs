//! The GNAC model as data: configuration ([`ModelConfig`]), weights files ([`WeightsFile`]),
//! and the architecture as a plan of kernel calls ([`gnac::build`] -> [`Plan`]). Running a
//! plan is the backends' business (`crate::backend`). The network contract is docs/model.md.

mod config;
pub mod gnac;
pub mod graph;
mod weights;

use std::path::Path;

use thiserror::Error;

pub use config::{Backbone, ModelConfig};
pub use graph::{Network, Plan};
pub use weights::{StoredTensor, WeightsFile, CARD_KEY, CONFIG_KEY, MODEL_ID_KEY};

use crate::ops::OpError;
use crate::tensor::{Shape, Tensor};

/// Errors from loading or running a model.
#[derive(Debug, Error)]
pub enum ModelError {
    /// The weights file could not be read from disk.
    #[error("cannot read {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        message: String,
    },
    /// The file is not safetensors, or its metadata lacks the configuration or holds bad JSON.
    #[error("not a valid weights file: {0}")]
    Format(String),
    /// The model configuration does not parse or its values cannot build a network.
    #[error("invalid model configuration: {0}")]
    Config(String),
    /// A tensor the architecture needs is not in the weights file; holds its name.
    #[error("the weights file lacks tensor {0}")]
    MissingTensor(String),
    /// A stored tensor's shape differs from the one the configuration needs.
    #[error("tensor {name} has shape {actual:?}, the configuration needs {expected:?}")]
    TensorShape {
        /// The tensor's name in the weights file.
        name: String,
        /// The shape the configuration needs.
        expected: Vec<usize>,
        /// The shape stored.
        actual: Vec<usize>,
    },
    /// The weights file holds tensors the architecture never reads; holds their names.
    #[error("the weights file holds tensors the configuration does not use: {}", .0.join(", "))]
    ExtraTensors(Vec<String>),
    /// The architecture cannot be planned (a layer defined twice or used with two shapes, an
    /// input that is not RGB, a size the layers refuse).
    #[error("model graph: {0}")]
    Graph(String),
    /// An operation refused its shapes or parameters.
    #[error(transparent)]
    Op(#[from] OpError),
}

/// The three maps the network outputs, at input resolution.
#[derive(Clone, Debug)]
pub struct MapOutputs {
    /// Confidence logits `[N, 2, H, W]` (class 1: graspable).
    pub confidence: Tensor,
    /// Angle-bin logits `[N, k, H, W]`.
    pub angle: Tensor,
    /// Opening / width_scale `[N, 1, H, W]`.
    pub width: Tensor,
}

/// A loaded model: configuration, identity and layers.
pub struct Model {
    /// The variant.
    pub config: ModelConfig,
    /// Short name from the weights file.
    pub model_id: String,
    /// Model card from the weights file.
    pub card: Option<serde_json::Value>,
    network: Network,
}

impl Model {
    /// Loads a weights file: every tensor the configuration needs must be there with its
    /// shape, and nothing else.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        Self::from_file(WeightsFile::open(path)?)
    }

    /// Builds the model from a decoded weights file.
    pub fn from_file(file: WeightsFile) -> Result<Self, ModelError> {
        let size = file.config.input_size;
        let mut layers = graph::FileLayers::new(&file);
        gnac::build(&file.config, Shape::new(1, 3, size, size), &mut layers)?;
        layers.check_all_used()?;
        let network = layers.network;
        Ok(Self { config: file.config, model_id: file.model_id, card: file.card, network })
    }

    /// A model from layers built elsewhere (tests, random initialisation); the layers must
    /// cover the configuration.
    pub fn from_network(
        config: ModelConfig,
        model_id: String,
        network: Network,
    ) -> Result<Self, ModelError> {
        let size = config.input_size;
        gnac::build(&config, Shape::new(1, 3, size, size), &mut &network)?;
        Ok(Self { config, model_id, card: None, network })
    }

    /// The layers.
    pub fn network(&self) -> &Network {
        &self.network
    }

    /// The plan for an input of `input` shape.
    pub fn plan(&self, input: Shape) -> Result<Plan, ModelError> {
        gnac::build(&self.config, input, &mut &self.network)
    }
}
