//! The GNAC model: configuration ([`ModelConfig`]), weights files ([`WeightsFile`]), the
//! architecture as a plan of kernel calls ([`gnac::build`] -> [`Plan`]) and the engines that
//! run a plan on the CPU twins or on wgpu ([`Engine`]). The network contract is docs/model.md.

mod config;
pub mod cpu;
pub mod gnac;
pub mod gpu;
pub mod graph;
pub mod native;
pub mod peak_heads;
mod weights;

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use thiserror::Error;

pub use config::{Backbone, ModelConfig};
pub use graph::{Network, Plan};
pub use peak_heads::HeadSample;
pub use weights::{StoredTensor, WeightsFile, CARD_KEY, CONFIG_KEY, MODEL_ID_KEY};

use crate::gpu::{GpuContext, GpuError};
use crate::ops::OpError;
use crate::tensor::{Shape, Tensor};

/// Errors from loading or running a model.
#[derive(Debug, Error)]
pub enum ModelError {
    #[error("cannot read {path}: {message}")]
    Io { path: String, message: String },
    #[error("not a valid weights file: {0}")]
    Format(String),
    #[error("invalid model configuration: {0}")]
    Config(String),
    #[error("the weights file lacks tensor {0}")]
    MissingTensor(String),
    #[error("tensor {name} has shape {actual:?}, the configuration needs {expected:?}")]
    TensorShape { name: String, expected: Vec<usize>, actual: Vec<usize> },
    #[error("the weights file holds tensors the configuration does not use: {}", .0.join(", "))]
    ExtraTensors(Vec<String>),
    #[error("model graph: {0}")]
    Graph(String),
    #[error(transparent)]
    Op(#[from] OpError),
    #[error(transparent)]
    Gpu(#[from] GpuError),
    #[error(transparent)]
    Precision(#[from] crate::native::PrecisionError),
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

/// Where a model runs.
#[derive(Clone)]
pub enum Backend {
    /// The native CPU kernels (GEMM, multithreaded): the default without a hardware GPU.
    Native(crate::native::NativeOptions),
    /// The CPU twins of the kernels: slow, obviously correct, the reference.
    CpuReference,
    /// WGSL kernels on a wgpu device (hardware or software adapter).
    Wgpu(Arc<GpuContext>),
}

impl Backend {
    /// A short description for logs and responses.
    pub fn describe(&self) -> String {
        match self {
            Self::Native(o) => format!("cpu ({} threads, {})", o.threads, o.precision.name()),
            Self::CpuReference => "cpu-reference".into(),
            Self::Wgpu(ctx) => format!("wgpu: {}", ctx.adapter),
        }
    }
}

/// A plan with what its backend prepared for it.
enum Runner {
    Reference,
    Native(native::NativePlan),
    Gpu(gpu::GpuPlan),
}

struct PreparedPlan {
    plan: Plan,
    runner: Runner,
}

/// Plans kept per engine; more input shapes than this evict the oldest.
const MAX_PLANS: usize = 4;

/// How [`Engine::run_confidence`] + [`Engine::heads_at`] get the angle and width values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum HeadEvaluation {
    /// Only at the requested pixels, where the backend can (the native one): the same values
    /// up to summation order, for a fraction of the heads' cost.
    #[default]
    AtPeaks,
    /// Whole maps on every backend, then read at the pixels.
    Dense,
}

impl std::str::FromStr for HeadEvaluation {
    type Err = ModelError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "peaks" | "at-peaks" => Ok(Self::AtPeaks),
            "dense" => Ok(Self::Dense),
            other => Err(ModelError::Config(format!(
                "unknown head evaluation {other:?}: use peaks or dense"
            ))),
        }
    }
}

/// What the last [`Engine::run_confidence`] left for [`Engine::heads_at`].
enum LastRun {
    /// Dense maps (backends that compute them whole, or [`HeadEvaluation::Dense`]).
    Maps(MapOutputs),
    /// The native plan of this input shape holds the features.
    NativeFeatures(Shape),
}

/// A model bound to a backend, with a prepared plan per input shape seen.
pub struct Engine {
    model: Arc<Model>,
    backend: Backend,
    gpu_weights: Option<gpu::GpuWeights>,
    plans: HashMap<Shape, PreparedPlan>,
    plan_order: Vec<Shape>,
    heads: HeadEvaluation,
    last: Option<LastRun>,
}

impl Engine {
    /// Binds `model` to `backend` (uploads the weights for wgpu).
    pub fn new(model: Arc<Model>, backend: Backend) -> Result<Self, ModelError> {
        let gpu_weights = match &backend {
            Backend::Wgpu(ctx) => Some(gpu::GpuWeights::upload(ctx, model.network())?),
            Backend::CpuReference | Backend::Native(_) => None,
        };
        Ok(Self {
            model,
            backend,
            gpu_weights,
            plans: HashMap::new(),
            plan_order: Vec::new(),
            heads: HeadEvaluation::default(),
            last: None,
        })
    }

    /// The same engine with another [`HeadEvaluation`].
    pub fn with_head_evaluation(mut self, heads: HeadEvaluation) -> Self {
        self.heads = heads;
        self
    }

    /// The model.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    /// The backend.
    pub fn backend(&self) -> &Backend {
        &self.backend
    }

    /// Runs the network on a normalised `[N, 3, H, W]` input.
    pub fn run(&mut self, input: &Tensor) -> Result<MapOutputs, ModelError> {
        self.last = None;
        let model = Arc::clone(&self.model);
        let network = model.network();
        let prepared = self.prepared(input.shape())?;
        match &mut prepared.runner {
            Runner::Gpu(gpu_plan) => gpu_plan.run(input),
            Runner::Native(native_plan) => native_plan.run(network, &prepared.plan, input),
            Runner::Reference => cpu::run(network, &prepared.plan, input),
        }
    }

    /// Runs the network for decoding: returns the confidence logits `[N, 2, H, W]` and keeps
    /// what [`Self::heads_at`] needs. On the native backend with [`HeadEvaluation::AtPeaks`]
    /// the angle and width heads are skipped here; elsewhere the whole maps are computed.
    pub fn run_confidence(&mut self, input: &Tensor) -> Result<Tensor, ModelError> {
        let shape = input.shape();
        if self.heads == HeadEvaluation::AtPeaks && matches!(self.backend, Backend::Native(_)) {
            self.last = None;
            let model = Arc::clone(&self.model);
            let network = model.network();
            let prepared = self.prepared(shape)?;
            let Runner::Native(native_plan) = &mut prepared.runner else {
                unreachable!("native backend, native plan")
            };
            let confidence = native_plan.run_confidence(network, &prepared.plan, input)?;
            self.last = Some(LastRun::NativeFeatures(shape));
            return Ok(confidence);
        }
        let maps = self.run(input)?;
        let confidence = maps.confidence.clone();
        self.last = Some(LastRun::Maps(maps));
        Ok(confidence)
    }

    /// The angle logits and width at output pixels `(x, y)` of batch item `item` of the last
    /// [`Self::run_confidence`] input.
    pub fn heads_at(
        &mut self,
        item: usize,
        points: &[(usize, usize)],
    ) -> Result<Vec<HeadSample>, ModelError> {
        match &self.last {
            None => Err(ModelError::Graph("heads_at needs a run_confidence first".into())),
            Some(LastRun::Maps(maps)) => points
                .iter()
                .map(|&(x, y)| {
                    let (a, w) = (maps.angle.shape(), maps.width.shape());
                    if item >= a.n || x >= a.w || y >= a.h {
                        return Err(ModelError::Graph(format!(
                            "head sample at item {item}, pixel ({x}, {y}) is outside the maps {a}"
                        )));
                    }
                    let angle = (0..a.c).map(|c| maps.angle.at(item, c, y, x)).collect();
                    debug_assert_eq!((w.h, w.w), (a.h, a.w));
                    Ok(HeadSample { angle, width: maps.width.at(item, 0, y, x) })
                })
                .collect(),
            Some(LastRun::NativeFeatures(shape)) => {
                let network = self.model.network();
                let prepared = self
                    .plans
                    .get_mut(shape)
                    .expect("the plan of the last run is kept until the next run");
                let Runner::Native(native_plan) = &mut prepared.runner else {
                    unreachable!("native features, native plan")
                };
                native_plan.heads_at(network, &prepared.plan, item, points)
            }
        }
    }

    /// The prepared plan of `shape`, made on first use (the oldest evicted past [`MAX_PLANS`]).
    fn prepared(&mut self, shape: Shape) -> Result<&mut PreparedPlan, ModelError> {
        if !self.plans.contains_key(&shape) {
            let plan = self.model.plan(shape)?;
            let runner = match (&self.backend, &self.gpu_weights) {
                (Backend::Wgpu(ctx), Some(weights)) => Runner::Gpu(gpu::GpuPlan::new(
                    ctx.clone(),
                    weights,
                    self.model.network(),
                    &plan,
                )?),
                (Backend::Native(options), _) => {
                    Runner::Native(native::NativePlan::new(self.model.network(), &plan, *options))
                }
                _ => Runner::Reference,
            };
            if self.plan_order.len() == MAX_PLANS {
                let oldest = self.plan_order.remove(0);
                self.plans.remove(&oldest);
            }
            self.plan_order.push(shape);
            self.plans.insert(shape, PreparedPlan { plan, runner });
        }
        Ok(self.plans.get_mut(&shape).expect("inserted above"))
    }
}

/// Which backend to run on, as a user picks it (`--backend`, `TRIGRASP_BACKEND`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BackendChoice {
    /// wgpu on a hardware GPU when there is one, else the native CPU kernels.
    #[default]
    Auto,
    /// The native CPU kernels.
    Cpu,
    /// The CPU twins (slow; for checking).
    CpuReference,
    /// wgpu on a hardware GPU.
    Gpu,
    /// wgpu on the software adapter (Mesa lavapipe): the GPU kernels, run on the CPU.
    Software,
}

impl std::str::FromStr for BackendChoice {
    type Err = ModelError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "cpu" | "native" => Ok(Self::Cpu),
            "cpu-reference" | "reference" => Ok(Self::CpuReference),
            "gpu" | "wgpu" => Ok(Self::Gpu),
            "software" | "wgpu-software" | "lavapipe" => Ok(Self::Software),
            other => Err(ModelError::Config(format!(
                "unknown backend {other:?}: use auto, cpu, gpu, software or cpu-reference"
            ))),
        }
    }
}

impl BackendChoice {
    /// Opens the backend with f32 native kernels: creates the GPU context where one is needed.
    pub fn open(self) -> Result<Backend, ModelError> {
        self.open_with(crate::native::PrecisionChoice::F32)
    }

    /// Opens the backend; `precision` applies to the native CPU kernels (it is checked even when
    /// a GPU is picked, so a bad choice fails the same way on every host).
    pub fn open_with(
        self,
        precision: crate::native::PrecisionChoice,
    ) -> Result<Backend, ModelError> {
        use crate::gpu::{AdapterPreference, GpuOptions};
        let native =
            crate::native::NativeOptions { precision: precision.resolve()?, ..Default::default() };
        let wgpu = |adapter| {
            GpuContext::new(GpuOptions { adapter, apis: None })
                .map(|ctx| Backend::Wgpu(Arc::new(ctx)))
        };
        match self {
            Self::Cpu => Ok(Backend::Native(native)),
            Self::CpuReference => Ok(Backend::CpuReference),
            Self::Gpu => Ok(wgpu(AdapterPreference::Hardware)?),
            Self::Software => Ok(wgpu(AdapterPreference::Software)?),
            Self::Auto => Ok(wgpu(AdapterPreference::Hardware).unwrap_or(Backend::Native(native))),
        }
    }
}

/// The shipped weights, relative to the repository root.
pub const SHIPPED_WEIGHTS: &str = "weights/gnac-mbv2.safetensors";

/// Where the shipped weights are: under the working directory, else under the source tree this
/// binary was built from (so `cargo run` works from any folder of a clone).
pub fn default_weights_path() -> std::path::PathBuf {
    let local = std::path::PathBuf::from(SHIPPED_WEIGHTS);
    if local.exists() {
        return local;
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join(SHIPPED_WEIGHTS);
    if built.exists() {
        built
    } else {
        local
    }
}
