//! Configuration of the service: the command-line / environment form ([`ServeArgs`], every flag
//! also a `TRIGRASP_*` variable) and the typed form the server runs with ([`ServerConfig`]).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use thiserror::Error;

use crate::args::ModelArgs;
use crate::backend::native::PrecisionChoice;
use crate::backend::{BackendChoice, HeadEvaluation};
use crate::grasp::spatial::CameraSetup;
use crate::grasp::ImageLimits;

/// Default largest request body: 32 MiB.
pub const DEFAULT_MAX_BODY_BYTES: usize = 32 << 20;
/// Default number of inference workers (each owns one engine).
pub const DEFAULT_WORKERS: usize = 1;
/// Default number of requests that may wait for a worker before new ones get 503.
pub const DEFAULT_QUEUE: usize = 16;
/// Default number of grasp requests being read or served at once (memory bound: this times the
/// body limit); beyond it the answer is 503 `overloaded`.
pub const DEFAULT_MAX_IN_FLIGHT: usize = 32;
/// Default time a request may take from arrival to answer.
pub const DEFAULT_REQUEST_TIMEOUT_MS: u64 = 30_000;
/// Default number of recent requests the latency summary covers.
pub const DEFAULT_LATENCY_WINDOW: usize = 1024;
/// Default longest wait for in-flight requests after a shutdown signal.
pub const DEFAULT_SHUTDOWN_TIMEOUT_MS: u64 = 30_000;
/// Default Retry-After of 503 answers, seconds.
pub const DEFAULT_RETRY_AFTER_S: u64 = 1;

/// Log line format.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Text,
    /// One JSON object per line (for log collectors).
    Json,
}

/// Options of `trigrasp serve`; every flag can also be set by its environment variable.
#[derive(clap::Args, Debug, Clone)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "TRIGRASP_ADDR", default_value = "0.0.0.0:8080")]
    pub addr: SocketAddr,
    /// Address of the KServe v2 gRPC service (`inference.GRPCInferenceService`; Triton's
    /// customary port is 8001, e.g. `0.0.0.0:8001`); unset: no gRPC.
    #[arg(long, env = "TRIGRASP_GRPC_ADDR")]
    pub grpc_addr: Option<SocketAddr>,
    /// Weights, backend, heads and precision.
    #[command(flatten)]
    pub model: ModelArgs,
    /// Inference workers, each with its own engine.
    #[arg(long, env = "TRIGRASP_WORKERS", default_value_t = DEFAULT_WORKERS)]
    pub workers: usize,
    /// Requests that may wait for a worker; beyond that the answer is 503 with Retry-After.
    #[arg(long, env = "TRIGRASP_QUEUE", default_value_t = DEFAULT_QUEUE)]
    pub queue: usize,
    /// Grasp requests being read or served at once; beyond that the answer is 503 with Retry-After.
    #[arg(long, env = "TRIGRASP_MAX_IN_FLIGHT", default_value_t = DEFAULT_MAX_IN_FLIGHT)]
    pub max_in_flight: usize,
    /// Largest request body in bytes (413 beyond it).
    #[arg(long, env = "TRIGRASP_MAX_BODY_BYTES", default_value_t = DEFAULT_MAX_BODY_BYTES)]
    pub max_body_bytes: usize,
    /// Largest image in pixels (width x height), checked from the header before decoding.
    #[arg(long, env = "TRIGRASP_MAX_PIXELS", default_value_t = ImageLimits::default().max_pixels)]
    pub max_pixels: u64,
    /// Longest time one request may take, in milliseconds (then 503 `timeout`).
    #[arg(long, env = "TRIGRASP_REQUEST_TIMEOUT_MS", default_value_t = DEFAULT_REQUEST_TIMEOUT_MS)]
    pub request_timeout_ms: u64,
    /// On SIGTERM / Ctrl-C: milliseconds to keep accepting requests with readiness already
    /// false (so a load balancer can stop sending), before draining.
    #[arg(long, env = "TRIGRASP_DRAIN_DELAY_MS", default_value_t = 0)]
    pub drain_delay_ms: u64,
    /// Longest wait for in-flight requests after a shutdown signal, in milliseconds.
    #[arg(long, env = "TRIGRASP_SHUTDOWN_TIMEOUT_MS", default_value_t = DEFAULT_SHUTDOWN_TIMEOUT_MS)]
    pub shutdown_timeout_ms: u64,
    /// Seconds a client is told to wait (Retry-After) when the queue is full or the model loads.
    #[arg(long, env = "TRIGRASP_RETRY_AFTER_S", default_value_t = DEFAULT_RETRY_AFTER_S)]
    pub retry_after_s: u64,
    /// Recent requests covered by `GET /v1/latency`.
    #[arg(long, env = "TRIGRASP_LATENCY_WINDOW", default_value_t = DEFAULT_LATENCY_WINDOW)]
    pub latency_window: usize,
    /// The cell's camera and gripper as JSON (the format of `predict --camera`): used for
    /// requests that send depth without a `camera` part.
    #[arg(long, env = "TRIGRASP_CAMERA_CONFIG")]
    pub camera_config: Option<PathBuf>,
    /// Log format.
    #[arg(long, env = "TRIGRASP_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    /// Log filter (tracing `EnvFilter` syntax, e.g. `info` or `trigrasp=debug`).
    #[arg(long, env = "TRIGRASP_LOG", default_value = "info")]
    pub log: String,
}

/// A configuration value out of range.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum ConfigError {
    /// A count that must be at least 1 is 0.
    #[error("{0} must be at least 1")]
    Zero(&'static str),
    /// The camera configuration file cannot be used.
    #[error("camera configuration {path}: {reason}")]
    Camera {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
}

/// The service's configuration, typed.
#[derive(Clone, Debug)]
pub struct ServerConfig {
    /// Address to listen on (port 0: any free port).
    pub addr: SocketAddr,
    /// Address of the gRPC service (port 0: any free port); `None`: no gRPC.
    pub grpc_addr: Option<SocketAddr>,
    /// Weights file.
    pub weights: PathBuf,
    /// Backend choice.
    pub backend: BackendChoice,
    /// How the angle and width heads are evaluated.
    pub heads: HeadEvaluation,
    /// The cpu backend's arithmetic.
    pub precision: PrecisionChoice,
    /// Inference workers.
    pub workers: usize,
    /// Queue capacity (requests waiting for a worker).
    pub queue: usize,
    /// Grasp requests being read or served at once.
    pub max_in_flight: usize,
    /// Largest request body, bytes.
    pub max_body_bytes: usize,
    /// Limits on decoded images.
    pub image_limits: ImageLimits,
    /// Longest request.
    pub request_timeout: Duration,
    /// Time readiness is false before draining starts.
    pub drain_delay: Duration,
    /// Longest drain.
    pub shutdown_timeout: Duration,
    /// Retry-After, seconds.
    pub retry_after_s: u64,
    /// Latency window size (requests).
    pub latency_window: usize,
    /// The cell's camera and gripper, for depth requests without a `camera` part.
    pub camera: Option<CameraSetup>,
}

impl ServerConfig {
    /// Defaults, serving `weights` on `addr` with `backend`.
    pub fn new(addr: SocketAddr, weights: PathBuf, backend: BackendChoice) -> Self {
        Self {
            addr,
            grpc_addr: None,
            weights,
            backend,
            heads: HeadEvaluation::default(),
            precision: PrecisionChoice::default(),
            workers: DEFAULT_WORKERS,
            queue: DEFAULT_QUEUE,
            max_in_flight: DEFAULT_MAX_IN_FLIGHT,
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            image_limits: ImageLimits::default(),
            request_timeout: Duration::from_millis(DEFAULT_REQUEST_TIMEOUT_MS),
            drain_delay: Duration::ZERO,
            shutdown_timeout: Duration::from_millis(DEFAULT_SHUTDOWN_TIMEOUT_MS),
            retry_after_s: DEFAULT_RETRY_AFTER_S,
            latency_window: DEFAULT_LATENCY_WINDOW,
            camera: None,
        }
    }

    /// Checks the counts.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let counts = [
            ("workers", self.workers),
            ("queue", self.queue),
            ("max_in_flight", self.max_in_flight),
            ("latency_window", self.latency_window),
        ];
        match counts.iter().find(|(_, v)| *v == 0) {
            Some((name, _)) => Err(ConfigError::Zero(name)),
            None => Ok(()),
        }
    }
}

/// Reads and checks a camera configuration file.
fn read_camera(path: &std::path::Path) -> Result<CameraSetup, ConfigError> {
    let failed = |reason: String| ConfigError::Camera { path: path.display().to_string(), reason };
    let text = std::fs::read_to_string(path).map_err(|e| failed(e.to_string()))?;
    CameraSetup::from_json(&text).map_err(|e| failed(e.to_string()))
}

impl TryFrom<ServeArgs> for ServerConfig {
    type Error = ConfigError;

    fn try_from(a: ServeArgs) -> Result<Self, ConfigError> {
        let config = Self {
            addr: a.addr,
            grpc_addr: a.grpc_addr,
            weights: a.model.weights_path(),
            backend: a.model.backend,
            heads: a.model.heads,
            precision: a.model.precision,
            workers: a.workers,
            queue: a.queue,
            max_in_flight: a.max_in_flight,
            max_body_bytes: a.max_body_bytes,
            image_limits: ImageLimits { max_pixels: a.max_pixels },
            request_timeout: Duration::from_millis(a.request_timeout_ms),
            drain_delay: Duration::from_millis(a.drain_delay_ms),
            shutdown_timeout: Duration::from_millis(a.shutdown_timeout_ms),
            retry_after_s: a.retry_after_s,
            latency_window: a.latency_window,
            camera: a.camera_config.as_deref().map(read_camera).transpose()?,
        };
        config.validate()?;
        Ok(config)
    }
}
