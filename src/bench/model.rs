//! `trigrasp bench model`: the whole GNAC forward pass of a weights file at one input size
//! (batch 1) on each requested backend: median and spread over timed runs after warm-up, the
//! convolution layers' achieved GFLOP/s, and on the native backend the share of the machine's
//! GEMM peak (one large sgemm through the `gemm` crate, timed in the same command). Every
//! backend also times the detector's inference; where it profiles its nodes (native: wall
//! clock; wgpu: GPU timestamp queries) the stage and node tables say where the time goes, and
//! a wgpu backend reports what one forward dispatches and moves ([`TrafficReport`]).

use std::path::{Path, PathBuf};

use serde::Serialize;
use thiserror::Error;

use super::{filled, gflops, Spread};
use crate::backend::native::{sgemm, GemmShape, NativeOptions, SgemmKernels, SgemmUpdate, Strided};
use crate::backend::wgpu::PlanTraffic;
use crate::backend::{
    spread_pixels, Backend, BackendChoice, BackendError, ConvLayerInput, Engine, HeadEvaluation,
    PrecisionChoice,
};
use crate::grasp::{decode_image, preprocess, ImageLimits, PreprocessConfig};
use crate::model::graph::Node;
use crate::model::{MapOutputs, Model, ModelError, Network, Plan};
use crate::ops::OpError;
use crate::tensor::{Shape, Tensor};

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
    fn new(traffic: &PlanTraffic, forward_ms: f64) -> Self {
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
    /// Untimed passes before the timed ones.
    pub warmup: usize,
    /// The GEMM peak, when measured.
    pub gemm: Option<GemmPeak>,
    /// The AMX peak (bf16 on tiles), when asked for and the CPU has AMX.
    pub amx_gemm: Option<GemmPeak>,
    /// One per requested backend.
    pub backends: Vec<BackendReport>,
}

/// Times one `size x size x size` sgemm (`C = A B`, row-major, fixed fills) on `threads`
/// threads: one untimed call, then `runs` timed ones.
pub fn gemm_peak(size: usize, threads: usize, runs: usize) -> GemmPeak {
    let a = filled(Shape::new(1, 1, size, size)).into_vec();
    let b = filled(Shape::new(1, 1, size, size)).into_vec();
    let mut c = vec![0.0f32; size * size];
    let parallelism =
        if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    let mut product = || -> Result<(), std::convert::Infallible> {
        // SAFETY: a, b and c each hold size * size f32 in row-major order (each operand's
        // row_stride size, col_stride 1); c does not alias a or b; SgemmUpdate::WRITE does not
        // read dst, so c's contents are not read.
        unsafe {
            sgemm(
                GemmShape { m: size, n: size, k: size },
                Strided::row_major(c.as_mut_ptr(), size),
                Strided::row_major(a.as_ptr(), size),
                Strided::row_major(b.as_ptr(), size),
                SgemmUpdate::WRITE,
                parallelism,
            );
        }
        Ok(())
    };
    let _ = product();
    let Ok(spread) = Spread::measure(runs, product);
    let flops = 2 * (size as u64).pow(3);
    GemmPeak {
        size,
        threads,
        kernels: SgemmKernels::current().name(),
        spread,
        gflops: gflops(flops, spread.median_ms),
    }
}

/// Times one `size x size x size` bf16 product on AMX tiles (`amx::product_bf16`, the kernel of
/// the channels-last layers), its rows split across `threads` threads: the AMX peak as trigrasp's
/// own kernel reaches it. `None` without AMX or when `size` is not a positive multiple of 32.
pub fn amx_gemm_peak(size: usize, threads: usize, runs: usize) -> Option<GemmPeak> {
    use crate::backend::native::kernels::amx;
    use rayon::prelude::*;
    if !amx::available() || size == 0 || !size.is_multiple_of(32) {
        return None;
    }
    let fill = filled(Shape::new(1, 1, size, size)).into_vec();
    let a: Vec<u16> = fill.iter().copied().map(amx::to_bf16).collect();
    let w = amx::pack_weight_blocks(size, size, |r, c| fill[r * size + c]);
    let mut c = vec![0.0f32; size * size];
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build().ok()?;
    // Whole 32-row blocks per thread.
    let rows = size.div_ceil(32 * threads.max(1)) * 32;
    let mut product = || -> Result<(), ()> {
        pool.install(|| {
            c.par_chunks_mut(rows * size).zip(a.par_chunks(rows * size)).try_for_each(|(dst, a)| {
                amx::product_bf16(dst.len() / size, size, size, a, &w, dst).ok_or(())
            })
        })
    };
    product().ok()?;
    let spread = Spread::measure(runs, product).ok()?;
    let flops = 2 * (size as u64).pow(3);
    Some(GemmPeak {
        size,
        threads,
        kernels: "amx bf16 (trigrasp's tile kernel)",
        spread,
        gflops: gflops(flops, spread.median_ms),
    })
}

/// The benchmark input: `image` preprocessed as the detector does, or a fixed fill.
fn input_tensor(
    model: &Model,
    size: usize,
    image: Option<&Path>,
) -> Result<(Tensor, String), ModelBenchError> {
    let Some(path) = image else {
        return Ok((filled(Shape::new(1, 3, size, size)), "fixed fill".into()));
    };
    let fail = |message: String| ModelBenchError::Image { path: path.to_owned(), message };
    let bytes = std::fs::read(path).map_err(|e| fail(e.to_string()))?;
    let picture = decode_image(&bytes, &ImageLimits::default()).map_err(|e| fail(e.to_string()))?;
    let c = &model.config;
    let cfg = PreprocessConfig { input_size: size as u32, mean: c.mean, std: c.std };
    let (tensor, _) = preprocess(&picture, None, &cfg).map_err(|e| fail(e.to_string()))?;
    Ok((tensor, format!("{} (centred square)", path.display())))
}

/// Writes `parts` one after the other as raw little-endian f32.
fn write_f32(path: &Path, parts: &[&[f32]]) -> Result<(), ModelBenchError> {
    let bytes: Vec<u8> =
        parts.iter().flat_map(|p| p.iter()).flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes)
        .map_err(|e| ModelBenchError::Write { path: path.to_owned(), message: e.to_string() })
}

/// Times every convolution of `plan` alone on `backend`'s kernels; `None` where the backend
/// runs layers only as a whole plan.
fn conv_layers(
    model: &Model,
    plan: &Plan,
    backend: &dyn Backend,
    runs: usize,
    peak: Option<&GemmPeak>,
) -> Result<Option<ConvLayers>, ModelBenchError> {
    let network = model.network();
    let mut layers = Vec::new();
    let mut groups: Vec<LayerGroup> = Vec::new();
    for node in &plan.nodes {
        let Node::Conv { layer, input, residual, output, offset } = node else { continue };
        let l = &network.layers[layer.0];
        let x = filled(plan.values[input.0]);
        let input_shape = x.shape();
        let tensors = ConvLayerInput {
            input: x,
            residual: residual.map(|r| filled(plan.values[r.0])),
            output: Tensor::zeros(plan.values[output.0]),
            offset: *offset,
        };
        let Some(mut call) = backend.conv_layer_run(l, tensors) else { return Ok(None) };
        call()?; // grows the scratch
        let median_ms = Spread::measure(runs, &mut call)?.median_ms;
        let macs = l.spec.macs(input_shape)?;
        let part = l.name.split('.').next().unwrap_or(&l.name);
        match groups.iter_mut().find(|g| g.name == part) {
            Some(g) => {
                g.layers += 1;
                g.macs += macs;
                g.ms += median_ms;
            }
            None => groups.push(LayerGroup {
                name: part.to_owned(),
                layers: 1,
                macs,
                ms: median_ms,
                gflops: 0.0,
            }),
        }
        layers.push(LayerTiming { name: l.name.clone(), macs, median_ms });
    }
    for g in &mut groups {
        g.gflops = gflops(2 * g.macs, g.ms);
    }
    let total_ms = groups.iter().map(|g| g.ms).sum();
    let total = gflops(2 * groups.iter().map(|g| g.macs).sum::<u64>(), total_ms);
    Ok(Some(ConvLayers {
        total_ms,
        gflops: total,
        share_of_gemm_peak: peak.map(|p| total / p.gflops),
        groups,
        layers,
    }))
}

/// Times one backend's forward pass; returns its report and the last pass's outputs.
fn bench_backend(
    model: &std::sync::Arc<Model>,
    choice: BackendChoice,
    input: &Tensor,
    config: &ModelBenchConfig,
    peak: Option<&GemmPeak>,
) -> Result<(BackendReport, MapOutputs), ModelBenchError> {
    let mut engine = Engine::new(model.clone(), choice.open_with(config.precision)?)?
        .with_head_evaluation(HeadEvaluation::AtPeaks);
    let mut outputs = engine.run(input)?;
    for _ in 1..config.warmup {
        outputs = engine.run(input)?;
    }
    let spread = Spread::measure(config.runs, || -> Result<(), ModelBenchError> {
        outputs = engine.run(input)?;
        Ok(())
    })?;
    let plan = model.plan(input.shape())?;
    let flops = 2 * plan.macs(model.network());
    let forward_gflops = gflops(flops, spread.median_ms);
    let conv_layers = match config.layer_runs {
        0 => None,
        runs => conv_layers(model, &plan, engine.backend().as_ref(), runs, peak)?,
    };
    let native = engine.backend().runs_host_kernels();
    let heads_at_peaks = Some(time_heads_at_peaks(&mut engine, input, config)?);
    let traffic =
        engine.prepared(input.shape())?.traffic().map(|t| TrafficReport::new(&t, spread.median_ms));
    let profiled = if native || config.nodes {
        detector_stages(model, &plan, engine.backend(), input, config.runs.max(1))?
    } else {
        Err(String::new())
    };
    let (detector_stages, detector_nodes, profile_clock, no_profile) = match profiled {
        Ok(p) => (Some(p.stages), config.nodes.then_some(p.nodes), Some(p.clock), None),
        Err(why) => (None, None, None, config.nodes.then_some(why)),
    };
    let report = BackendReport {
        backend: choice.name().into(),
        description: engine.backend().describe(),
        precision: engine.backend().precision().into(),
        spread,
        forward_gflops,
        forward_share_of_gemm_peak: peak.filter(|_| native).map(|p| forward_gflops / p.gflops),
        conv_layers,
        heads_at_peaks,
        detector_stages,
        detector_nodes,
        profile_clock,
        no_profile,
        traffic,
        batches: time_batches(&mut engine, input, config)?,
    };
    Ok((report, outputs))
}

/// The [`PEAKS_TIMED`] pixels, spread over the map, at which the heads are timed.
fn timed_points(input: Shape) -> Vec<(usize, usize)> {
    spread_pixels(input.w, input.h, PEAKS_TIMED)
}

/// The stage a plan node belongs to in [`detector_stages`].
fn stage_name(network: &Network, node: &Node) -> String {
    match node {
        Node::Conv { layer, .. } => {
            let l = &network.layers[layer.0];
            match l.name.split('.').next().unwrap_or(&l.name) {
                "backbone" if l.spec.is_depthwise() => "backbone depthwise convs".into(),
                "heads" => "confidence head convs".into(),
                part => format!("{part} convs"),
            }
        }
        Node::Resize { .. } => "resizes".into(),
        Node::GlobalAvgPool { .. } | Node::Broadcast { .. } => "image pooling".into(),
        Node::MaxPool { .. } => "max pool".into(),
    }
}

/// The detector's inference profiled: per stage, per node, and how it was timed.
struct Profiled {
    stages: Vec<StageTime>,
    nodes: Vec<StageTime>,
    clock: String,
}

/// Runs the detector's inference `runs` times on a profiling plan of `backend` (a plan of its
/// own: profiling stays on): mean milliseconds per stage, the heads at the peaks last; and per
/// plan node that took any time. `Err`: why `backend` cannot time its nodes.
fn detector_stages(
    model: &std::sync::Arc<Model>,
    plan: &Plan,
    backend: &std::sync::Arc<dyn Backend>,
    input: &Tensor,
    runs: usize,
) -> Result<Result<Profiled, String>, ModelBenchError> {
    let network = model.network();
    let mut engine =
        Engine::new(model.clone(), backend.clone())?.with_head_evaluation(HeadEvaluation::AtPeaks);
    let points = timed_points(input.shape());
    engine.confidence(input)?.heads_at(0, &points)?;
    let prepared = engine.prepared(input.shape())?;
    let clock = match prepared.profile_clock() {
        Ok(clock) if prepared.enable_profile() => clock,
        Ok(clock) => return Ok(Err(format!("{clock}: could not be enabled"))),
        Err(why) => return Ok(Err(why)),
    };
    let bound = prepared.traffic().map(|t| t.bound_bytes_per_node);
    let mut heads_s = 0.0;
    for _ in 0..runs {
        let mut features = engine.confidence(input)?;
        let started = std::time::Instant::now();
        features.heads_at(0, &points)?;
        heads_s += started.elapsed().as_secs_f64();
    }
    let profile = engine.prepared(input.shape())?.profile().unwrap_or(&[]).to_vec();
    let mut stages: Vec<StageTime> = Vec::new();
    let mut nodes = Vec::new();
    for (i, (node, &s)) in plan.nodes.iter().zip(&profile).enumerate() {
        let stage = stage_name(network, node);
        let ms = 1e3 * s / runs as f64;
        if ms > 0.0 {
            let bound_bytes = bound.as_ref().and_then(|b| b.get(i).copied());
            nodes.push(StageTime { stage: node_name(network, plan, node), ms, bound_bytes });
        }
        match stages.iter_mut().find(|t| t.stage == stage) {
            Some(t) => t.ms += ms,
            None if ms > 0.0 => stages.push(StageTime { stage, ms, bound_bytes: None }),
            None => {}
        }
    }
    let heads = StageTime {
        stage: format!("angle + width heads at {PEAKS_TIMED} peaks"),
        ms: 1e3 * heads_s / runs as f64,
        bound_bytes: None,
    };
    nodes.push(heads.clone());
    stages.push(heads);
    Ok(Ok(Profiled { stages, nodes, clock }))
}

/// A plan node as the per-node table names it: the layer and its input, or the op.
fn node_name(network: &Network, plan: &Plan, node: &Node) -> String {
    match node {
        Node::Conv { layer, input, .. } => {
            format!("{} on {}", network.layers[layer.0].name, plan.values[input.0])
        }
        Node::Resize { input, output, .. } => {
            format!("resize {} -> {}", plan.values[input.0], plan.values[output.0])
        }
        Node::GlobalAvgPool { input, .. } => {
            format!("global average pool of {}", plan.values[input.0])
        }
        Node::Broadcast { output, .. } => format!("broadcast into {}", plan.values[output.0]),
        Node::MaxPool { input, .. } => format!("max pool of {}", plan.values[input.0]),
    }
}

/// Times the detector's inference: `grasp_points` for [`PEAKS_TIMED`] peaks (the network, the
/// peak search, the heads at the peaks; on wgpu all on the device, one small read-back).
fn time_heads_at_peaks(
    engine: &mut Engine,
    input: &Tensor,
    config: &ModelBenchConfig,
) -> Result<Spread, ModelBenchError> {
    let search = crate::backend::timing_search(PEAKS_TIMED);
    let mut once = || -> Result<(), ModelBenchError> {
        engine.grasp_points(input, &search)?;
        Ok(())
    };
    for _ in 0..config.warmup.max(1) {
        once()?;
    }
    Spread::measure(config.runs, once)
}

/// Times each of `config.batches`: the batch-1 `input` repeated, forward and detector.
fn time_batches(
    engine: &mut Engine,
    input: &Tensor,
    config: &ModelBenchConfig,
) -> Result<Vec<BatchTiming>, ModelBenchError> {
    let search = crate::backend::timing_search(PEAKS_TIMED);
    let mut timings = Vec::new();
    for &batch in &config.batches {
        let s = input.shape();
        let shape = Shape::new(batch, s.c, s.h, s.w);
        let batched = Tensor::from_vec(shape, input.data().repeat(batch))
            .expect("the repeated data has the batch's length");
        for _ in 0..config.warmup.max(1) {
            engine.run(&batched)?;
            engine.grasp_points(&batched, &search)?;
        }
        let forward = Spread::measure(config.runs, || -> Result<(), ModelBenchError> {
            engine.run(&batched)?;
            Ok(())
        })?;
        let detector = Spread::measure(config.runs, || -> Result<(), ModelBenchError> {
            engine.grasp_points(&batched, &search)?;
            Ok(())
        })?;
        timings.push(BatchTiming {
            batch,
            forward,
            forward_images_per_s: batch as f64 * 1e3 / forward.median_ms,
            detector,
            detector_images_per_s: batch as f64 * 1e3 / detector.median_ms,
        });
    }
    Ok(timings)
}

/// Runs the benchmark: the GEMM peak first (when asked), then each backend in turn.
pub fn bench_model(config: &ModelBenchConfig) -> Result<ModelBenchReport, ModelBenchError> {
    if config.size == 0 || !config.size.is_multiple_of(16) {
        return Err(ModelBenchError::Size(config.size));
    }
    let model = std::sync::Arc::new(Model::load(&config.weights)?);
    let (input, input_name) = input_tensor(&model, config.size, config.image.as_deref())?;
    if let Some(path) = &config.save_input {
        write_f32(path, &[input.data()])?;
    }
    let threads = NativeOptions::default().threads;
    let gemm = config.gemm_size.map(|n| gemm_peak(n, threads, 10));
    let amx_gemm = config.amx_gemm_size.and_then(|n| amx_gemm_peak(n, threads, 10));
    let mut backends = Vec::new();
    for (i, &choice) in config.backends.iter().enumerate() {
        let (report, outputs) = bench_backend(&model, choice, &input, config, gemm.as_ref())?;
        if let (0, Some(path)) = (i, &config.save_outputs) {
            write_f32(
                path,
                &[outputs.confidence.data(), outputs.angle.data(), outputs.width.data()],
            )?;
        }
        backends.push(report);
    }
    let plan = model.plan(input.shape())?;
    Ok(ModelBenchReport {
        model_id: model.model_id.clone(),
        weights: config.weights.display().to_string(),
        input_shape: [1, 3, config.size, config.size],
        input: input_name,
        macs: plan.macs(model.network()),
        warmup: config.warmup,
        gemm,
        amx_gemm,
        backends,
    })
}

impl std::fmt::Display for ModelBenchReport {
    /// The human-readable table of `trigrasp bench model`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [n, c, h, w] = self.input_shape;
        writeln!(
            f,
            "model {} ({}), input [{n}, {c}, {h}, {w}] from {}, {:.2} GMAC",
            self.model_id,
            self.weights,
            self.input,
            self.macs as f64 / 1e9
        )?;
        if let Some(g) = &self.gemm {
            writeln!(
                f,
                "gemm peak: {0}x{0}x{0} sgemm on {1} threads ({4} kernels): {2:.2} ms, {3:.1} GFLOP/s",
                g.size, g.threads, g.spread.median_ms, g.gflops, g.kernels
            )?;
        }
        if let Some(g) = &self.amx_gemm {
            writeln!(
                f,
                "amx peak: {0}x{0}x{0} bf16 product on {1} threads ({4}): {2:.2} ms, {3:.1} GFLOP/s",
                g.size, g.threads, g.spread.median_ms, g.gflops, g.kernels
            )?;
        }
        let share = |s: Option<f64>| s.map_or("-".into(), |s| format!("{:.0}%", 100.0 * s));
        writeln!(
            f,
            "{:<28} {:>9} {:>9} {:>9} {:>9} {:>5} {:>8} {:>8}",
            "backend", "median ms", "min", "max", "p90", "runs", "GFLOP/s", "of peak"
        )?;
        for b in &self.backends {
            let s = &b.spread;
            writeln!(
                f,
                "{:<28} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>5} {:>8.1} {:>8}",
                b.description,
                s.median_ms,
                s.min_ms,
                s.max_ms,
                s.p90_ms,
                s.runs,
                b.forward_gflops,
                share(b.forward_share_of_gemm_peak)
            )?;
            if let Some(p) = &b.heads_at_peaks {
                let name = format!("  heads at {PEAKS_TIMED} peaks");
                writeln!(
                    f,
                    "{name:<28} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>5}",
                    p.median_ms, p.min_ms, p.max_ms, p.p90_ms, p.runs
                )?;
            }
            for t in &b.batches {
                writeln!(
                    f,
                    "  batch {}: forward {:.2} ms ({:.1} images/s), detector {:.2} ms ({:.1} images/s)",
                    t.batch,
                    t.forward.median_ms,
                    t.forward_images_per_s,
                    t.detector.median_ms,
                    t.detector_images_per_s
                )?;
            }
        }
        for (b, t) in self.backends.iter().filter_map(|b| b.traffic.as_ref().map(|t| (b, t))) {
            let mb = |bytes: u64| bytes as f64 / 1e6;
            writeln!(
                f,
                "one forward on {}: {} dispatches ({} nodes; a detection {}), {:.3} MB uploaded, \
                 {:.3} MB read back by a forward, {:.3} MB by the detector (heads at \
                 {PEAKS_TIMED} peaks); its kernels bind {:.1} MB ({:.2} GB/s at the median \
                 forward)",
                b.description,
                t.dispatches,
                t.nodes,
                t.detector_dispatches.map_or("not run".to_string(), |d| format!("{d} dispatches")),
                mb(t.upload_bytes),
                mb(t.dense_readback_bytes),
                mb(t.detector_readback_bytes),
                mb(t.bound_bytes),
                t.bound_gb_per_s
            )?;
        }
        for (b, stages) in
            self.backends.iter().filter_map(|b| b.detector_stages.as_ref().map(|s| (b, s)))
        {
            let total: f64 = stages.iter().map(|s| s.ms).sum();
            let clock = b.profile_clock.as_deref().unwrap_or("?");
            writeln!(f, "detector's inference by stage on {} (mean of profiled runs, {total:.2} ms in all; {clock}):", b.description)?;
            for s in stages {
                writeln!(f, "  {:<34} {:>8.2} ms {:>5.1}%", s.stage, s.ms, 100.0 * s.ms / total)?;
            }
        }
        for b in &self.backends {
            if let Some(why) = &b.no_profile {
                writeln!(f, "no node table on {}: {why}", b.description)?;
            }
        }
        for (b, nodes) in
            self.backends.iter().filter_map(|b| b.detector_nodes.as_ref().map(|n| (b, n)))
        {
            writeln!(f, "the same on {}, node by node:", b.description)?;
            for s in nodes {
                match s.bound_bytes {
                    Some(bytes) => writeln!(
                        f,
                        "  {:<60} {:>8.3} ms {:>9.2} MB bound {:>7.2} GB/s",
                        s.stage,
                        s.ms,
                        bytes as f64 / 1e6,
                        bytes as f64 / (s.ms * 1e6)
                    )?,
                    None => writeln!(f, "  {:<60} {:>8.3} ms", s.stage, s.ms)?,
                }
            }
        }
        for (b, layers) in
            self.backends.iter().filter_map(|b| b.conv_layers.as_ref().map(|l| (b, l)))
        {
            writeln!(
                f,
                "conv layers alone on {}: {:.2} ms, {:.1} GFLOP/s, {} of the GEMM peak",
                b.description,
                layers.total_ms,
                layers.gflops,
                share(layers.share_of_gemm_peak)
            )?;
            for g in &layers.groups {
                writeln!(
                    f,
                    "  {:<10} {:>3} layers {:>7.2} GMAC {:>8.2} ms {:>7.1} GFLOP/s",
                    g.name,
                    g.layers,
                    g.macs as f64 / 1e9,
                    g.ms,
                    g.gflops
                )?;
            }
        }
        Ok(())
    }
}
