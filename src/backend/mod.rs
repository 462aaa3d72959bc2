//! Where a model runs. A [`Backend`] loads a [`Model`] ([`LoadedModel`]: weights uploaded or
//! packed once) and prepares it per input shape ([`PreparedPlan`]: values allocated, the graph
//! re-planned as the backend likes: fusion, channels-last, heads at the peaks). [`Engine`] keeps
//! one prepared plan per input shape seen.
//!
//! One folder per backend, each owning its kernels and its plan runner:
//! - [`reference`]: the CPU twins of the kernels, obviously correct, the oracle of the others;
//! - [`native`]: the fast CPU kernels (GEMM, AMX bf16, channels-last, heads at the peaks);
//! - [`wgpu`]: the WGSL kernels on a wgpu device (a hardware GPU or Mesa's software adapter).
//!
//! Decoding reads the confidence map first and the angle and width heads only at its peaks:
//! [`PreparedPlan::confidence`] returns [`Features`], which borrow the plan, so heads cannot be
//! read from a run other than the one that made them (the compiler refuses it).
//! [`PreparedPlan::grasp_points`] is the detector's whole step: by default that confidence
//! map, the peaks searched on the host, then the heads; the wgpu plan searches the peaks and
//! evaluates the heads at them on the device and reads back only the result.

mod auto;
mod engine;
pub mod native;
mod precision;
pub mod reference;
pub mod required;
pub mod wgpu;

use std::sync::Arc;
use std::time::Instant;

use thiserror::Error;

pub use auto::{
    decide, spread_pixels, time_detection, timing_search, AutoChoice, AutoOptions, CandidateTiming,
    OpenedBackend,
};
pub use engine::{Engine, DEFAULT_PLAN_CAPACITY};
pub use precision::{PrecisionChoice, PrecisionError};
pub use required::HardwarePath;

use crate::model::{MapOutputs, Model, ModelError, Plan};
use crate::ops::peaks::{Peak, PeakSearch};
use crate::ops::OpError;
use crate::tensor::Tensor;

/// Errors from preparing or running a model on a backend.
#[derive(Debug, Error)]
pub enum BackendError {
    /// The weights or the model's configuration are at fault: fix or replace the weights file.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The precision asked for does not run on this backend or machine: ask for another.
    #[error(transparent)]
    Precision(#[from] PrecisionError),
    /// What the caller handed over cannot run (head samples outside the maps, an input of
    /// another shape than the plan's): fix the call.
    #[error("input refused: {0}")]
    Input(String),
    /// No device to run on (no adapter of the kind asked for, or it refused to open; auto found
    /// no backend that runs): pick another backend, or install the driver.
    #[error("no device: {0}")]
    Unavailable(String),
    /// The device lacks the memory, or a binding limit, for this input: send a smaller input or
    /// batch.
    #[error("out of device memory: {0}")]
    OutOfMemory(String),
    /// The device stopped answering (lost, or a read-back failed): reopen it (restart the
    /// service).
    #[error("device lost: {0}")]
    DeviceLost(String),
    /// A fault of trigrasp itself (a plan that does not hold together, an op refusing a shape
    /// the plan gave it): report it.
    #[error("internal error: {0}")]
    Internal(String),
}

impl From<OpError> for BackendError {
    /// An op refusing its call inside a prepared plan: the plan fixed every shape, so the fault
    /// is trigrasp's.
    fn from(e: OpError) -> Self {
        Self::Internal(e.to_string())
    }
}

/// The angle logits and the width value at one output pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct HeadSample {
    /// Angle-bin logits (k values).
    pub angle: Vec<f32>,
    /// Opening / width_scale.
    pub width: f32,
}

/// How [`PreparedPlan::confidence`] gets the angle and width values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum HeadEvaluation {
    /// Only at the requested pixels, where the backend can (the native one, and wgpu on the
    /// device): the same values up to summation order, for a fraction of the heads' cost.
    #[default]
    AtPeaks,
    /// Whole maps on every backend, then read at the pixels.
    Dense,
}

/// A place where models run.
pub trait Backend: Send + Sync {
    /// A short description for logs and responses, e.g. `cpu (2 threads, f32)`; it names the
    /// precision that runs.
    fn describe(&self) -> String;

    /// The precision the backend runs (`f32`, `bf16`, `f16`).
    fn precision(&self) -> &'static str;

    /// Binds `model` to this backend: uploads or packs what every plan of it shares.
    fn load(&self, model: Arc<Model>) -> Result<Box<dyn LoadedModel>, BackendError>;

    /// The wgpu adapter the backend runs on, if it runs on one.
    fn adapter(&self) -> Option<wgpu::AdapterSummary> {
        None
    }

    /// Whether the backend runs on this host's cores with kernels of its own (the native
    /// backend): what benchmarks compare with the host's GEMM peak and always profile.
    fn runs_host_kernels(&self) -> bool {
        false
    }

    /// A run of one convolution `layer` alone on this backend's kernels, from `input` (plus
    /// `residual`) into channels `offset..` of `output`, for benchmarks that time layers one by
    /// one; `None` where the backend runs layers only as a whole plan (the default).
    fn conv_layer_run<'a>(
        &self,
        _layer: &'a crate::model::graph::ConvLayer,
        _input: ConvLayerInput,
    ) -> Option<ConvLayerRun<'a>> {
        None
    }
}

/// The tensors one convolution run alone reads and writes ([`Backend::conv_layer_run`]).
pub struct ConvLayerInput {
    /// The layer's input.
    pub input: Tensor,
    /// Added before the activation, if the layer has a residual.
    pub residual: Option<Tensor>,
    /// Written at channels `offset..`.
    pub output: Tensor,
    /// The first output channel the layer writes.
    pub offset: crate::ops::ChannelOffset,
}

/// One convolution layer's run, repeatable ([`Backend::conv_layer_run`]).
pub type ConvLayerRun<'a> = Box<dyn FnMut() -> Result<(), BackendError> + 'a>;

/// A model bound to a backend.
pub trait LoadedModel: Send {
    /// Prepares `plan` (one input shape) of the model.
    fn prepare(&self, plan: Plan) -> Result<Box<dyn PreparedPlan>, BackendError>;
}

/// A plan ready to run: its values allocated, its dispatches or kernels chosen.
pub trait PreparedPlan: Send {
    /// Runs the network on a normalised `[N, 3, H, W]` input: the three maps.
    fn run(&mut self, input: &Tensor) -> Result<MapOutputs, BackendError>;

    /// Runs the network for decoding: the confidence logits, and the angle and width heads
    /// readable at chosen pixels. A backend that can evaluate the heads at those pixels alone
    /// does so under [`HeadEvaluation::AtPeaks`]; the default computes the whole maps.
    fn confidence(
        &mut self,
        input: &Tensor,
        heads: HeadEvaluation,
    ) -> Result<Features<'_>, BackendError> {
        _ = heads;
        Ok(Features::dense(self.run(input)?))
    }

    /// Runs the network and the peak search: every batch item's grasp points (its confidence
    /// peaks, best first, and the heads there). The default searches the peaks on the host
    /// ([`grasp_points_on_host`]); a backend that can search them on its device, next to the
    /// network, overrides it.
    fn grasp_points(
        &mut self,
        input: &Tensor,
        search: &PeakSearch,
        heads: HeadEvaluation,
    ) -> Result<GraspPoints, BackendError> {
        grasp_points_on_host(self.confidence(input, heads)?, search)
    }

    /// Bytes the last run read back from its device, where the backend has one (traffic checks:
    /// the detector's path reads back a few records, `run` three maps).
    fn read_back_bytes(&self) -> Option<u64> {
        None
    }

    /// Starts timing every plan node from the next run on, where the backend can (benchmarks).
    fn enable_profile(&mut self) -> bool {
        false
    }

    /// The seconds summed per plan node since profiling was enabled.
    fn profile(&self) -> Option<&[f64]> {
        None
    }

    /// How [`PreparedPlan::enable_profile`] times the nodes here (`Ok`, for reports), or why
    /// it cannot (`Err`).
    fn profile_clock(&self) -> Result<String, String> {
        Err("this backend does not time its nodes".into())
    }

    /// What one forward records and moves on a device (dispatches, bytes up and back, bytes
    /// bound), for backends that run on one.
    fn traffic(&self) -> Option<wgpu::PlanTraffic> {
        None
    }
}

/// A grasp point of one run: a confidence peak and the angle and width heads there.
#[derive(Clone, Debug, PartialEq)]
pub struct GraspPoint {
    /// The peak (map pixel, smoothed graspable probability).
    pub peak: Peak,
    /// The heads at the peak.
    pub heads: HeadSample,
}

/// The grasp points of every batch item of one run ([`PreparedPlan::grasp_points`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GraspPoints {
    /// One list per batch item, best first.
    pub items: Vec<Vec<GraspPoint>>,
    /// Seconds spent searching peaks on the host (0 where the device searched them as part of
    /// its run): the part of the call that is decoding, not inference.
    pub host_search_seconds: f64,
}

/// The grasp points of `features` with the peaks searched on the host (the CPU twin of
/// `ops::peaks`), then the heads read at them.
pub fn grasp_points_on_host(
    mut features: Features<'_>,
    search: &PeakSearch,
) -> Result<GraspPoints, BackendError> {
    let mut points = GraspPoints::default();
    for item in 0..features.confidence.shape().n {
        let start = Instant::now();
        let peaks = reference::peaks::find_peaks(&features.confidence, item, search)?;
        points.host_search_seconds += start.elapsed().as_secs_f64();
        let pixels: Vec<(usize, usize)> = peaks.iter().map(|p| (p.x, p.y)).collect();
        let heads = features.heads_at(item, &pixels)?;
        points.items.push(
            peaks.into_iter().zip(heads).map(|(peak, heads)| GraspPoint { peak, heads }).collect(),
        );
    }
    Ok(points)
}

/// What answers [`Features::heads_at`]: a backend's own head evaluation.
pub trait HeadSource {
    /// The angle logits and width at output pixels `(x, y)` of batch item `item`.
    fn heads_at(
        &mut self,
        item: usize,
        points: &[(usize, usize)],
    ) -> Result<Vec<HeadSample>, BackendError>;
}

/// The confidence logits of one run, and its heads at any pixels.
pub struct Features<'a> {
    /// Confidence logits `[N, 2, H, W]` (class 1: graspable).
    pub confidence: Tensor,
    heads: Box<dyn HeadSource + 'a>,
}

impl<'a> Features<'a> {
    /// Features whose heads `heads` evaluates.
    pub fn new(confidence: Tensor, heads: impl HeadSource + 'a) -> Self {
        Self { confidence, heads: Box::new(heads) }
    }

    /// Features of whole maps: the heads are read from them.
    pub fn dense(maps: MapOutputs) -> Features<'static> {
        let MapOutputs { confidence, angle, width } = maps;
        Features::new(confidence, DenseHeads { angle, width })
    }

    /// The angle logits and width at output pixels `(x, y)` of batch item `item`.
    pub fn heads_at(
        &mut self,
        item: usize,
        points: &[(usize, usize)],
    ) -> Result<Vec<HeadSample>, BackendError> {
        self.heads.heads_at(item, points)
    }
}

/// The heads read from whole angle and width maps.
struct DenseHeads {
    angle: Tensor,
    width: Tensor,
}

impl HeadSource for DenseHeads {
    fn heads_at(
        &mut self,
        item: usize,
        points: &[(usize, usize)],
    ) -> Result<Vec<HeadSample>, BackendError> {
        let a = self.angle.shape();
        check_head_points(a, item, points)?;
        Ok(points
            .iter()
            .map(|&(x, y)| {
                let angle = (0..a.c).map(|c| self.angle.at(item, c, y, x)).collect();
                HeadSample { angle, width: self.width.at(item, 0, y, x) }
            })
            .collect())
    }
}

/// Refuses head samples outside maps of `shape` (batch item or pixel).
pub(crate) fn check_head_points(
    shape: crate::tensor::Shape,
    item: usize,
    points: &[(usize, usize)],
) -> Result<(), BackendError> {
    match points.iter().find(|&&(x, y)| item >= shape.n || x >= shape.w || y >= shape.h) {
        Some(&(x, y)) => Err(BackendError::Input(format!(
            "head sample at item {item}, pixel ({x}, {y}) is outside the maps {shape}"
        ))),
        None => Ok(()),
    }
}

/// Which backend to run on, as a user picks it (`--backend`, `TRIGRASP_BACKEND`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BackendChoice {
    /// With the model at hand ([`BackendChoice::open_for`]): a hardware GPU and the native CPU
    /// kernels each timed on a detection when both are usable, the faster serving; else (and
    /// in [`BackendChoice::open_with`]) wgpu on a hardware GPU when there is one, else the
    /// native CPU kernels. Never the software adapter.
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

impl BackendChoice {
    /// Every choice with its name, as the command line spells it.
    pub const NAMES: [(Self, &'static str); 5] = [
        (Self::Auto, "auto"),
        (Self::Cpu, "cpu"),
        (Self::CpuReference, "cpu-reference"),
        (Self::Gpu, "gpu"),
        (Self::Software, "software"),
    ];

    /// The name of the choice, as the command line spells it.
    pub fn name(self) -> &'static str {
        Self::NAMES.iter().find(|(c, _)| *c == self).map_or("auto", |(_, n)| n)
    }

    /// Opens the backend in f32: creates the GPU context where one is needed.
    pub fn open(self) -> Result<Arc<dyn Backend>, BackendError> {
        self.open_with(PrecisionChoice::F32)
    }

    /// Opens the backend in `precision`, or says why it cannot run it (bf16 off the cpu
    /// backend or without AMX, f16 off the GPU backends or without `SHADER_F16`). `auto`
    /// picks the backend that can run the precision: bf16 the cpu, f16 a hardware GPU.
    pub fn open_with(self, precision: PrecisionChoice) -> Result<Arc<dyn Backend>, BackendError> {
        use self::wgpu::{AdapterPreference, GpuContext, GpuOptions, WgpuBackend, WgpuOptions};
        let native = || -> Result<Arc<dyn Backend>, BackendError> {
            let options =
                native::NativeOptions { precision: precision.native()?, ..Default::default() };
            Ok(native::NativeBackend::arc(options))
        };
        let on_device = |ctx: GpuContext| -> Result<Arc<dyn Backend>, BackendError> {
            let options = WgpuOptions { precision: precision.gpu(&ctx)?, ..Default::default() };
            Ok(Arc::new(WgpuBackend::with_options(Arc::new(ctx), options)?))
        };
        let context = |adapter| GpuContext::new(GpuOptions { adapter, ..Default::default() });
        match self {
            Self::Cpu => native(),
            Self::CpuReference => {
                precision.reference()?;
                Ok(Arc::new(reference::ReferenceBackend))
            }
            Self::Gpu => on_device(context(AdapterPreference::Hardware)?),
            Self::Software => on_device(context(AdapterPreference::Software)?),
            Self::Auto if precision == PrecisionChoice::Bf16 => native(),
            // Without a hardware GPU the cpu backend runs (f16: its error says where f16 runs).
            Self::Auto => context(AdapterPreference::Hardware).map_or_else(|_| native(), on_device),
        }
    }
}
