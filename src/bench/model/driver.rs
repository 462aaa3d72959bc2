//! The driver, [`bench_model`]: the input, the peaks, then each backend in turn (its forward
//! pass, the detector's inference, batches, and the tables of the other files).

use std::path::Path;

use super::layers::conv_layers;
use super::peaks::{amx_gemm_peak, gemm_peak};
use super::report::{
    BackendReport, BatchTiming, GemmPeak, ModelBenchConfig, ModelBenchError, ModelBenchReport,
    TrafficReport, PEAKS_TIMED,
};
use super::stages::detector_stages;
use crate::backend::native::NativeOptions;
use crate::backend::{BackendChoice, Engine, HeadEvaluation};
use crate::bench::{filled, gflops, Spread};
use crate::grasp::{decode_image, preprocess, ImageLimits, PreprocessConfig};
use crate::model::{MapOutputs, Model};
use crate::tensor::{Shape, Tensor};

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
        cpu_kernels: crate::backend::native::kernel_table().describe(),
        warmup: config.warmup,
        gemm,
        amx_gemm,
        backends,
    })
}
