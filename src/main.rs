//! The `trigrasp` command line: predict grasps on an image, serve them over HTTP, inspect
//! devices, benchmark kernels and the whole model.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use trigrasp::api::DetectionJson;
use trigrasp::args::{
    default_weights_path, parse_backend, parse_heads, parse_precision, ModelArgs,
};
use trigrasp::backend::wgpu::{AdapterPreference, GpuContext, GpuOptions};
use trigrasp::backend::PrecisionChoice;
use trigrasp::backend::{BackendChoice, HeadEvaluation};
use trigrasp::bench::{
    bench_kernels, bench_model, bench_scales, BenchConfig, ModelBenchConfig, ScalesBenchConfig,
};
use trigrasp::eval::{
    self, EvalConfig, EvalSet, Event as EvalEvent, Outcome, Report, RoiPolicy, Split, SplitKind,
    SWEEP_SCALES,
};
use trigrasp::grasp::depth_roi::RoiChoice;
use trigrasp::grasp::spatial::{CameraSetup, DepthImage};
use trigrasp::grasp::{
    draw_checked, parse_scales, DetectOptions, Detector, ImageLimits, OverlayStyle,
};
use trigrasp::server::probe::{probe, ProbeConfig};
use trigrasp::server::ServeArgs;

mod line_alloc;

#[global_allocator]
static ALLOCATOR: line_alloc::LineAligned = line_alloc::LineAligned;

#[derive(Parser)]
#[command(
    name = "trigrasp",
    version,
    about = "Three-finger grasp detection (GNAC) on WGSL kernels and a native CPU path"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// `trigrasp eval`'s arguments.
#[derive(clap::Args)]
struct EvalArgs {
    /// Which split: iw (image-wise) or ow (object-wise).
    #[arg(long)]
    split: SplitKind,
    /// Cornell data folder (default: ../shared/data/cornell).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Folder of the split files iw.json and ow.json (default: train/splits).
    #[arg(long)]
    splits: Option<PathBuf>,
    /// Images: crops (crops224, the whole crop as ROI) or raw (640x480 frames, the crops' window).
    #[arg(long, default_value = "crops")]
    set: EvalSet,
    /// Evaluate only the first N images (by name).
    #[arg(long)]
    limit: Option<usize>,
    /// Print every image's grasp and verdict.
    #[arg(long)]
    verbose: bool,
    /// Base d of the triangle metric in network-input pixels (default: the model's).
    #[arg(long)]
    base: Option<f32>,
    /// Region of interest of raw frames (`--set raw`): window (the crops' 321x321 window, the
    /// training scale), whole (the detector's default: the centred square of the frame), sweep
    /// (0.6x to 1.5x of the window, one table row per scale), or depth (chosen from the frame's
    /// depth `pcdXXXXd.png` with the Kinect's nominal intrinsics so the table lands at the
    /// training scale, centred on the default square).
    #[arg(long, default_value = "window", value_parser = ["window", "whole", "sweep", "depth"])]
    roi_policy: String,
    /// Multi-scale detection: `auto` (1,0.67) or factors of the region of interest (e.g.
    /// 1,0.75,0.5), the network run on each, grasps merged.
    #[arg(long, default_value = "1", value_parser = parse_scales_arg)]
    scales: Scales,
    /// Raw frames (`--set raw`) as a camera K times as far from the table would see them (0.5
    /// to 3): image and depth shrunk by K about the principal point, depth times K, labels mapped.
    #[arg(long)]
    camera_distance: Option<f32>,
    /// Score weights whose model card says they were trained on this split's test ids (the
    /// figures then measure memory, not accuracy, and are marked so).
    #[arg(long)]
    allow_trained_on_test: bool,
    #[command(flatten)]
    model: ModelArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Detect grasps in a PNG or JPEG image.
    Predict {
        /// The image.
        image: PathBuf,
        /// Print the JSON answer of the service instead of a table.
        #[arg(long)]
        json: bool,
        /// Most grasps to return.
        #[arg(long, default_value_t = 5)]
        top_k: usize,
        /// Smallest confidence to return, in [0, 1].
        #[arg(long, default_value_t = 0.1)]
        min_confidence: f32,
        /// Region of interest "x,y,w,h" in image pixels (default: the centred square), or
        /// "auto-depth" (with --depth: sized so the table lands at the training scale).
        #[arg(long)]
        roi: Option<RoiChoice>,
        /// Base d (distance between the two base fingers) in image pixels.
        #[arg(long)]
        base: Option<f32>,
        /// Multi-scale detection: `auto` (1,0.67) or factors of the region (e.g. 1,0.67), the
        /// network run on each, grasps merged.
        #[arg(long, default_value = "1", value_parser = parse_scales_arg)]
        scales: Scales,
        /// Depth aligned with the image: a 16-bit PNG or TIFF (units of the camera file's
        /// depth_scale, millimetres by default), a 32-bit float TIFF (metres), or raw
        /// little-endian f32 metres with --depth-size.
        #[arg(long, requires = "camera")]
        depth: Option<PathBuf>,
        /// Width and height of a raw f32 depth file, "WxH".
        #[arg(long)]
        depth_size: Option<String>,
        /// The camera and gripper as JSON: intrinsics {fx, fy, cx, cy}, depth_scale, camera_pose
        /// ({matrix} or {translation, quaternion}), gripper {base_m, opening_min_m,
        /// opening_max_m, clearance_m}.
        #[arg(long, requires = "depth")]
        camera: Option<PathBuf>,
        /// With depth: drop the grasps that fail a gripper check.
        #[arg(long)]
        reject_infeasible: bool,
        /// Write the image with the grasps drawn on it to this PNG.
        #[arg(long)]
        overlay: Option<PathBuf>,
        #[command(flatten)]
        model: ModelArgs,
    },
    /// Accuracy on the test images of a split: the paper's triangle metric and the rectangle metric.
    Eval(EvalArgs),
    /// Serve grasps over HTTP.
    Serve(ServeArgs),
    /// Ask a running service's health endpoint; exit status 0 when it answers 200 (for container
    /// health checks in images without a shell).
    Probe {
        /// `host:port` of the service.
        #[arg(long, env = "TRIGRASP_PROBE_ADDR", default_value = "127.0.0.1:8080")]
        addr: String,
        /// The path asked.
        #[arg(long, env = "TRIGRASP_PROBE_PATH", default_value = "/health/ready")]
        path: String,
        /// Limit for connecting, and for writing and each read, in milliseconds.
        #[arg(long, env = "TRIGRASP_PROBE_TIMEOUT_MS", default_value_t = 3000)]
        timeout_ms: u64,
    },
    /// Show the GPU adapter that would be used.
    Devices {
        /// Which adapter: auto (hardware GPU, else software), hardware, software.
        #[arg(long, env = "TRIGRASP_ADAPTER", default_value = "auto")]
        adapter: String,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Time every kernel family on GNAC layer shapes: GPU adapter and CPU twin.
    Kernels {
        /// Which adapter: auto, hardware, software.
        #[arg(long, env = "TRIGRASP_ADAPTER", default_value = "auto")]
        adapter: String,
        /// Timed repetitions per kernel on the GPU.
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Timed repetitions per kernel for the CPU twins (0: skip them).
        #[arg(long, default_value_t = 3)]
        cpu_repeats: usize,
        /// Storage of the GPU kernels: f32, f16 (adapters with SHADER_F16) or auto.
        #[arg(long, default_value = "f32", value_name = "f32|f16|auto", value_parser = parse_precision)]
        precision: PrecisionChoice,
    },
    /// Time the whole forward pass (batch 1) on each backend; conv GFLOP/s and the GEMM peak.
    Model {
        /// Backends, comma-separated: cpu, software, gpu, cpu-reference, auto.
        #[arg(long, value_delimiter = ',', default_value = "cpu", value_parser = parse_backend)]
        backend: Vec<BackendChoice>,
        /// Arithmetic: f32, f16 (GPU backends with SHADER_F16), bf16 (cpu backend, AMX CPUs)
        /// or auto (each backend's fast one where the machine has it).
        #[arg(long, env = "TRIGRASP_PRECISION", default_value = "f32")]
        #[arg(value_name = "f32|f16|bf16|auto", value_parser = parse_precision)]
        precision: PrecisionChoice,
        /// Weights file (safetensors); default: the shipped weights.
        #[arg(long, env = "TRIGRASP_WEIGHTS")]
        weights: Option<PathBuf>,
        /// Side of the square input (a multiple of 16).
        #[arg(long, default_value_t = 320)]
        size: usize,
        /// Timed forward passes per backend.
        #[arg(long, default_value_t = 50)]
        runs: usize,
        /// Untimed forward passes before them (the first prepares the plan).
        #[arg(long, default_value_t = 5)]
        warmup: usize,
        /// Timed runs of each convolution alone on the native backend (0: skip).
        #[arg(long, default_value_t = 10)]
        layer_runs: usize,
        /// Side of the square sgemm timed as the GEMM peak (0: skip).
        #[arg(long, default_value_t = 1024)]
        gemm_size: usize,
        /// Side of the square bf16 product timed on AMX tiles as the AMX peak (0: skip; a
        /// multiple of 32; skipped on CPUs without AMX, or under TRIGRASP_SIMD=narrow).
        #[arg(long, default_value_t = 0, value_parser = amx_gemm_side)]
        amx_gemm_size: usize,
        /// PNG or JPEG to preprocess into the input (centred square); default: a fixed fill.
        #[arg(long)]
        image: Option<PathBuf>,
        /// Write the input tensor as raw little-endian f32 (NCHW).
        #[arg(long)]
        save_input: Option<PathBuf>,
        /// Write the first backend's outputs as raw little-endian f32 (confidence, angle, width).
        #[arg(long)]
        save_outputs: Option<PathBuf>,
        /// Also print the detector's time node by node (native: wall clock; gpu, software: GPU
        /// timestamp queries where the adapter has them, else the reason there is no table).
        #[arg(long)]
        nodes: bool,
        /// Batch sizes above 1 to time as well, comma-separated (2..=64): the same input
        /// repeated, forward and detector, images/s.
        #[arg(long, value_delimiter = ',', value_parser = clap::value_parser!(u16).range(2..=64))]
        batches: Vec<u16>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Time the whole detector at several sets of scales (multi-scale detection's cost), heads
    /// at the peaks and dense, runs interleaved.
    Scales {
        /// PNG or JPEG frame, run with the default region (the centred square).
        #[arg(long)]
        image: PathBuf,
        /// Sets of scales separated by `;`, the first `1` (e.g. "1;1,0.67;1,0.75,0.5").
        #[arg(long, default_value = "1;1,0.67;1,0.75,0.5")]
        sets: String,
        /// Head evaluations, comma-separated: peaks, dense.
        #[arg(long, value_delimiter = ',', default_value = "peaks,dense", value_parser = parse_heads)]
        heads: Vec<HeadEvaluation>,
        /// Backend.
        #[arg(long, default_value = "cpu", value_parser = parse_backend)]
        backend: BackendChoice,
        /// Arithmetic: f32, f16 (GPU backends with SHADER_F16), bf16 (cpu backend, AMX CPUs)
        /// or auto (each backend's fast one where the machine has it).
        #[arg(long, env = "TRIGRASP_PRECISION", default_value = "f32")]
        #[arg(value_name = "f32|f16|bf16|auto", value_parser = parse_precision)]
        precision: PrecisionChoice,
        /// Weights file (safetensors); default: the shipped weights.
        #[arg(long, env = "TRIGRASP_WEIGHTS")]
        weights: Option<PathBuf>,
        /// Timed detections per configuration.
        #[arg(long, default_value_t = 20)]
        runs: usize,
        /// Untimed detections per configuration first.
        #[arg(long, default_value_t = 3)]
        warmup: usize,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
}

/// The detector's scales as one command-line value (`auto` or `1,0.67`).
#[derive(Clone, Debug)]
struct Scales(Vec<f32>);

fn parse_scales_arg(text: &str) -> Result<Scales, String> {
    parse_scales(text).map(Scales).map_err(|e| e.to_string())
}

/// `--amx-gemm-size`: 0 (skip) or a positive multiple of 32 (whole AMX blocks).
fn amx_gemm_side(text: &str) -> Result<usize, String> {
    let side: usize = text.parse().map_err(|_| format!("not a whole number: {text:?}"))?;
    if side.is_multiple_of(32) && side <= 8192 {
        Ok(side)
    } else {
        Err(format!("{side} is not 0 or a multiple of 32 up to 8192"))
    }
}

fn open_gpu(adapter: &str) -> Result<GpuContext> {
    let preference: AdapterPreference = adapter.parse()?;
    GpuContext::new(GpuOptions { adapter: preference, ..Default::default() })
        .context("creating the GPU context")
}

/// `trigrasp eval`: the test images of a split through the detector; progress and failures on
/// stderr, the summary on stdout ending with the `triangle:` and `rectangle:` lines.
fn eval_command(args: &EvalArgs) -> Result<()> {
    let (kind, set, verbose) = (args.split, args.set, args.verbose);
    let root = eval::data_root(args.data.as_deref())?;
    let split = Split::load(&eval::splits_dir(args.splits.as_deref()), kind)?;
    let mut samples = eval::list_samples(&root, set, &split.test)?;
    samples.truncate(args.limit.unwrap_or(usize::MAX));
    if let Some(base) = args.base {
        anyhow::ensure!(
            base.is_finite() && base > 0.0,
            "--base must be a positive number of pixels"
        );
    }
    let (engine, auto) = args.model.open()?;
    if let Some(auto) = auto {
        eprintln!("eval: backend auto: {}", auto.reason);
    }
    let configured_base = engine.model().config.base;
    let contaminated = match eval::held_out_splits(engine.model().card.as_ref()) {
        Some(held_out) if !held_out.iter().any(|k| k == kind.name()) => {
            let which = if held_out.is_empty() { "none".to_string() } else { held_out.join(", ") };
            anyhow::ensure!(
                args.allow_trained_on_test,
                "these weights were trained on the {kind} split's test ids (their model card holds \
                 out the test ids of: {which}), so their score there measures memory, not accuracy; \
                 evaluate the per-split weights instead, or pass --allow-trained-on-test"
            );
            eprintln!("WARNING: the weights were trained on the {kind} test ids: the figures below are not accuracy");
            true
        }
        Some(_) => false,
        None => {
            eprintln!(
                "warning: the weights' model card does not say which ids they were trained on"
            );
            false
        }
    };
    let (model_id, backend) = (engine.model().model_id.clone(), engine.backend().describe());
    let mut detector = Detector::new(engine, ImageLimits::default());
    let what = format!(
        "model {model_id} on {backend}, split {kind} (seed {}), set {set}: {} images of {} test ids",
        split.seed, samples.len(), split.test.len()
    );
    eprintln!("eval: {what}, data {}", root.display());
    anyhow::ensure!(
        set == EvalSet::Raw || args.roi_policy == "window",
        "--roi-policy {} frames raw frames: add --set raw",
        args.roi_policy
    );
    let policies: Vec<RoiPolicy> = match args.roi_policy.as_str() {
        "whole" => vec![RoiPolicy::Whole],
        "depth" => vec![RoiPolicy::Depth],
        "sweep" => SWEEP_SCALES.iter().map(|&s| RoiPolicy::Scaled(s)).collect(),
        _ => vec![RoiPolicy::Window],
    };
    let camera = match args.camera_distance {
        None => None,
        Some(k) => {
            anyhow::ensure!(
                set == EvalSet::Raw,
                "--camera-distance moves the camera of raw frames: add --set raw"
            );
            let (lo, hi) = eval::distance::DISTANCE_RANGE;
            Some(
                eval::distance::FartherCamera::new(k, &eval::CORNELL_INTRINSICS).with_context(
                    || format!("--camera-distance must be in [{lo}, {hi}], not {k}"),
                )?,
            )
        }
    };
    let start = std::time::Instant::now();
    let mut run = |raw_roi: RoiPolicy| {
        let scales = args.scales.0.clone();
        let config =
            EvalConfig { base: args.base, raw_roi, scales, camera, ..EvalConfig::default() };
        eval::evaluate(&mut detector, &samples, &config, &mut |event| match event {
            EvalEvent::Image { sample, outcome: Outcome::Failed(why) } => {
                eprintln!("{}: failed: {why}", sample.name)
            }
            EvalEvent::Image { sample, outcome: Outcome::Scored { grasp, verdict } } if verbose => {
                let mark = |ok: bool| if ok { "ok" } else { "miss" };
                let grasp = grasp.map_or("no grasp".into(), |g| {
                    format!(
                        "x={:.0} y={:.0} theta={:.1}deg w={:.1} conf={:.3}",
                        g.x,
                        g.y,
                        g.theta.to_degrees(),
                        g.width,
                        g.confidence
                    )
                });
                println!(
                    "{}: {grasp} triangle={} strict={} rectangle={}",
                    sample.name,
                    mark(verdict.triangle),
                    mark(verdict.triangle_strict),
                    mark(verdict.rectangle)
                );
            }
            EvalEvent::Image { .. } => {}
            EvalEvent::Progress { done, total, report } => eprintln!(
                "[{done}/{total}] {} triangle {}, rectangle {} ({:.1} s)",
                raw_roi.name(),
                report.triangle(),
                report.rectangle(),
                start.elapsed().as_secs_f64()
            ),
        })
    };
    let reports: Vec<(RoiPolicy, Report)> = policies.iter().map(|&p| (p, run(p))).collect();
    if policies.contains(&RoiPolicy::Depth) {
        let mut sides: Vec<u32> = samples
            .iter()
            .filter_map(|s| {
                eval::depth_roi(s, RoiPolicy::Depth.roi(640, 480), camera.as_ref()).ok()
            })
            .map(|roi| roi.w)
            .collect();
        sides.sort_unstable();
        if let (Some(first), Some(last)) = (sides.first(), sides.last()) {
            println!(
                "depth ROI side: median {} px (min {first}, max {last}) over {} frames; the window is {} px",
                sides[sides.len() / 2],
                sides.len(),
                eval::RAW_ROI.w
            );
        }
    }
    let report = reports.last().map(|(_, r)| *r).unwrap_or_default();
    let seconds = start.elapsed().as_secs_f64();
    println!(
        "{what}, {seconds:.1} s ({:.1} ms per image)",
        1e3 * seconds / report.images.max(1) as f64
    );
    if let Some(c) = &camera {
        println!(
            "camera: {} times the frames' distance (image and depth shrunk about the principal \
             point, depth times the factor, labels mapped)",
            c.factor
        );
    }
    println!("skipped: {} images without labels (not counted)", report.skipped);
    println!(
        "failed: {} images (counted wrong); no grasp: {} images (counted wrong)",
        report.failed, report.no_grasp
    );
    let base = args.base.unwrap_or(configured_base);
    let whose = if args.base.is_some() { "set by --base" } else { "the model's configured base" };
    println!(
        "metrics: triangle = base d {base} px at the network input ({whose}); triangle strict = \
         base d = each ground-truth rectangle's jaw size; rectangle = parallel-jaw IoU > 0.25 and \
         axis within 30 deg mod pi"
    );
    if contaminated {
        println!("WARNING: trained on these test ids (--allow-trained-on-test): not an accuracy");
    }
    if reports.len() > 1 {
        // One row per window scale; the frame size is that of the first sample (640x480).
        for (policy, r) in &reports {
            let RoiPolicy::Scaled(scale) = *policy else { continue };
            let side = policy.roi(640, 480).w;
            println!(
                "scale {scale:.2} (ROI {side} px): triangle {}, triangle strict {}, rectangle {}",
                r.triangle(),
                r.triangle_strict(),
                r.rectangle()
            );
        }
        return Ok(());
    }
    for line in report.metric_lines() {
        println!("{line}");
    }
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Predict {
            image,
            json,
            top_k,
            min_confidence,
            roi,
            base,
            scales,
            depth,
            depth_size,
            camera,
            reject_infeasible,
            overlay,
            model,
        } => {
            let engine = model.engine()?;
            let (model_id, backend) =
                (engine.model().model_id.clone(), engine.backend().describe());
            let mut detector = Detector::new(engine, ImageLimits::default());
            let bytes =
                std::fs::read(&image).with_context(|| format!("reading {}", image.display()))?;
            let given = match roi {
                Some(RoiChoice::Given(roi)) => Some(roi),
                Some(RoiChoice::FromDepth) | None => None,
            };
            let options =
                DetectOptions { roi: given, top_k, min_confidence, base, scales: scales.0 };
            let spatial = match (&depth, &camera) {
                (Some(depth), Some(camera)) => {
                    let setup = std::fs::read_to_string(camera)
                        .with_context(|| format!("reading {}", camera.display()))?;
                    let setup = CameraSetup::from_json(&setup)
                        .with_context(|| format!("camera file {}", camera.display()))?;
                    let raw = std::fs::read(depth)
                        .with_context(|| format!("reading {}", depth.display()))?;
                    let depth = match &depth_size {
                        Some(size) => {
                            let (w, h) = size
                                .split_once('x')
                                .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
                                .context("--depth-size is WxH, e.g. 640x480")?;
                            DepthImage::from_f32_le(&raw, w, h)?
                        }
                        None => DepthImage::from_file_bytes(&raw, setup.depth_scale)?,
                    };
                    Some((depth, setup))
                }
                _ => None,
            };
            let mut detection = match (&spatial, roi) {
                (Some((depth, setup)), Some(RoiChoice::FromDepth)) => {
                    let (detection, _, chosen) = detector.detect_decoded_depth_roi(
                        &bytes,
                        &options,
                        depth,
                        &setup.intrinsics,
                    )?;
                    if !json {
                        println!(
                            "region from depth: {} (table at {:.3} m)",
                            chosen.roi, chosen.table_depth_m
                        );
                    }
                    detection
                }
                (None, Some(RoiChoice::FromDepth)) => {
                    anyhow::bail!(
                        "--roi auto-depth chooses the region from depth: add --depth and --camera"
                    )
                }
                _ => detector.detect_bytes(&bytes, &options)?,
            };
            if let Some((depth, setup)) = &spatial {
                detection.lift(depth, setup, reject_infeasible)?;
            }
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&DetectionJson::new(
                        &detection, &model_id, &backend
                    ))?
                );
            } else {
                println!(
                    "{} ({}x{}), model {model_id} on {backend}",
                    image.display(),
                    detection.width,
                    detection.height
                );
                println!(
                    "{:>4} {:>8} {:>8} {:>8} {:>8} {:>8} {:>6}",
                    "rank", "x", "y", "theta°", "w", "d", "conf"
                );
                for (i, g) in detection.grasps.iter().enumerate() {
                    println!(
                        "{:>4} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>6.3}",
                        i + 1,
                        g.x,
                        g.y,
                        g.theta.to_degrees(),
                        g.width,
                        g.base,
                        g.confidence
                    );
                }
                let t = detection.timings;
                println!(
                    "ms: decode {:.1}, preprocess {:.1}, inference {:.1}, postprocess {:.1}",
                    t.decode_ms, t.preprocess_ms, t.inference_ms, t.postprocess_ms
                );
            }
            if let Some(path) = overlay {
                let mut picture = trigrasp::grasp::decode_image(&bytes, &detector.limits)?;
                let checks = detection.feasibility();
                draw_checked(
                    &mut picture,
                    &detection.grasps,
                    checks.as_deref(),
                    &OverlayStyle::default(),
                );
                picture.save(&path).with_context(|| format!("writing {}", path.display()))?;
            }
        }
        Command::Eval(args) => eval_command(&args)?,
        Command::Serve(args) => trigrasp::server::run(args)?,
        Command::Probe { addr, path, timeout_ms } => {
            let config = ProbeConfig { addr, path, timeout: Duration::from_millis(timeout_ms) };
            println!("{}", probe(&config)?);
        }
        Command::Devices { adapter } => {
            let ctx = open_gpu(&adapter)?;
            println!("adapter: {}", ctx.adapter);
            println!("max storage binding: {} MiB", ctx.max_binding_bytes() >> 20);
            let l = &ctx.limits;
            println!(
                "compute workgroups: {} invocations, size x {}, {} bytes of workgroup memory",
                l.max_compute_invocations_per_workgroup,
                l.max_compute_workgroup_size_x,
                l.max_compute_workgroup_storage_size
            );
            println!("timestamp queries: {}", ctx.timestamps);
            for (name, offered) in ctx.feature_report() {
                println!("{name}: {}", if offered { "yes" } else { "no" });
            }
        }
        Command::Bench {
            what: BenchCommand::Kernels { adapter, repeats, cpu_repeats, precision },
        } => {
            let ctx = open_gpu(&adapter)?;
            let precision = precision.gpu(&ctx)?;
            println!("adapter: {} ({precision} storage)", ctx.adapter);
            let cpu_twins = (cpu_repeats > 0).then_some(cpu_repeats);
            let config = BenchConfig { repeats, cpu_twins, precision };
            let rows = bench_kernels(Some(&ctx), config)?;
            println!(
                "{:<44} {:>18} {:>10} {:>9} {:>10} {:>9} {:>10} {:>9}",
                "kernel",
                "input",
                "gpu ms",
                "GFLOP/s",
                "twin ms",
                "GFLOP/s",
                "native ms",
                "GFLOP/s"
            );
            for row in rows {
                let fmt = |ms: Option<f64>| match ms {
                    Some(ms) => (format!("{ms:.3}"), format!("{:.2}", row.gflops(ms))),
                    None => ("-".into(), "-".into()),
                };
                let (g, gf) = fmt(row.gpu_ms);
                let (c, cf) = fmt(row.cpu_ms);
                let (n, nf) = fmt(row.native_ms);
                println!(
                    "{:<44} {:>18} {:>10} {:>9} {:>10} {:>9} {:>10} {:>9}",
                    row.name,
                    row.input.to_string(),
                    g,
                    gf,
                    c,
                    cf,
                    n,
                    nf
                );
            }
        }
        Command::Bench {
            what:
                BenchCommand::Model {
                    backend,
                    precision,
                    weights,
                    size,
                    runs,
                    warmup,
                    layer_runs,
                    gemm_size,
                    amx_gemm_size,
                    image,
                    save_input,
                    save_outputs,
                    nodes,
                    batches,
                    json,
                },
        } => {
            let config = ModelBenchConfig {
                weights: weights.unwrap_or_else(default_weights_path),
                backends: backend,
                precision,
                size,
                warmup,
                runs,
                layer_runs,
                gemm_size: (gemm_size > 0).then_some(gemm_size),
                amx_gemm_size: (amx_gemm_size > 0).then_some(amx_gemm_size),
                image,
                save_input,
                save_outputs,
                nodes,
                batches: batches.into_iter().map(usize::from).collect(),
            };
            let report = bench_model(&config)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{report}");
            }
        }
        Command::Bench {
            what:
                BenchCommand::Scales {
                    image,
                    sets,
                    heads,
                    backend,
                    precision,
                    weights,
                    runs,
                    warmup,
                    json,
                },
        } => {
            let scale_sets = sets
                .split(';')
                .map(|set| parse_scales(set).with_context(|| format!("--sets: {set:?}")))
                .collect::<Result<Vec<_>>>()?;
            let config = ScalesBenchConfig {
                weights: weights.unwrap_or_else(default_weights_path),
                backend,
                precision,
                image,
                scale_sets,
                heads,
                warmup,
                runs,
            };
            let report = bench_scales(&config)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{report}");
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    line_alloc::keep_large_blocks_in_the_heap();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
