//! The `trigrasp` command line: its arguments (clap) and one module per subcommand, each taking
//! the user's words into the library's types and printing the answer.
//!
//! - [`predict`]: the grasps of one image (table or JSON, metres with depth, overlay);
//! - [`eval`]: the paper's metrics on a split;
//! - [`devices`]: the GPU adapter;
//! - [`bench`]: `bench kernels|model|scales`.
//!
//! `serve` and `probe` are the library's (`trigrasp::server`).

use std::time::Duration;

use anyhow::Result;
use clap::{Parser, Subcommand};

use trigrasp::grasp::parse_scales;
use trigrasp::server::probe::{probe, ProbeConfig};
use trigrasp::server::ServeArgs;

mod bench;
mod devices;
mod eval;
mod predict;

use bench::BenchCommand;
use eval::EvalArgs;
use predict::PredictArgs;

#[derive(Parser)]
#[command(
    name = "trigrasp",
    version,
    about = "Three-finger grasp detection (GNAC) on WGSL kernels and a native CPU path"
)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Detect grasps in a PNG or JPEG image.
    Predict(PredictArgs),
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

/// The detector's scales as one command-line value (`auto` or `1,0.67`).
#[derive(Clone, Debug)]
struct Scales(Vec<f32>);

fn parse_scales_arg(text: &str) -> Result<Scales, String> {
    parse_scales(text).map(Scales).map_err(|e| e.to_string())
}

/// Runs the command `cli` names.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Predict(args) => predict::run(args)?,
        Command::Eval(args) => eval::run(&args)?,
        Command::Serve(args) => trigrasp::server::run(args)?,
        Command::Probe { addr, path, timeout_ms } => {
            let config = ProbeConfig { addr, path, timeout: Duration::from_millis(timeout_ms) };
            println!("{}", probe(&config)?);
        }
        Command::Devices { adapter } => devices::run(&adapter)?,
        Command::Bench { what } => bench::run(what)?,
    }
    Ok(())
}
