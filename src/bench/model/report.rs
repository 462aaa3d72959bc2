//! The model benchmark's types: what to measure ([`ModelBenchConfig`]), its errors, and the
//! report it gives (per backend, the peaks, the per-layer, stage and traffic tables); shared by
//! the other files of `bench::model`, it uses none of them.

use std::path::PathBuf;

use serde::Serialize;
use thiserror::Error;

use crate::backend::wgpu::PlanTraffic;
use crate::backend::{BackendChoice, BackendError, PrecisionChoice};
use crate::bench::Spread;
use crate::model::ModelError;
use crate::ops::OpError;

/// Errors of the model benchmark.
#[derive(Debug, Error)]
pub enum ModelBenchError {
    /// Loading or running the model failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Running the model on a backend failed.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// A single convolution (per-layer timing) failed.
    #[error(transparent)]
    Op(#[from] OpError),
    /// The input size cannot run through the network.
    #[error("input size {0} must be a positive multiple of 16")]
    Size(usize),
    /// The input image could not be read, decoded or preprocessed.
    #[error("input image {path}: {message}")]
    Image {
        /// The image file given.
        path: PathBuf,
        /// Why it could not be used.
        message: String,
    },
    /// Writing a tensor dump failed.
    #[error("writing {path}: {message}")]
    Write {
        /// The file being written.
        path: PathBuf,
        /// The I/O error.
        message: String,
    },
}

/// What to measure.
#[derive(Clone, Debug)]
pub struct ModelBenchConfig {
    /// The weights file.
    pub weights: PathBuf,
    /// Backends, measured one after the other in this order.
    pub backends: Vec<BackendChoice>,
    /// The native backend's arithmetic.
    pub precision: PrecisionChoice,
    /// Side of the square input.
    pub size: usize,
    /// Untimed forward passes first (the first one prepares the plan).
    pub warmup: usize,
    /// Timed forward passes per backend.
    pub runs: usize,
    /// Timed runs of each convolution layer alone on the native backend (0: skip that table).
    pub layer_runs: usize,
    /// Side of the square sgemm that gives the GEMM peak (`None`: skip it).
    pub gemm_size: Option<usize>,
    /// Side of the square bf16 product that gives the AMX peak (`None`: skip it; a multiple
    /// of 32).
    pub amx_gemm_size: Option<usize>,
    /// A PNG or JPEG preprocessed as the detector does (centred square ROI); `None`: a fixed fill.
    pub image: Option<PathBuf>,
    /// Write the input tensor here (raw little-endian f32, NCHW).
    pub save_input: Option<PathBuf>,
    /// Write the first backend's outputs here (raw little-endian f32: confidence, angle, width).
    pub save_outputs: Option<PathBuf>,
    /// Also report the detector's time node by node; on backends other than the native one,
    /// also by stage (the native backend always gives its stages).
    pub nodes: bool,
    /// Batch sizes above 1 to time as well (forward and detector, images/s); empty: batch 1 only.
    pub batches: Vec<usize>,
}

/// The machine's GEMM peak: one `n x n x n` sgemm on the native backend's threads.
#[derive(Clone, Debug, Serialize)]
pub struct GemmPeak {
    /// Side of the matrices.
    pub size: usize,
    /// Threads given to the `gemm` crate.
    pub threads: usize,
    /// The crate's kernels it ran on (`avx2 (fma)` under `TRIGRASP_SIMD=narrow`).
    pub kernels: &'static str,
    /// Time of one sgemm.
    #[serde(flatten)]
    pub spread: Spread,
    /// `2 n^3` over the median time.
    pub gflops: f64,
}

/// One convolution layer timed alone.
#[derive(Clone, Debug, Serialize)]
pub struct LayerTiming {
    /// Tensor path of the layer.
    pub name: String,
    /// Multiply-accumulates at this input.
    pub macs: u64,
    /// Median time.
    pub median_ms: f64,
}

/// Convolution layers of one network part (`backbone`, `aspp`, `decoder`, `heads`).
#[derive(Clone, Debug, Serialize)]
pub struct LayerGroup {
    /// First component of the layers' tensor paths.
    pub name: String,
    /// Layers in the group.
    pub layers: usize,
    /// Their multiply-accumulates.
    pub macs: u64,
    /// Sum of their median times.
    pub ms: f64,
    /// Achieved GFLOP/s.
    pub gflops: f64,
}

/// Every convolution of the plan timed alone on the native kernels (fixed-fill inputs).
#[derive(Clone, Debug, Serialize)]
pub struct ConvLayers {
    /// Sum of the layers' median times.
    pub total_ms: f64,
    /// Conv FLOPs over `total_ms`.
    pub gflops: f64,
    /// `gflops` over the GEMM peak's.
    pub share_of_gemm_peak: Option<f64>,
    /// Per network part, in plan order.
    pub groups: Vec<LayerGroup>,
    /// Per layer, in plan order.
    pub layers: Vec<LayerTiming>,
}

/// One backend's forward pass.
#[derive(Clone, Debug, Serialize)]
pub struct BackendReport {
    /// As requested (`cpu`, `software`, ...).
    pub backend: String,
    /// As the engine describes it (threads, adapter, precision).
    pub description: String,
    /// The precision that ran (`f32`, `bf16`, `f16`).
    pub precision: String,
    /// Forward-pass times.
    #[serde(flatten)]
    pub spread: Spread,
    /// Conv FLOPs over the median forward time (everything else in the pass counted as conv time).
    pub forward_gflops: f64,
    /// `forward_gflops` over the GEMM peak's (native backend only).
    pub forward_share_of_gemm_peak: Option<f64>,
    /// The convolutions alone (native backend, when asked).
    pub conv_layers: Option<ConvLayers>,
    /// The detector's inference: the network up to the confidence map, then the angle and
    /// width heads at [`PEAKS_TIMED`] pixels (`HeadEvaluation::AtPeaks`: on the native backend
    /// computed there alone; on wgpu the confidence map read back and the heads gathered there).
    pub heads_at_peaks: Option<Spread>,
    /// Where that inference spends its time (native backend; others with `--nodes`, where they
    /// time their nodes).
    pub detector_stages: Option<Vec<StageTime>>,
    /// The same, node by node in plan order (when asked): on the native backend a fused block
    /// is named by its first layer.
    pub detector_nodes: Option<Vec<StageTime>>,
    /// How the stage and node times were taken (`PreparedPlan::profile_clock`).
    pub profile_clock: Option<String>,
    /// Why there are no stage and node times when they were asked for.
    pub no_profile: Option<String>,
    /// What one forward dispatches and moves (wgpu backends).
    pub traffic: Option<TrafficReport>,
    /// The same input repeated to each of [`ModelBenchConfig::batches`] items, run as one batch.
    pub batches: Vec<BatchTiming>,
}

/// One batch size timed: the whole forward and the detector's inference (heads at
/// [`PEAKS_TIMED`] peaks of every item), each with its images per second.
#[derive(Clone, Debug, Serialize)]
pub struct BatchTiming {
    /// Items in the batch.
    pub batch: usize,
    /// The forward pass of the whole batch.
    pub forward: Spread,
    /// `batch` over the forward's median.
    pub forward_images_per_s: f64,
    /// The detector's inference on the whole batch.
    pub detector: Spread,
    /// `batch` over the detector's median.
    pub detector_images_per_s: f64,
}

/// One forward of a wgpu plan: dispatches and bytes ([`PlanTraffic`] at this input).
#[derive(Clone, Debug, Serialize)]
pub struct TrafficReport {
    /// Plan nodes.
    pub nodes: usize,
    /// Dispatches one forward records.
    pub dispatches: usize,
    /// Dispatches one detection records (the network without the heads it evaluates at the
    /// peaks, then the peak search and those heads); `None` when no detection ran first.
    pub detector_dispatches: Option<usize>,
    /// Bytes uploaded per forward (the input).
    pub upload_bytes: u64,
    /// Bytes read back by a forward (`run`: the three maps).
    pub dense_readback_bytes: u64,
    /// Bytes read back by the detector's inference with its heads at [`PEAKS_TIMED`] peaks.
    pub detector_readback_bytes: u64,
    /// Bytes of the storage buffers the dispatches bind, summed (each dispatch's distinct
    /// buffers once): an estimate of one forward's memory traffic.
    pub bound_bytes: u64,
    /// `bound_bytes` over the median forward time, in GB/s (the time includes the upload and
    /// the read-back: a lower bound of what the kernels achieve).
    pub bound_gb_per_s: f64,
}

impl TrafficReport {
    pub(super) fn new(traffic: &PlanTraffic, forward_ms: f64) -> Self {
        Self {
            nodes: traffic.nodes,
            dispatches: traffic.dispatches,
            detector_dispatches: traffic.detector_dispatches,
            upload_bytes: traffic.upload_bytes,
            dense_readback_bytes: traffic.dense_readback_bytes,
            detector_readback_bytes: traffic.detector_readback_bytes(PEAKS_TIMED),
            bound_bytes: traffic.bound_bytes(),
            bound_gb_per_s: traffic.bound_bytes() as f64 / (forward_ms * 1e6),
        }
    }
}

/// Mean time of one stage of the detector's inference.
#[derive(Clone, Debug, Serialize)]
pub struct StageTime {
    /// Plan nodes of one kind and part, e.g. `backbone depthwise convs`, `resizes`.
    pub stage: String,
    /// Milliseconds per inference.
    pub ms: f64,
    /// Bytes the node's dispatch binds (node rows on wgpu backends: [`PlanTraffic`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bound_bytes: Option<u64>,
}

/// Pixels the `heads_at_peaks` timing evaluates the angle and width heads at (the detector's
/// default top-k).
pub const PEAKS_TIMED: usize = 5;

/// The whole measurement.
#[derive(Clone, Debug, Serialize)]
pub struct ModelBenchReport {
    /// Model id of the weights file.
    pub model_id: String,
    /// The weights file.
    pub weights: String,
    /// `[1, 3, size, size]`.
    pub input_shape: [usize; 4],
    /// The image the input came from, or `fixed fill`.
    pub input: String,
    /// Multiply-accumulates of the convolutions of one forward pass.
    pub macs: u64,
    /// The CPU and the native kernels' row, with why (`backend::native::kernel_table`).
    pub cpu_kernels: String,
    /// Untimed passes before the timed ones.
    pub warmup: usize,
    /// The GEMM peak, when measured.
    pub gemm: Option<GemmPeak>,
    /// The AMX peak (bf16 on tiles), when asked for and the CPU has AMX.
    pub amx_gemm: Option<GemmPeak>,
    /// One per requested backend.
    pub backends: Vec<BackendReport>,
}
