//! What every handler shares: the configuration, the lifecycle phase (loading, ready, failed,
//! draining), the worker pool once the model is up, what is known of the model (kept as the
//! answer of `GET /v1/model`, made once), the metrics and the latency window.

use std::sync::{Arc, OnceLock};

use tokio::sync::{watch, OwnedSemaphorePermit, Semaphore};

use super::config::ServerConfig;
use super::conn::body::BodyRules;
use super::error::ApiError;
use super::latency::LatencyWindow;
use super::metrics::{Gauges, Metrics};
use super::request_log::RequestLog;
use super::worker::WorkerPool;
use crate::api::ModelJson;

/// Where the service is in its life.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Loading the weights and warming up the workers.
    Loading,
    /// Serving.
    Ready,
    /// The model could not be loaded; the process is stopping.
    Failed(String),
    /// A shutdown signal came: readiness is false, in-flight requests finish.
    Draining,
}

impl Phase {
    /// The word `/health/ready` answers with.
    pub fn name(&self) -> &'static str {
        match self {
            Phase::Loading => "loading",
            Phase::Ready => "ready",
            Phase::Failed(_) => "failed",
            Phase::Draining => "draining",
        }
    }
}

struct Inner {
    config: ServerConfig,
    metrics: Metrics,
    latency: LatencyWindow,
    phase: watch::Sender<Phase>,
    pool: OnceLock<WorkerPool>,
    model: OnceLock<ModelJson>,
    admission: Arc<Semaphore>,
    body_budget: Arc<Semaphore>,
    request_log: RequestLog,
}

/// The shared state; cheap to clone.
#[derive(Clone)]
pub struct AppState(Arc<Inner>);

impl AppState {
    /// A state in [`Phase::Loading`].
    pub fn new(config: ServerConfig) -> Self {
        let latency = LatencyWindow::new(config.latency_window);
        let admission = Arc::new(Semaphore::new(config.max_in_flight));
        let body_budget = BodyRules::budget_for(config.connections.max_buffered_bytes);
        Self(Arc::new(Inner {
            config,
            metrics: Metrics::default(),
            latency,
            phase: watch::Sender::new(Phase::Loading),
            pool: OnceLock::new(),
            model: OnceLock::new(),
            admission,
            body_budget,
            request_log: RequestLog::default(),
        }))
    }

    /// The configuration.
    pub fn config(&self) -> &ServerConfig {
        &self.0.config
    }

    /// The metrics.
    pub fn metrics(&self) -> &Metrics {
        &self.0.metrics
    }

    /// The latency window.
    pub fn latency(&self) -> &LatencyWindow {
        &self.0.latency
    }

    /// The phase now.
    pub fn phase(&self) -> Phase {
        self.0.phase.borrow().clone()
    }

    /// A receiver that sees every phase change.
    pub fn watch_phase(&self) -> watch::Receiver<Phase> {
        self.0.phase.subscribe()
    }

    /// Moves to `phase` (a failed or draining service never becomes ready again).
    pub fn set_phase(&self, phase: Phase) {
        self.0.phase.send_if_modified(|now| {
            let allowed = match (&*now, &phase) {
                (Phase::Failed(_), _) => false,
                (Phase::Draining, Phase::Ready | Phase::Loading) => false,
                _ => *now != phase,
            };
            if allowed {
                *now = phase;
            }
            allowed
        });
    }

    /// Installs the started workers and what is known of their model; the phase becomes Ready
    /// (unless a shutdown came meanwhile).
    pub fn install(&self, pool: WorkerPool, model: ModelJson) {
        let _ = self.0.model.set(model);
        let _ = self.0.pool.set(pool);
        self.set_phase(Phase::Ready);
    }

    /// The workers, or why there are none yet.
    pub fn pool(&self) -> Result<&WorkerPool, ApiError> {
        let retry_after_s = self.config().retry_after_s;
        self.0.pool.get().ok_or_else(|| ApiError::NotReady {
            reason: match self.phase() {
                Phase::Failed(reason) => format!("the model failed to load: {reason}"),
                _ => "the model is still loading".into(),
            },
            retry_after_s,
        })
    }

    /// Admits one grasp request while fewer than `max_in_flight` are in progress (the permit
    /// is given back on drop), else refuses it at once.
    pub fn admit(&self) -> Result<OwnedSemaphorePermit, ApiError> {
        self.0.admission.clone().try_acquire_owned().map_err(|_| ApiError::Overloaded {
            reason: format!("{} requests are in progress", self.config().max_in_flight),
            retry_after_s: self.config().retry_after_s,
        })
    }

    /// Grasp requests admitted and not finished (each holds a permit of [`AppState::admit`]).
    pub fn in_progress(&self) -> usize {
        self.config().max_in_flight.saturating_sub(self.0.admission.available_permits())
    }

    /// The model, once loaded.
    pub fn model(&self) -> Option<&ModelJson> {
        self.0.model.get()
    }

    /// The gauges of `/metrics`.
    pub fn gauges(&self) -> Gauges {
        let pool = self.0.pool.get();
        Gauges {
            queue_depth: pool.map_or(0, WorkerPool::depth),
            queue_capacity: self.config().queue,
            workers: pool.map_or(0, WorkerPool::workers),
            ready: self.phase() == Phase::Ready,
            model: self.model().map(|m| (m.model_id.clone(), m.backend.clone())),
            buffered_bytes: self.buffered_bytes(),
            buffered_capacity: self.config().connections.max_buffered_bytes,
        }
    }

    /// The permits of the bound on buffered request bodies (KiB each).
    pub fn body_budget(&self) -> &Arc<Semaphore> {
        &self.0.body_budget
    }

    /// Request-body bytes held now, by the permits taken.
    pub fn buffered_bytes(&self) -> usize {
        let total = BodyRules::permits_for(self.config().connections.max_buffered_bytes);
        total.saturating_sub(self.0.body_budget.available_permits()) * 1024
    }

    /// The rate limiter of request log lines.
    pub fn request_log(&self) -> &RequestLog {
        &self.0.request_log
    }

    /// Closes the queue and waits for the workers (blocking).
    pub fn stop_workers(&self) {
        if let Some(pool) = self.0.pool.get() {
            pool.close();
            pool.join();
        }
    }
}
