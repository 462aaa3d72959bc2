//! The inference workers: threads that each own one [`Detector`] (engines are not shared
//! between threads), fed by one bounded queue. The async handlers never run the model: they
//! [`WorkerPool::submit`] a job and await its answer; a full queue is refused at once
//! ([`SubmitError::Full`]), never waited on.
//!
//! Dynamic batching: a worker that takes a job without depth gathers more such jobs from the
//! queue (the ones waiting, and those arriving within `batch_wait`) up to `max_batch`, and runs
//! them through the network as one batch ([`Detector::run_batch`]: every job's grasps the same
//! as alone); each job is decoded, preprocessed, answered and timed as its own. Depth jobs run
//! alone (one taken while gathering runs after the batch). Every job taken off the queue is
//! answered: a job that fails in its own part gets its own error, one that fails in its drawing
//! or panics there too; a panic in the batched detection (decoding, preprocessing or the network)
//! is retried job by job. A gathering worker holds the queue while it waits, so with several
//! workers the others take jobs again once its batch is full or its wait is over.

use std::io::Cursor;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use axum::body::Bytes;
use image::{ImageFormat, Rgb, RgbImage};
use thiserror::Error;
use tokio::sync::oneshot;

use super::panic::panic_message;
use crate::backend::native::runtime::team;
use crate::backend::{Backend, BackendError, Engine, HeadEvaluation};
use crate::grasp::spatial::{CameraSetup, DepthImage, SpatialError};
use crate::grasp::{
    draw_checked, DepthInput, DetectError, DetectImage, DetectOptions, DetectRequest, Detection,
    Detector, ImageLimits, OverlayStyle,
};
use crate::model::Model;

/// What a job answers with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Output {
    /// The grasps only.
    Grasps,
    /// The grasps and a PNG of the image with them drawn.
    Overlay,
}

/// The image of a job.
#[derive(Debug)]
pub enum JobImage {
    /// PNG or JPEG bytes, decoded by the worker (under the pool's image limits).
    Encoded(Bytes),
    /// Pixels already decoded (the caller checked them against the image limits).
    Pixels(RgbImage),
}

/// One request for the model.
#[derive(Debug)]
pub struct Job {
    /// The image.
    pub image: JobImage,
    /// Detection options (already validated by the handler).
    pub options: DetectOptions,
    /// What to make.
    pub output: Output,
    /// Depth and the camera, for grasps in metres.
    pub depth: Option<DepthJob>,
}

/// The depth part of a job: the depth file (16-bit PNG or TIFF), the camera it was taken with, and whether the
/// grasps that fail a gripper check are dropped.
#[derive(Debug)]
pub struct DepthJob {
    /// A 16-bit PNG or TIFF (units of `setup.depth_scale`) or a float TIFF (metres); with
    /// `raw_size`, little-endian f32 metres.
    pub bytes: Bytes,
    /// Width and height of a raw f32 depth (`depth_size`), else `None` (a PNG or TIFF).
    pub raw_size: Option<(u32, u32)>,
    /// Intrinsics, pose, gripper (checked by the handler).
    pub setup: CameraSetup,
    /// Drop the grasps that fail a check.
    pub reject_infeasible: bool,
    /// Choose the region of interest from the depth (`roi=auto-depth`).
    pub roi_from_depth: bool,
}

/// A finished job.
#[derive(Debug)]
pub struct JobResult {
    /// The grasps and the detector's stage times.
    pub detection: Detection,
    /// The overlay PNG, for [`Output::Overlay`].
    pub overlay_png: Option<Vec<u8>>,
    /// Milliseconds the job waited in the queue.
    pub queue_ms: f64,
    /// Milliseconds spent drawing and encoding the overlay.
    pub overlay_ms: f64,
}

/// Why a job failed.
#[derive(Debug, Error)]
pub enum JobError {
    /// The detector refused or failed.
    #[error(transparent)]
    Detect(DetectError),
    /// The depth or camera could not be used.
    #[error(transparent)]
    Spatial(#[from] SpatialError),
    /// The overlay could not be encoded.
    #[error("encoding the overlay PNG failed: {0}")]
    Encode(String),
    /// The worker panicked on this job (it survives and goes on with the next).
    #[error("the inference worker failed on this request: {0}")]
    Panicked(String),
}

impl From<DetectError> for JobError {
    /// The detector's error, its depth and camera errors (from lifting the grasps) as
    /// [`JobError::Spatial`], like the depth's own.
    fn from(e: DetectError) -> Self {
        match e {
            DetectError::Spatial(e) => Self::Spatial(e),
            e => Self::Detect(e),
        }
    }
}

/// Why a job was not queued.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum SubmitError {
    /// The queue is full.
    #[error("the queue is full")]
    Full,
    /// The pool is shutting down.
    #[error("the workers have stopped")]
    Closed,
}

/// Why the pool could not start.
#[derive(Debug, Error)]
pub enum StartError {
    /// A worker's engine could not be made or its warm-up inference failed.
    #[error("worker {worker}: {source}")]
    Engine {
        /// Which worker.
        worker: usize,
        /// Why.
        source: BackendError,
    },
    /// The warm-up detection failed.
    #[error("worker {worker}: warm-up failed: {message}")]
    WarmUp {
        /// Which worker.
        worker: usize,
        /// Why.
        message: String,
    },
    /// A worker thread could not be started.
    #[error("cannot start a worker thread: {0}")]
    Thread(String),
}

/// Sizes of the pool.
#[derive(Clone, Copy, Debug)]
pub struct PoolConfig {
    /// Worker threads, each with its own engine.
    pub workers: usize,
    /// Nice value added to the compute threads (workers and the global rayon pool), so that
    /// the async threads answering probes and refusals run first; 0 leaves them alone.
    pub nice: i32,
    /// Jobs that may wait.
    pub queue: usize,
    /// Limits on decoded images.
    pub limits: ImageLimits,
    /// How each engine evaluates the angle and width heads.
    pub heads: HeadEvaluation,
    /// Most jobs run as one batch (1: no batching).
    pub max_batch: usize,
    /// Longest wait for more jobs to fill a batch after taking one.
    pub batch_wait: Duration,
}

type Reply = oneshot::Sender<Result<JobResult, JobError>>;

/// Raises the calling thread's nice value by `nice` (Linux: nice is per thread, and threads it
/// starts inherit it). Lowering priority needs no privilege; a failure is ignored.
pub fn lower_thread_priority(nice: i32) {
    if nice <= 0 {
        return;
    }
    #[cfg(target_os = "linux")]
    // SAFETY: setpriority reads only its integer arguments; `who` 0 is the calling thread.
    unsafe {
        let current = libc::getpriority(libc::PRIO_PROCESS, 0);
        libc::setpriority(libc::PRIO_PROCESS, 0, (current + nice).min(19));
    }
}

/// Builds rayon's global pool and the native kernels' team ([`team::Team::global`]) with their
/// threads at the workers' lower priority (once per process; a pool or team that exists already
/// is left as it is).
pub fn lower_pool_priorities(nice: i32) {
    if nice > 0 {
        let _ = rayon::ThreadPoolBuilder::new()
            .start_handler(move |_| lower_thread_priority(nice))
            .build_global();
        // The team's helpers inherit the priority of the thread that starts them.
        let started = std::thread::spawn(move || {
            lower_thread_priority(nice);
            team::Team::global().is_some()
        });
        let _ = started.join();
    }
}

struct Envelope {
    job: Job,
    enqueued: Instant,
    reply: Reply,
}

/// Worker threads and their queue.
pub struct WorkerPool {
    sender: Mutex<Option<SyncSender<Envelope>>>,
    depth: Arc<AtomicUsize>,
    workers: usize,
    threads: Mutex<Vec<JoinHandle<()>>>,
}

fn ms_since(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

/// The depth of a job, decoded: a 16-bit PNG or TIFF, a float TIFF, or raw f32 metres.
fn job_depth(depth: &DepthJob) -> Result<DepthImage, SpatialError> {
    match depth.raw_size {
        Some((w, h)) => DepthImage::from_f32_le(&depth.bytes, w, h),
        None => DepthImage::from_file_bytes(&depth.bytes, depth.setup.depth_scale),
    }
}

/// The detector's request for `job` (with `depth`, its decoded depth): the image, its options,
/// the depth and camera; the decoded image kept where the job draws on it.
fn request<'j>(job: &'j Job, depth: Option<&'j DepthImage>) -> DetectRequest<'j> {
    let image = match &job.image {
        JobImage::Encoded(bytes) => DetectImage::Encoded(bytes),
        JobImage::Pixels(image) => DetectImage::Decoded(image),
    };
    let depth = job.depth.as_ref().zip(depth).map(|(d, depth)| DepthInput {
        depth,
        camera: &d.setup,
        roi_from_depth: d.roi_from_depth,
        reject_infeasible: d.reject_infeasible,
    });
    let keep_image = job.output == Output::Overlay && matches!(job.image, JobImage::Encoded(_));
    DetectRequest { image, options: job.options.clone(), depth, keep_image }
}

/// Runs one job on `detector`.
fn process(
    detector: &mut Detector,
    job: &Job,
) -> Result<(Detection, Option<Vec<u8>>, f64), JobError> {
    let depth = job.depth.as_ref().map(job_depth).transpose()?;
    let detection = detector.run(&request(job, depth.as_ref()))?;
    finish(job, detection)
}

/// The end of a job after its detection: the overlay, when asked for (on the image the detection
/// decoded and kept, or the job's pixels); the milliseconds it took.
fn finish(
    job: &Job,
    mut detection: Detection,
) -> Result<(Detection, Option<Vec<u8>>, f64), JobError> {
    let start = Instant::now();
    let overlay = match job.output {
        Output::Grasps => None,
        Output::Overlay => {
            let mut image = match (detection.image.take(), &job.image) {
                (Some(image), _) => image,
                (None, JobImage::Pixels(image)) => image.clone(),
                (None, JobImage::Encoded(_)) => {
                    return Err(JobError::Encode("the decoded image was not kept".into()))
                }
            };
            let checks = detection.feasibility();
            draw_checked(
                &mut image,
                &detection.grasps,
                checks.as_deref(),
                &OverlayStyle::default(),
            );
            let mut png = Vec::new();
            image
                .write_to(&mut Cursor::new(&mut png), ImageFormat::Png)
                .map_err(|e| JobError::Encode(e.to_string()))?;
            Some(png)
        }
    };
    Ok((detection, overlay, ms_since(start)))
}

/// Whether `job` may run in a batch with others (depth jobs run alone).
fn batchable(job: &Job) -> bool {
    job.depth.is_none()
}

/// A result for a job, or the job error of a panic.
fn caught<T>(
    index: usize,
    outcome: std::thread::Result<Result<T, JobError>>,
) -> Result<T, JobError> {
    outcome.unwrap_or_else(|p| {
        let message = panic_message(p.as_ref());
        tracing::error!(worker = index, %message, "worker panicked on a job");
        Err(JobError::Panicked(message))
    })
}

/// Answers `envelope` with `result`, timed as having waited `queue_ms`.
fn answer(
    envelope: Envelope,
    queue_ms: f64,
    result: Result<(Detection, Option<Vec<u8>>, f64), JobError>,
) {
    let result = result.map(|(detection, overlay_png, overlay_ms)| JobResult {
        detection,
        overlay_png,
        queue_ms,
        overlay_ms,
    });
    let _ = envelope.reply.send(result);
}

/// Runs one job alone and answers it.
fn run_one(index: usize, detector: &mut Detector, envelope: Envelope) {
    let queue_ms = ms_since(envelope.enqueued);
    let outcome = catch_unwind(AssertUnwindSafe(|| process(detector, &envelope.job)));
    answer(envelope, queue_ms, caught(index, outcome));
}

/// Runs `batch` (batchable jobs) through the network as one batch and answers each job.
fn run_batch(index: usize, detector: &mut Detector, batch: Vec<Envelope>) {
    if batch.len() == 1 {
        for envelope in batch {
            run_one(index, detector, envelope);
        }
        return;
    }
    let queue_ms: Vec<f64> = batch.iter().map(|e| ms_since(e.enqueued)).collect();
    // Batched jobs have no depth.
    let requests: Vec<DetectRequest> = batch.iter().map(|e| request(&e.job, None)).collect();
    let detections: Vec<Result<Detection, JobError>> =
        match catch_unwind(AssertUnwindSafe(|| detector.run_batch(&requests))) {
            Ok(detections) if detections.len() == requests.len() => {
                detections.into_iter().map(|d| d.map_err(JobError::from)).collect()
            }
            outcome => {
                if let Err(p) = outcome {
                    let message = panic_message(p.as_ref());
                    tracing::error!(
                        worker = index,
                        %message,
                        "worker panicked on a batch; running its jobs one by one"
                    );
                }
                let alone = |request: &DetectRequest| {
                    let outcome = catch_unwind(AssertUnwindSafe(|| {
                        detector.run(request).map_err(JobError::from)
                    }));
                    caught(index, outcome)
                };
                requests.iter().map(alone).collect()
            }
        };
    drop(requests);
    for ((envelope, queue_ms), detection) in batch.into_iter().zip(queue_ms).zip(detections) {
        let job = &envelope.job;
        let outcome = catch_unwind(AssertUnwindSafe(|| finish(job, detection?)));
        let result = caught(index, outcome);
        answer(envelope, queue_ms, result);
    }
}

/// Takes the next job for a batch: one already waiting, or, while `deadline` is ahead, one that
/// arrives before it; `None` when there is none (or the queue closed).
fn next_for_batch(queue: &Mutex<Receiver<Envelope>>, deadline: Instant) -> Option<Envelope> {
    let queue = queue.lock().unwrap_or_else(|e| e.into_inner());
    let left = deadline.saturating_duration_since(Instant::now());
    // Empty, timed out or closed alike: the batch is complete.
    if left.is_zero() {
        queue.try_recv().ok()
    } else {
        queue.recv_timeout(left).ok()
    }
}

/// A worker's life: make the engine, warm up, report, then serve jobs until the queue closes.
fn work(
    index: usize,
    model: Arc<Model>,
    backend: Arc<dyn Backend>,
    config: PoolConfig,
    queue: Arc<Mutex<Receiver<Envelope>>>,
    depth: Arc<AtomicUsize>,
    started: mpsc::Sender<Result<(), StartError>>,
) {
    lower_thread_priority(config.nice);
    let warm = || -> Result<Detector, StartError> {
        let engine = Engine::new(model, backend)
            .map_err(|source| StartError::Engine { worker: index, source })?
            .with_head_evaluation(config.heads);
        let mut detector = Detector::new(engine, config.limits);
        detector.set_max_batch(config.max_batch);
        let side = detector.engine().model().config.input_size as u32;
        let start = Instant::now();
        let grey = RgbImage::from_pixel(side, side, Rgb([128, 128, 128]));
        detector
            .run(&DetectRequest::decoded(&grey))
            .map_err(|e| StartError::WarmUp { worker: index, message: e.to_string() })?;
        tracing::info!(worker = index, warm_up_ms = ms_since(start), "worker warmed up");
        Ok(detector)
    };
    let mut detector = match catch_unwind(AssertUnwindSafe(warm)) {
        Ok(Ok(d)) => {
            let _ = started.send(Ok(()));
            d
        }
        Ok(Err(e)) => {
            let _ = started.send(Err(e));
            return;
        }
        Err(p) => {
            let _ = started.send(Err(StartError::WarmUp {
                worker: index,
                message: panic_message(p.as_ref()),
            }));
            return;
        }
    };
    drop(started);
    loop {
        let next = queue.lock().unwrap_or_else(|e| e.into_inner()).recv();
        let Ok(envelope) = next else { break };
        depth.fetch_sub(1, Ordering::Relaxed);
        if envelope.reply.is_closed() {
            continue; // the client gave up (timeout, disconnect): do not spend the model on it
        }
        if config.max_batch <= 1 || !batchable(&envelope.job) {
            run_one(index, &mut detector, envelope);
            continue;
        }
        // Gather more batchable jobs: the waiting ones, then those arriving within the wait.
        let deadline = Instant::now() + config.batch_wait;
        let mut batch = vec![envelope];
        let mut alone = None;
        while batch.len() < config.max_batch {
            let Some(next) = next_for_batch(&queue, deadline) else { break };
            depth.fetch_sub(1, Ordering::Relaxed);
            if next.reply.is_closed() {
                continue;
            }
            if batchable(&next.job) {
                batch.push(next);
            } else {
                alone = Some(next); // runs after the batch
                break;
            }
        }
        run_batch(index, &mut detector, batch);
        if let Some(envelope) = alone {
            run_one(index, &mut detector, envelope);
        }
    }
    tracing::debug!(worker = index, "worker stopped");
}

impl WorkerPool {
    /// Starts `config.workers` workers for `model` on `backend` and waits until each has made
    /// its engine and run one warm-up inference. Blocking.
    pub fn start(
        model: Arc<Model>,
        backend: Arc<dyn Backend>,
        config: PoolConfig,
    ) -> Result<Self, StartError> {
        let (sender, receiver) = mpsc::sync_channel(config.queue);
        let receiver = Arc::new(Mutex::new(receiver));
        let depth = Arc::new(AtomicUsize::new(0));
        let (started_tx, started_rx) = mpsc::channel();
        let mut threads = Vec::with_capacity(config.workers);
        for index in 0..config.workers {
            let (model, backend, queue, depth, started) = (
                model.clone(),
                backend.clone(),
                receiver.clone(),
                depth.clone(),
                started_tx.clone(),
            );
            let handle = std::thread::Builder::new()
                .name(format!("trigrasp-worker-{index}"))
                .spawn(move || work(index, model, backend, config, queue, depth, started))
                .map_err(|e| StartError::Thread(e.to_string()))?;
            threads.push(handle);
        }
        drop(started_tx);
        let pool = Self {
            sender: Mutex::new(Some(sender)),
            depth,
            workers: config.workers,
            threads: Mutex::new(threads),
        };
        for report in started_rx.iter() {
            if let Err(e) = report {
                pool.close();
                pool.join();
                return Err(e);
            }
        }
        Ok(pool)
    }

    /// Queues a job; the receiver yields its result. Never blocks.
    pub fn submit(
        &self,
        job: Job,
    ) -> Result<oneshot::Receiver<Result<JobResult, JobError>>, SubmitError> {
        let (reply, receiver) = oneshot::channel();
        let guard = self.sender.lock().unwrap_or_else(|e| e.into_inner());
        let sender = guard.as_ref().ok_or(SubmitError::Closed)?;
        // Count first so that a worker taking the job at once never sees the depth below zero.
        self.depth.fetch_add(1, Ordering::Relaxed);
        match sender.try_send(Envelope { job, enqueued: Instant::now(), reply }) {
            Ok(()) => Ok(receiver),
            Err(e) => {
                self.depth.fetch_sub(1, Ordering::Relaxed);
                Err(match e {
                    TrySendError::Full(_) => SubmitError::Full,
                    TrySendError::Disconnected(_) => SubmitError::Closed,
                })
            }
        }
    }

    /// Jobs waiting for a worker now.
    pub fn depth(&self) -> usize {
        self.depth.load(Ordering::Relaxed)
    }

    /// Worker threads.
    pub fn workers(&self) -> usize {
        self.workers
    }

    /// Stops taking jobs; workers finish the queued ones, then exit.
    pub fn close(&self) {
        self.sender.lock().unwrap_or_else(|e| e.into_inner()).take();
    }

    /// Waits for the workers to exit (after [`WorkerPool::close`]).
    pub fn join(&self) {
        let threads = std::mem::take(&mut *self.threads.lock().unwrap_or_else(|e| e.into_inner()));
        for t in threads {
            let _ = t.join();
        }
    }
}

impl Drop for WorkerPool {
    fn drop(&mut self) {
        self.close();
    }
}
