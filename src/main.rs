//! The `trigrasp` command line: inspect devices, benchmark kernels (more subcommands join as
//! the model, evaluation and service land).

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use trigrasp::bench::{bench_kernels, BenchConfig};
use trigrasp::gpu::{AdapterPreference, GpuContext, GpuOptions};

#[derive(Parser)]
#[command(name = "trigrasp", version, about = "Three-finger grasp detection (GNAC) on WGSL kernels and a native CPU path")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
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
    },
}

fn open_gpu(adapter: &str) -> Result<GpuContext> {
    let preference: AdapterPreference = adapter.parse()?;
    GpuContext::new(GpuOptions { adapter: preference, apis: None }).context("creating the GPU context")
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Devices { adapter } => {
            let ctx = open_gpu(&adapter)?;
            println!("adapter: {}", ctx.adapter);
            println!("max storage binding: {} MiB", ctx.max_binding_bytes() >> 20);
        }
        Command::Bench { what: BenchCommand::Kernels { adapter, repeats, cpu_repeats } } => {
            let ctx = open_gpu(&adapter)?;
            println!("adapter: {}", ctx.adapter);
            let config = BenchConfig { repeats, cpu_twins: (cpu_repeats > 0).then_some(cpu_repeats) };
            let rows = bench_kernels(Some(&ctx), config)?;
            println!("{:<34} {:>18} {:>10} {:>9} {:>10} {:>9}", "kernel", "input", "gpu ms", "GFLOP/s", "twin ms", "GFLOP/s");
            for row in rows {
                let fmt = |ms: Option<f64>| match ms {
                    Some(ms) => (format!("{ms:.3}"), format!("{:.2}", row.gflops(ms))),
                    None => ("-".into(), "-".into()),
                };
                let (g, gf) = fmt(row.gpu_ms);
                let (c, cf) = fmt(row.cpu_ms);
                println!("{:<34} {:>18} {:>10} {:>9} {:>10} {:>9}", row.name, row.input.to_string(), g, gf, c, cf);
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
