//! Configuration of the service: the command-line / environment form ([`ServeArgs`], every flag
//! also a `TRIGRASP_*` variable) and the typed form the server runs with ([`ServerConfig`]).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use thiserror::Error;

use super::keys::{ApiKeys, KeyFileError};
use crate::args::ModelArgs;
use crate::backend::PrecisionChoice;
use crate::backend::{BackendChoice, HeadEvaluation};
use crate::grasp::spatial::CameraSetup;
use crate::grasp::{parse_scales, ImageLimits};

/// Default largest request body: 32 MiB.
pub const DEFAULT_MAX_BODY_BYTES: usize = 32 << 20;
/// Default number of inference workers (each owns one engine).
pub const DEFAULT_WORKERS: usize = 1;
/// Default nice value added to the inference threads.
pub const DEFAULT_WORKER_NICE: i32 = 5;
/// Default number of requests that may wait for a worker before new ones get 503.
pub const DEFAULT_QUEUE: usize = 16;
/// Default number of grasp requests being decoded, queued or served at once (counted once their
/// body has arrived); beyond it the answer is 503 `overloaded`.
pub const DEFAULT_MAX_IN_FLIGHT: usize = 32;
/// Default time a request may take from arrival to answer.
pub const DEFAULT_REQUEST_TIMEOUT_MS: u64 = 30_000;
/// Default number of recent requests the latency summary covers.
pub const DEFAULT_LATENCY_WINDOW: usize = 1024;
/// Default longest wait for in-flight requests after a shutdown signal.
pub const DEFAULT_SHUTDOWN_TIMEOUT_MS: u64 = 30_000;
/// Default Retry-After of 503 answers, seconds.
pub const DEFAULT_RETRY_AFTER_S: u64 = 1;
/// Default most open client connections (lowered to what the descriptor limit allows).
pub const DEFAULT_MAX_CONNECTIONS: usize = 4096;
/// Default time a connection may take to send a request's headers.
pub const DEFAULT_HEADER_TIMEOUT_MS: u64 = 10_000;
/// Default time an idle keep-alive connection stays open.
pub const DEFAULT_KEEP_ALIVE_TIMEOUT_MS: u64 = 5_000;
/// Default slowest average body upload, bytes per second (after the first second).
pub const DEFAULT_MIN_BODY_RATE: u64 = 16 << 10;
/// Default most request-body bytes held in memory at once, over all requests.
pub const DEFAULT_MAX_BUFFERED_BYTES: usize = 256 << 20;

/// Most requests one batched run may take (`--max-batch`).
pub const MAX_BATCH_LIMIT: usize = 32;
/// `--max-batch auto` on a hardware GPU. Not yet measured on one (docs/benchmarks.md, "Dynamic
/// batching", has the CPU and software-adapter figures only): a guess that a GPU runs 8 inputs
/// in about the time of a few.
pub const AUTO_MAX_BATCH_GPU: usize = 8;
/// Longest `--batch-wait-us`, microseconds.
pub const MAX_BATCH_WAIT_US: u64 = 100_000;
/// Default `--batch-wait-us`: 0, a worker batches only the requests already waiting and never
/// delays a lone one.
pub const DEFAULT_BATCH_WAIT_US: u64 = 0;

/// How many waiting requests a worker runs as one batch (`--max-batch`, `TRIGRASP_MAX_BATCH`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum MaxBatch {
    /// 1 on the CPU backends and the software adapter (a batch there gains little over its
    /// requests one by one: 0.96-1.04x the throughput of max-batch 1 at 8 clients on the cpu
    /// backend in docs/benchmarks.md, "Dynamic batching", 0.84-0.87x in an earlier run;
    /// about 1.1x, within noise, once on the software adapter, and a lone request never waits
    /// at 1), [`AUTO_MAX_BATCH_GPU`] on a hardware GPU.
    #[default]
    Auto,
    /// This many, 1 to [`MAX_BATCH_LIMIT`].
    Fixed(usize),
}

impl MaxBatch {
    /// The batch size for a backend on `adapter` (`None`: a CPU backend).
    pub fn resolve(self, adapter: Option<&crate::backend::wgpu::AdapterSummary>) -> usize {
        match self {
            Self::Fixed(n) => n,
            Self::Auto => match adapter {
                Some(a) if !a.is_software => AUTO_MAX_BATCH_GPU,
                _ => 1,
            },
        }
    }
}

impl std::fmt::Display for MaxBatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Auto => write!(f, "auto"),
            Self::Fixed(n) => write!(f, "{n}"),
        }
    }
}

impl std::str::FromStr for MaxBatch {
    type Err = String;

    /// `auto` or a whole number from 1 to [`MAX_BATCH_LIMIT`], digits only.
    fn from_str(text: &str) -> Result<Self, String> {
        if text == "auto" {
            return Ok(Self::Auto);
        }
        let shown: String = text.chars().take(32).collect();
        let bad = || {
            format!("must be \"auto\" or a whole number from 1 to {MAX_BATCH_LIMIT}, not {shown:?}")
        };
        if text.is_empty() || text.len() > 3 || !text.bytes().all(|b| b.is_ascii_digit()) {
            return Err(bad());
        }
        match text.parse::<usize>() {
            Ok(n) if (1..=MAX_BATCH_LIMIT).contains(&n) => Ok(Self::Fixed(n)),
            _ => Err(bad()),
        }
    }
}

/// Default scales of a request (`--scales`, `TRIGRASP_SCALES`).
pub const DEFAULT_SCALES: &str = "1";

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
    /// Nice value added to the inference threads, so that probes and refusals are answered
    /// first when the CPU is saturated (0 to 19; 0: same priority).
    #[arg(long, env = "TRIGRASP_WORKER_NICE", default_value_t = DEFAULT_WORKER_NICE, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub worker_nice: i32,
    /// Waiting grasp requests a worker runs as one batch of the network: `auto` (1 on the CPU
    /// backends and the software adapter, 8 on a hardware GPU, not yet measured there) or 1 to
    /// 32; each request's grasps are the same as alone.
    #[arg(long, env = "TRIGRASP_MAX_BATCH", default_value = "auto", value_parser = clap::value_parser!(MaxBatch))]
    pub max_batch: MaxBatch,
    /// Microseconds a worker waits for more requests to fill a batch after taking one (0 to
    /// 100000; 0: only the requests already waiting join it, a lone one never waits).
    #[arg(long, env = "TRIGRASP_BATCH_WAIT_US", default_value_t = DEFAULT_BATCH_WAIT_US, value_parser = clap::value_parser!(u64).range(0..=MAX_BATCH_WAIT_US))]
    pub batch_wait_us: u64,
    /// Requests that may wait for a worker; beyond that the answer is 503 with Retry-After.
    #[arg(long, env = "TRIGRASP_QUEUE", default_value_t = DEFAULT_QUEUE)]
    pub queue: usize,
    /// Grasp requests being decoded, queued or served at once, counted once their body has
    /// arrived; beyond that the answer is 503 with Retry-After.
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
    /// Most open client connections; beyond it the oldest connection with no request in
    /// progress is closed, or the new one is refused with 503. Lowered to fit the process's
    /// descriptor limit.
    #[arg(long, env = "TRIGRASP_MAX_CONNECTIONS", default_value_t = DEFAULT_MAX_CONNECTIONS)]
    pub max_connections: usize,
    /// Milliseconds a connection may take to send a request's headers, counted from its
    /// opening or from the previous answer; then it is closed (408).
    #[arg(long, env = "TRIGRASP_HEADER_TIMEOUT_MS", default_value_t = DEFAULT_HEADER_TIMEOUT_MS)]
    pub header_timeout_ms: u64,
    /// Milliseconds a keep-alive connection may stay idle between requests.
    #[arg(long, env = "TRIGRASP_KEEP_ALIVE_TIMEOUT_MS", default_value_t = DEFAULT_KEEP_ALIVE_TIMEOUT_MS)]
    pub keep_alive_timeout_ms: u64,
    /// Slowest average upload of a request body in bytes per second, after its first second
    /// (408 `body_too_slow` below it); 0 turns the check off.
    #[arg(long, env = "TRIGRASP_MIN_BODY_RATE", default_value_t = DEFAULT_MIN_BODY_RATE)]
    pub min_body_rate: u64,
    /// Most request-body bytes held in memory at once over all requests (503 `overloaded`
    /// beyond it); at least --max-body-bytes.
    #[arg(long, env = "TRIGRASP_MAX_BUFFERED_BYTES", default_value_t = DEFAULT_MAX_BUFFERED_BYTES)]
    pub max_buffered_bytes: usize,
    /// A file of API keys, one per line: then every endpoint but the health probes, the demo
    /// page and the OpenAPI document wants `Authorization: Bearer <key>` (401 otherwise).
    #[arg(long, env = "TRIGRASP_API_KEY_FILE")]
    pub api_key_file: Option<PathBuf>,
    /// With --api-key-file: leave `/metrics` open (for a scraper without the key).
    #[arg(long, env = "TRIGRASP_OPEN_METRICS", default_value_t = false)]
    pub open_metrics: bool,
    /// Browser origins allowed to call the API (CORS), comma-separated, e.g.
    /// `https://cell.example`; none by default.
    #[arg(long, env = "TRIGRASP_CORS_ORIGINS", value_delimiter = ',')]
    pub cors_origins: Vec<String>,
    /// Scales of a request that names none (`scales=`): `auto` (1,0.67) or comma-separated
    /// factors; docs/accuracy.md says why the default is what it is.
    #[arg(long, env = "TRIGRASP_SCALES", default_value = DEFAULT_SCALES)]
    pub scales: String,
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
    /// `max_batch` is out of range.
    #[error("max_batch must be from 1 to {MAX_BATCH_LIMIT}, not {0}")]
    MaxBatch(usize),
    /// `batch_wait` is too long.
    #[error("batch_wait must be at most {MAX_BATCH_WAIT_US} microseconds, not {0}")]
    BatchWait(u128),
    /// `--scales` is not `auto` or a list of factors.
    #[error("--scales: {0}")]
    Scales(String),
    /// The camera configuration file cannot be used.
    #[error("camera configuration {path}: {reason}")]
    Camera {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// The API key file cannot be used.
    #[error(transparent)]
    ApiKeys(#[from] KeyFileError),
    /// A CORS origin is not `scheme://host[:port]`.
    #[error("CORS origin {0:?} is not of the form scheme://host[:port]")]
    CorsOrigin(String),
    /// The memory bound on bodies is below one body.
    #[error("max_buffered_bytes ({buffered}) must be at least max_body_bytes ({body})")]
    BufferedBelowBody {
        /// --max-buffered-bytes.
        buffered: usize,
        /// --max-body-bytes.
        body: usize,
    },
}

/// Limits of the connection layer (SPEC section 4: a hostile network must not take the service
/// down).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConnectionLimits {
    /// Most open connections.
    pub max_connections: usize,
    /// Longest time to receive a request's headers.
    pub header_timeout: Duration,
    /// Longest idle time between requests on a keep-alive connection.
    pub keep_alive_timeout: Duration,
    /// Slowest average body upload, bytes per second (0: unchecked).
    pub min_body_rate: u64,
    /// Most request-body bytes held at once over all requests.
    pub max_buffered_bytes: usize,
}

impl Default for ConnectionLimits {
    fn default() -> Self {
        Self {
            max_connections: DEFAULT_MAX_CONNECTIONS,
            header_timeout: Duration::from_millis(DEFAULT_HEADER_TIMEOUT_MS),
            keep_alive_timeout: Duration::from_millis(DEFAULT_KEEP_ALIVE_TIMEOUT_MS),
            min_body_rate: DEFAULT_MIN_BODY_RATE,
            max_buffered_bytes: DEFAULT_MAX_BUFFERED_BYTES,
        }
    }
}

/// Who may call the service: API keys and browser origins.
#[derive(Clone, Debug, Default)]
pub struct AccessConfig {
    /// Accepted bearer tokens; none: no authentication.
    pub api_keys: Option<ApiKeys>,
    /// With keys: `/metrics` is open anyway.
    pub open_metrics: bool,
    /// Origins allowed by CORS.
    pub cors_origins: Vec<String>,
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
    /// Nice value added to the inference threads.
    pub worker_nice: i32,
    /// Queue capacity (requests waiting for a worker).
    pub queue: usize,
    /// Most requests a worker runs as one batch.
    pub max_batch: MaxBatch,
    /// Longest wait for more requests to fill a batch.
    pub batch_wait: Duration,
    /// Grasp requests being decoded, queued or served at once (after their upload).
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
    /// Connection limits.
    pub connections: ConnectionLimits,
    /// Authentication and CORS.
    pub access: AccessConfig,
    /// Scales of a request that names none.
    pub scales: Vec<f32>,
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
            worker_nice: DEFAULT_WORKER_NICE,
            queue: DEFAULT_QUEUE,
            max_batch: MaxBatch::Auto,
            batch_wait: Duration::from_micros(DEFAULT_BATCH_WAIT_US),
            max_in_flight: DEFAULT_MAX_IN_FLIGHT,
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            image_limits: ImageLimits::default(),
            request_timeout: Duration::from_millis(DEFAULT_REQUEST_TIMEOUT_MS),
            drain_delay: Duration::ZERO,
            shutdown_timeout: Duration::from_millis(DEFAULT_SHUTDOWN_TIMEOUT_MS),
            retry_after_s: DEFAULT_RETRY_AFTER_S,
            latency_window: DEFAULT_LATENCY_WINDOW,
            camera: None,
            connections: ConnectionLimits::default(),
            access: AccessConfig::default(),
            scales: vec![1.0],
        }
    }

    /// Checks the counts.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let counts = [
            ("workers", self.workers),
            ("queue", self.queue),
            ("max_in_flight", self.max_in_flight),
            ("latency_window", self.latency_window),
            ("max_connections", self.connections.max_connections),
        ];
        if let Some((name, _)) = counts.iter().find(|(_, v)| *v == 0) {
            return Err(ConfigError::Zero(name));
        }
        if let MaxBatch::Fixed(n) = self.max_batch {
            if !(1..=MAX_BATCH_LIMIT).contains(&n) {
                return Err(ConfigError::MaxBatch(n));
            }
        }
        if self.batch_wait > Duration::from_micros(MAX_BATCH_WAIT_US) {
            return Err(ConfigError::BatchWait(self.batch_wait.as_micros()));
        }
        if self.connections.max_buffered_bytes < self.max_body_bytes {
            return Err(ConfigError::BufferedBelowBody {
                buffered: self.connections.max_buffered_bytes,
                body: self.max_body_bytes,
            });
        }
        if let Some(bad) = self.access.cors_origins.iter().find(|o| !valid_origin(o)) {
            return Err(ConfigError::CorsOrigin(bad.clone()));
        }
        Ok(())
    }
}

/// Whether `origin` is `http(s)://host[:port]` with nothing after (the form browsers send).
fn valid_origin(origin: &str) -> bool {
    let rest = origin.strip_prefix("https://").or_else(|| origin.strip_prefix("http://"));
    rest.is_some_and(|r| {
        !r.is_empty()
            && r.bytes().all(|b| b.is_ascii_alphanumeric() || b"-.:[]".contains(&b))
            && axum::http::HeaderValue::from_str(origin).is_ok()
    })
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
            worker_nice: a.worker_nice,
            queue: a.queue,
            max_batch: a.max_batch,
            batch_wait: Duration::from_micros(a.batch_wait_us),
            max_in_flight: a.max_in_flight,
            max_body_bytes: a.max_body_bytes,
            image_limits: ImageLimits { max_pixels: a.max_pixels },
            request_timeout: Duration::from_millis(a.request_timeout_ms),
            drain_delay: Duration::from_millis(a.drain_delay_ms),
            shutdown_timeout: Duration::from_millis(a.shutdown_timeout_ms),
            retry_after_s: a.retry_after_s,
            latency_window: a.latency_window,
            camera: a.camera_config.as_deref().map(read_camera).transpose()?,
            connections: ConnectionLimits {
                max_connections: a.max_connections,
                header_timeout: Duration::from_millis(a.header_timeout_ms),
                keep_alive_timeout: Duration::from_millis(a.keep_alive_timeout_ms),
                min_body_rate: a.min_body_rate,
                max_buffered_bytes: a.max_buffered_bytes,
            },
            access: AccessConfig {
                api_keys: a.api_key_file.as_deref().map(ApiKeys::read).transpose()?,
                open_metrics: a.open_metrics,
                cors_origins: a.cors_origins.iter().map(|o| o.trim().to_string()).collect(),
            },
            scales: parse_scales(&a.scales).map_err(|e| ConfigError::Scales(e.to_string()))?,
        };
        config.validate()?;
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_batch_parses_strictly() {
        assert_eq!("auto".parse::<MaxBatch>(), Ok(MaxBatch::Auto));
        assert_eq!("1".parse::<MaxBatch>(), Ok(MaxBatch::Fixed(1)));
        assert_eq!("32".parse::<MaxBatch>(), Ok(MaxBatch::Fixed(32)));
        for bad in ["", "0", "33", "-1", "+4", " 4", "4.0", "Auto", "1e1", "0004", "99999999999"] {
            let err = bad.parse::<MaxBatch>().unwrap_err();
            assert!(err.contains("from 1 to 32"), "{bad:?}: {err}");
        }
    }

    #[test]
    fn batch_flags_parse_with_clear_errors() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            serve: ServeArgs,
        }
        let parse = |args: &[&str]| Cli::try_parse_from([&["serve"][..], args].concat());
        let cli = parse(&[]).unwrap();
        assert_eq!((cli.serve.max_batch, cli.serve.batch_wait_us), (MaxBatch::Auto, 0));
        let cli = parse(&["--max-batch", "8", "--batch-wait-us", "2000"]).unwrap();
        let config = ServerConfig::try_from(cli.serve).unwrap();
        assert_eq!(config.max_batch, MaxBatch::Fixed(8));
        assert_eq!(config.batch_wait, Duration::from_micros(2000));
        for (args, says) in [
            (&["--max-batch", "0"][..], "from 1 to 32"),
            (&["--max-batch", "64"], "from 1 to 32"),
            (&["--max-batch", "many"], "\"many\""),
            (&["--batch-wait-us", "100001"], "100001"),
            (&["--batch-wait-us", "-5"], "-5"),
        ] {
            let err = parse(args).err().unwrap_or_else(|| panic!("{args:?} must be refused"));
            let text = err.to_string();
            assert!(text.contains(says), "{args:?}: {text}");
        }
    }

    #[test]
    fn auto_batches_only_on_a_hardware_gpu() {
        use crate::backend::wgpu::AdapterSummary;
        let adapter = |is_software| AdapterSummary {
            name: "a".into(),
            api: "Vulkan".into(),
            device_type: if is_software { "Cpu" } else { "DiscreteGpu" }.into(),
            driver: String::new(),
            is_software,
        };
        assert_eq!(MaxBatch::Auto.resolve(None), 1);
        assert_eq!(MaxBatch::Auto.resolve(Some(&adapter(true))), 1);
        assert_eq!(MaxBatch::Auto.resolve(Some(&adapter(false))), AUTO_MAX_BATCH_GPU);
        assert_eq!(MaxBatch::Fixed(4).resolve(Some(&adapter(false))), 4);
    }

    #[test]
    fn batch_settings_are_checked() {
        let mut config = ServerConfig::new(
            "127.0.0.1:0".parse().unwrap(),
            PathBuf::from("w"),
            BackendChoice::Cpu,
        );
        assert!(config.validate().is_ok());
        config.max_batch = MaxBatch::Fixed(33);
        assert_eq!(config.validate(), Err(ConfigError::MaxBatch(33)));
        config.max_batch = MaxBatch::Fixed(0);
        assert_eq!(config.validate(), Err(ConfigError::MaxBatch(0)));
        config.max_batch = MaxBatch::Fixed(8);
        config.batch_wait = Duration::from_micros(MAX_BATCH_WAIT_US + 1);
        assert_eq!(config.validate(), Err(ConfigError::BatchWait(100_001)));
    }
}
