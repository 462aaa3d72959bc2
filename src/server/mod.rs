//! The HTTP service, `trigrasp serve` (SPEC section 4): grasps as JSON or drawn on the image,
//! health and readiness, model metadata, Prometheus metrics, a recent-latency summary, a demo
//! page and the OpenAPI document.
//!
//! Life of a server: [`Server::bind`] takes the port; [`Server::run`] loads the weights and
//! warms the workers in the background (liveness answers at once, readiness once they are up),
//! serves until its shutdown future resolves, then turns readiness false, waits the drain
//! delay, stops accepting, lets in-flight requests finish (at most the shutdown timeout) and
//! stops the workers. Modules: `config` (flags, env), `state` (shared state, lifecycle),
//! `worker` (engines on threads behind a bounded queue), `input` (query and body), `handlers`,
//! `routes` + `middleware` (layers), `error` (statuses and codes; the workers' errors map into
//! it, never the other way), `panic` (panic payload messages), `metrics`, `latency`, `stages`,
//! `page`, `openapi`, `logging`, `kserve` (the KServe v2 / Open Inference Protocol over HTTP
//! under `/v2` and over gRPC on `grpc_addr`, on the same workers); `probe` is the client side
//! of `/health/*` for container health checks (`trigrasp probe`). Every JSON body is a type of
//! [`crate::api`].

pub mod auth;
mod config;
pub mod conn;
pub mod error;
pub mod handlers;
pub mod input;
pub mod keys;
pub mod kserve;
pub mod latency;
mod logging;
pub mod metrics;
pub mod middleware;
pub mod openapi;
pub mod page;
pub mod panic;
pub mod probe;
pub mod request_log;
pub mod routes;
pub mod stages;
pub mod state;
pub mod worker;

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Instant;

use axum::Router;
use thiserror::Error;
use tokio::net::TcpListener;
use tokio::sync::Notify;

pub use config::{
    AccessConfig, ConfigError, ConnectionLimits, LogFormat, MaxBatch, ServeArgs, ServerConfig,
    AUTO_MAX_BATCH_GPU, MAX_BATCH_LIMIT, MAX_BATCH_WAIT_US,
};
pub use state::{AppState, Phase};
use worker::{PoolConfig, WorkerPool};

use crate::api::ModelJson;
use crate::backend::{AutoOptions, OpenedBackend};
use crate::model::Model;

/// Why the server could not run.
#[derive(Debug, Error)]
pub enum ServerError {
    /// A configuration value is out of range.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The address could not be bound.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// The weights could not be loaded or the workers not started.
    #[error("cannot start the model: {0}")]
    Load(String),
    /// Serving failed.
    #[error("serving failed: {0}")]
    Serve(#[from] std::io::Error),
}

/// A bound server, not yet serving.
pub struct Server {
    listener: TcpListener,
    /// The KServe v2 gRPC listener, when `grpc_addr` is set.
    grpc: Option<TcpListener>,
    state: AppState,
    app: Router,
}

/// Loads the weights, opens the backend and starts the warmed-up workers (blocking).
fn load_model(config: &ServerConfig) -> Result<(WorkerPool, ModelJson), ServerError> {
    let start = Instant::now();
    // Before anything starts rayon's pool or the team: their threads are the workers' helpers.
    worker::lower_pool_priorities(config.worker_nice);
    let load = |e: &dyn std::fmt::Display| ServerError::Load(e.to_string());
    let model = Arc::new(
        Model::load(&config.weights)
            .map_err(|e| load(&format!("{}: {e}", config.weights.display())))?,
    );
    let auto_options = AutoOptions { heads: config.heads, ..Default::default() };
    let OpenedBackend { backend, auto } =
        config.backend.open_for(&model, config.precision, &auto_options).map_err(|e| load(&e))?;
    if let Some(auto) = &auto {
        tracing::info!(chosen = auto.chosen, reason = %auto.reason, "backend auto");
    }
    tracing::info!(model_id = %model.model_id, backend = %backend.describe(), "weights loaded");
    let max_batch = config.max_batch.resolve(backend.adapter().as_ref());
    let mut info = ModelJson::new(
        &model,
        config.weights.display().to_string(),
        backend.as_ref(),
        auto.as_ref(),
        config.workers,
    );
    info.max_batch = max_batch;
    info.batch_wait_us = config.batch_wait.as_micros() as u64;
    let pool_config = PoolConfig {
        workers: config.workers,
        nice: config.worker_nice,
        queue: config.queue,
        limits: config.image_limits,
        heads: config.heads,
        max_batch,
        batch_wait: config.batch_wait,
    };
    let pool = WorkerPool::start(model, backend, pool_config).map_err(|e| load(&e))?;
    tracing::info!(
        workers = config.workers,
        max_batch,
        batch_wait_us = info.batch_wait_us,
        ms = start.elapsed().as_millis() as u64,
        "ready"
    );
    Ok((pool, info))
}

impl Server {
    /// Binds `config.addr` (port 0: a free port) with the service's routes.
    pub async fn bind(config: ServerConfig) -> Result<Self, ServerError> {
        Self::bind_with(config, Router::new()).await
    }

    /// Binds with `extra` routes merged in, served behind the same layers (an embedding
    /// program's own endpoints).
    pub async fn bind_with(
        config: ServerConfig,
        extra: Router<AppState>,
    ) -> Result<Self, ServerError> {
        config.validate()?;
        let addr = config.addr;
        let listener =
            TcpListener::bind(addr).await.map_err(|source| ServerError::Bind { addr, source })?;
        let grpc = match config.grpc_addr {
            Some(addr) => Some(
                TcpListener::bind(addr)
                    .await
                    .map_err(|source| ServerError::Bind { addr, source })?,
            ),
            None => None,
        };
        let state = AppState::new(config);
        let app = routes::with_layers(routes::routes().merge(extra), state.clone());
        Ok(Self { listener, grpc, state, app })
    }

    /// The bound address.
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// The bound address of the gRPC service, when it has one.
    pub fn grpc_addr(&self) -> Option<SocketAddr> {
        self.grpc.as_ref().and_then(|l| l.local_addr().ok())
    }

    /// The shared state (phase, metrics).
    pub fn state(&self) -> AppState {
        self.state.clone()
    }

    /// Loads the model in the background and serves until `shutdown` resolves (or the model
    /// fails to load), then drains; see the module doc.
    pub async fn run(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), ServerError> {
        let state = self.state;
        let loader = state.clone();
        tokio::task::spawn_blocking(move || match load_model(loader.config()) {
            Ok((pool, info)) => loader.install(pool, info),
            Err(e) => {
                tracing::error!(error = %e, "model failed to load");
                loader.set_phase(Phase::Failed(e.to_string()));
            }
        });
        // gRPC stops by itself when the service drains or fails (kserve::grpc::serve).
        let grpc =
            self.grpc.map(|listener| tokio::spawn(kserve::grpc::serve(listener, state.clone())));
        let stopping = Arc::new(Notify::new());
        let graceful = {
            let (state, stopping) = (state.clone(), stopping.clone());
            let mut phase = state.watch_phase();
            async move {
                tokio::select! {
                    () = shutdown => {
                        tracing::info!("shutdown signal: readiness off, draining");
                        state.set_phase(Phase::Draining);
                        tokio::time::sleep(state.config().drain_delay).await;
                    }
                    () = async {
                        loop {
                            if matches!(*phase.borrow_and_update(), Phase::Failed(_)) || phase.changed().await.is_err() {
                                break;
                            }
                        }
                    } => {}
                }
                stopping.notify_one();
            }
        };
        let summaries = {
            let log = state.request_log().clone();
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(request_log::SUMMARY_INTERVAL);
                loop {
                    tick.tick().await;
                    log.summarise();
                }
            })
        };
        let serve = conn::serve(self.listener, self.app, state.clone(), graceful);
        let limit = state.config().shutdown_timeout;
        let served = tokio::select! {
            r = serve => r,
            () = async { stopping.notified().await; tokio::time::sleep(limit).await } => {
                tracing::warn!(timeout_ms = limit.as_millis() as u64, "in-flight requests did not finish in time");
                Ok(())
            }
        };
        if let Some(grpc) = grpc {
            match tokio::time::timeout(limit, grpc).await {
                Ok(Ok(Err(e))) => tracing::error!(error = %e, "the gRPC service failed"),
                Ok(_) => {}
                Err(_) => tracing::warn!("gRPC calls in progress did not finish in time"),
            }
        }
        summaries.abort();
        state.request_log().summarise();
        let workers = state.clone();
        let _ = tokio::task::spawn_blocking(move || workers.stop_workers()).await;
        tracing::info!("stopped");
        served?;
        match state.phase() {
            Phase::Failed(reason) => Err(ServerError::Load(reason)),
            _ => Ok(()),
        }
    }
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {}
        () = term => {}
    }
}

/// Runs the service until SIGTERM or Ctrl-C.
pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    logging::init(args.log_format, &args.log);
    let config = ServerConfig::try_from(args)?;
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let result = runtime.block_on(async {
        let server = Server::bind(config).await?;
        tracing::info!(addr = %server.local_addr()?, "listening");
        if let Some(addr) = server.grpc_addr() {
            tracing::info!(addr = %addr, "gRPC (KServe v2) listening");
        }
        server.run(shutdown_signal()).await
    });
    runtime.shutdown_timeout(std::time::Duration::from_secs(1));
    Ok(result?)
}
