//! `trigrasp bench kernels|model|scales`: the benchmarks of `trigrasp::bench`, their flags and
//! their reports (a table, or JSON for `bench/run`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;

use trigrasp::args::{default_weights_path, parse_backend, parse_heads, parse_precision};
use trigrasp::backend::{BackendChoice, HeadEvaluation, PrecisionChoice};
use trigrasp::bench::{
    bench_kernels, bench_model, bench_scales, BenchConfig, ModelBenchConfig, ScalesBenchConfig,
};
use trigrasp::grasp::parse_scales;

use super::devices::open_gpu;

// `trigrasp bench`'s subcommands (a plain comment: clap takes doc comments as help text).
#[derive(Subcommand)]
pub enum BenchCommand {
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

/// `--amx-gemm-size`: 0 (skip) or a positive multiple of 32 (whole AMX blocks).
fn amx_gemm_side(text: &str) -> Result<usize, String> {
    let side: usize = text.parse().map_err(|_| format!("not a whole number: {text:?}"))?;
    if side.is_multiple_of(32) && side <= 8192 {
        Ok(side)
    } else {
        Err(format!("{side} is not 0 or a multiple of 32 up to 8192"))
    }
}

/// Runs one benchmark and prints its report.
pub fn run(what: BenchCommand) -> Result<()> {
    match what {
        BenchCommand::Kernels { adapter, repeats, cpu_repeats, precision } => {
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
