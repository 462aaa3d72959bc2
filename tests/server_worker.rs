//! The inference workers' failure paths over HTTP: a job whose detection panics, and one whose
//! detection fails (a `DetectError`), each answered 500 `internal` in the error JSON with what
//! went wrong, while the other jobs of its batch get their grasps (the batch rerun job by job
//! after its panic, `worker::run_batch`) and the worker goes on serving. The failures come from
//! a backend made for this test: the native CPU backend, wrapped so that its plans panic on a
//! black frame and fail on a white one. The service is the real one (its routes, layers and
//! connection layer, `server::conn::serve`) over a `WorkerPool` started on that backend.

mod server_common;

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use image::{Rgb, RgbImage};
use serde_json::Value;
use server_common::*;
use tokio::sync::oneshot;
use trigrasp::api::{DetectionJson, ModelJson};
use trigrasp::backend::wgpu::PlanTraffic;
use trigrasp::backend::{
    Backend, BackendChoice, BackendError, Engine, Features, GraspPoints, HeadEvaluation,
    LoadedModel, PreparedPlan,
};
use trigrasp::grasp::{DetectOptions, DetectRequest, Detector, ImageLimits};
use trigrasp::model::{MapOutputs, Model, Plan};
use trigrasp::ops::peaks::PeakSearch;
use trigrasp::server::worker::{PoolConfig, WorkerPool};
use trigrasp::server::{conn, routes, AppState};
use trigrasp::tensor::Tensor;

/// What the faulty plans were asked: the batch size of every run, in order.
type Runs = Arc<Mutex<Vec<usize>>>;

/// The native CPU backend, except that a run with a black frame among its items panics and
/// one with a white frame (and no black one) fails with a backend error.
struct Faulty {
    inner: Arc<dyn Backend>,
    runs: Runs,
}

struct FaultyModel {
    inner: Box<dyn LoadedModel>,
    runs: Runs,
}

struct FaultyPlan {
    inner: Box<dyn PreparedPlan>,
    runs: Runs,
}

/// The message of the injected panic.
const PANIC: &str = "injected panic: a black frame";
/// The message of the injected backend error.
const FAILURE: &str = "injected failure: a white frame";

impl Backend for Faulty {
    fn describe(&self) -> String {
        format!("faulty {}", self.inner.describe())
    }

    fn precision(&self) -> &'static str {
        self.inner.precision()
    }

    fn load(&self, model: Arc<Model>) -> Result<Box<dyn LoadedModel>, BackendError> {
        Ok(Box::new(FaultyModel { inner: self.inner.load(model)?, runs: self.runs.clone() }))
    }
}

impl LoadedModel for FaultyModel {
    fn prepare(&self, plan: Plan) -> Result<Box<dyn PreparedPlan>, BackendError> {
        Ok(Box::new(FaultyPlan { inner: self.inner.prepare(plan)?, runs: self.runs.clone() }))
    }
}

impl FaultyPlan {
    /// Records the run; panics or fails where an item is a black or white frame. A frame is
    /// flat in every channel after preprocessing; black normalises to about -2 (ImageNet mean
    /// and std), white to about +2, the workers' grey warm-up frame to about 0.
    fn check(&self, input: &Tensor) -> Result<(), BackendError> {
        let n = input.shape().n;
        self.runs.lock().unwrap().push(n);
        let flat_value = |item: usize| {
            let plane = input.plane(item, 0);
            let first = plane[0];
            plane.iter().all(|v| (v - first).abs() < 1e-3).then_some(first)
        };
        let values: Vec<Option<f32>> = (0..n).map(flat_value).collect();
        if values.iter().flatten().any(|&v| v < -1.5) {
            panic!("{PANIC}");
        }
        if values.iter().flatten().any(|&v| v > 1.5) {
            return Err(BackendError::Internal(FAILURE.into()));
        }
        Ok(())
    }
}

impl PreparedPlan for FaultyPlan {
    fn run(&mut self, input: &Tensor) -> Result<MapOutputs, BackendError> {
        self.check(input)?;
        self.inner.run(input)
    }

    fn confidence(
        &mut self,
        input: &Tensor,
        heads: HeadEvaluation,
    ) -> Result<Features<'_>, BackendError> {
        self.check(input)?;
        self.inner.confidence(input, heads)
    }

    fn grasp_points(
        &mut self,
        input: &Tensor,
        search: &PeakSearch,
        heads: HeadEvaluation,
    ) -> Result<GraspPoints, BackendError> {
        self.check(input)?;
        self.inner.grasp_points(input, search, heads)
    }

    fn read_back_bytes(&self) -> Option<u64> {
        self.inner.read_back_bytes()
    }

    fn traffic(&self) -> Option<PlanTraffic> {
        self.inner.traffic()
    }
}

/// The service over a worker pool on the faulty backend, on a loopback port.
struct FaultyServer {
    addr: SocketAddr,
    runs: Runs,
    state: AppState,
    stop: Option<oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl FaultyServer {
    /// One worker on the test model that runs up to `max_batch` jobs as one batch, waiting up
    /// to 10 s to fill it (so that requests sent together are one batch).
    fn start(max_batch: usize) -> Self {
        let mut config = test_config();
        config.request_timeout = Duration::from_secs(20);
        let model = Arc::new(Model::load(&config.weights).unwrap());
        let runs = Runs::default();
        let backend: Arc<dyn Backend> =
            Arc::new(Faulty { inner: BackendChoice::Cpu.open().unwrap(), runs: runs.clone() });
        let pool_config = PoolConfig {
            workers: 1,
            nice: 0,
            queue: 16,
            limits: config.image_limits,
            heads: config.heads,
            max_batch,
            batch_wait: Duration::from_secs(10),
        };
        let mut info = ModelJson::new(&model, "test".into(), backend.as_ref(), None, 1);
        info.max_batch = max_batch;
        let pool = WorkerPool::start(model, backend, pool_config).expect("the warm-up runs");
        runs.lock().unwrap().clear(); // the warm-up's
        let state = AppState::new(config);
        state.install(pool, info);
        let app = routes::with_layers(routes::routes(), state.clone());
        let (stop, stopped) = oneshot::channel::<()>();
        let (bound_tx, bound_rx) = std::sync::mpsc::channel();
        let serving = state.clone();
        let thread = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .unwrap();
            runtime.block_on(async move {
                let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
                bound_tx.send(listener.local_addr().unwrap()).unwrap();
                let _ = conn::serve(listener, app, serving, async {
                    let _ = stopped.await;
                })
                .await;
            });
        });
        let addr = bound_rx.recv_timeout(Duration::from_secs(30)).expect("bound");
        Self { addr, runs, state, stop: Some(stop), thread: Some(thread) }
    }

    /// The runs the worker made since the last call.
    fn take_runs(&self) -> Vec<usize> {
        std::mem::take(&mut *self.runs.lock().unwrap())
    }
}

impl Drop for FaultyServer {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        self.state.stop_workers();
    }
}

const QUERY: &str = "/v1/grasps?top_k=3&min_confidence=0";

fn flat(colour: u8) -> Vec<u8> {
    encode_png(&RgbImage::from_pixel(640, 480, Rgb([colour; 3])))
}

/// The grasps JSON the library's detector gives `png` alone on the native backend (the
/// faulty backend's inner one) with the options of [`QUERY`].
fn grasps_alone(pngs: &[&[u8]]) -> Vec<Value> {
    let model = Arc::new(Model::load(&test_weights()).unwrap());
    let backend = BackendChoice::Cpu.open().unwrap();
    let engine = Engine::new(model, backend).unwrap();
    let mut detector = Detector::new(engine, ImageLimits::default());
    let options = DetectOptions { top_k: 3, min_confidence: 0.0, ..DetectOptions::default() };
    pngs.iter()
        .map(|png| {
            let request = DetectRequest::encoded(png).with_options(options.clone());
            let detection = detector.run(&request).unwrap();
            assert!(!detection.grasps.is_empty());
            // Through text, as the service sends it (f32 written as f32).
            let text = serde_json::to_vec(&DetectionJson::new(&detection, "", "")).unwrap();
            serde_json::from_slice::<Value>(&text).unwrap()["grasps"].clone()
        })
        .collect()
}

/// Checks an answer is 500 `internal` in the error JSON and its message says `says`.
fn assert_internal(answer: &Answer, says: &[&str], what: &str) {
    assert_eq!(answer.status, 500, "{what}: {}", answer.text());
    assert_eq!(answer.header("content-type"), Some("application/json"), "{what}");
    assert_eq!(answer.error_code(), "internal", "{what}: {}", answer.text());
    let message = answer.json()["error"]["message"].as_str().unwrap().to_string();
    for part in says {
        assert!(message.contains(part), "{what}: {message:?} should say {part:?}");
    }
}

/// A panicking job and a failing job in one batch with two good ones: the batch panics, the
/// worker reruns its jobs one by one; the good ones get exactly their grasps alone, the others
/// 500 `internal` with what went wrong; the worker then serves the next request.
#[test]
fn a_batch_that_panics_is_rerun_job_by_job_and_only_its_bad_jobs_get_500() {
    let server = FaultyServer::start(4);
    let frames = cornell_frames();
    let good: Vec<Vec<u8>> = frames[..2].iter().map(|p| std::fs::read(p).unwrap()).collect();
    let expected = grasps_alone(&[&good[0], &good[1]]);
    let answers = post_all_at_once(
        server.addr,
        QUERY,
        vec![good[0].clone(), flat(0), flat(255), good[1].clone()],
    );
    for (i, answer) in [(0, &answers[0]), (1, &answers[3])] {
        assert_eq!(answer.status, 200, "good frame {i} beside a panic: {}", answer.text());
        let json = answer.json();
        assert_eq!(json["grasps"], expected[i], "good frame {i}: its grasps alone");
        assert_eq!(json["batch_size"], 1, "good frame {i} was rerun alone");
    }
    assert_internal(&answers[1], &["inference worker failed", PANIC], "the black frame");
    assert_internal(&answers[2], &["model failure", FAILURE], "the white frame");
    // One batch of four, which panicked; then each job alone.
    assert_eq!(server.take_runs(), [4, 1, 1, 1, 1], "a batch of 4, then its jobs one by one");

    // A failing job (no panic) in a batch: the detector reruns the batch's jobs one by one,
    // the failing one gets its 500, the others their grasps.
    let answers = post_all_at_once(
        server.addr,
        QUERY,
        vec![good[1].clone(), good[0].clone(), flat(255), good[1].clone()],
    );
    assert_eq!(server.take_runs(), [4, 1, 1, 1, 1], "a batch of 4 that failed, then one by one");
    for (i, frame) in [(0, 1), (1, 0), (3, 1)] {
        assert_eq!(answers[i].status, 200, "frame {i} beside a failure: {}", answers[i].text());
        assert_eq!(answers[i].json()["grasps"], expected[frame], "frame {i} beside a failure");
    }
    assert_internal(&answers[2], &["model failure", FAILURE], "the white frame in a batch");

    // The worker lives on: the next batch (four good frames, so that it runs at once) is
    // answered, each with its grasps alone.
    let again = post_all_at_once(server.addr, QUERY, (0..4).map(|i| good[i % 2].clone()).collect());
    assert_eq!(server.take_runs(), [4], "one batch of four, no panic");
    for (i, answer) in again.iter().enumerate() {
        assert_eq!(answer.status, 200, "after the panic, frame {i}: {}", answer.text());
        assert_eq!(answer.json()["grasps"], expected[i % 2], "after the panic, frame {i}");
        assert_eq!(answer.json()["batch_size"], 4);
    }
}

/// Without batching: a job whose detection panics gets 500 `internal` naming the panic (the
/// worker's `catch_unwind` per job), one whose detection fails (a `DetectError` of the backend)
/// 500 `internal` naming the failure, and the same worker then answers a good frame with its
/// grasps.
#[test]
fn a_job_that_panics_or_fails_alone_gets_500_internal_and_the_worker_serves_the_next() {
    let server = FaultyServer::start(1);
    let good = std::fs::read(&cornell_frames()[0]).unwrap();
    let expected = grasps_alone(&[&good]);

    let answer = post_png(server.addr, QUERY, &flat(0));
    assert_internal(&answer, &["inference worker failed", PANIC], "the black frame");
    let answer = post_png(server.addr, QUERY, &flat(255));
    assert_internal(&answer, &["model failure", FAILURE], "the white frame");
    for round in 0..2 {
        let answer = post_png(server.addr, QUERY, &good);
        assert_eq!(answer.status, 200, "round {round} after the panic: {}", answer.text());
        assert_eq!(answer.json()["grasps"], expected[0], "round {round}");
    }
    assert_eq!(server.take_runs(), [1, 1, 1, 1]);
    // The overlay path answers the same way.
    let answer = post_png(server.addr, "/v1/grasps/overlay?min_confidence=0", &flat(0));
    assert_internal(&answer, &["inference worker failed", PANIC], "the black frame's overlay");
    let answer = post_png(server.addr, "/v1/grasps/overlay?min_confidence=0", &good);
    assert_eq!(answer.status, 200, "{}", answer.text());
    assert_eq!(answer.header("content-type"), Some("image/png"));
}
