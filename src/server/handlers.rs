//! The endpoint handlers: grasps (JSON and overlay PNG), health, model, metrics, latency.
//! The demo page and the OpenAPI document have their own modules; every JSON body is a type of
//! [`crate::api`].

use std::time::Instant;

use axum::extract::{Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;

use super::error::ApiError;
use super::input::{upload, GraspQuery};
use super::metrics::CONTENT_TYPE as METRICS_CONTENT_TYPE;
use super::stages::StageSample;
use super::state::{AppState, Phase};
use super::worker::{DepthJob, Job, JobImage, JobResult, Output, SubmitError};
use crate::api::{DetectionJson, HealthJson, LatencyJson, ModelJson};
use crate::grasp::spatial::CameraSetup;

/// Header of the overlay answer: how many grasps were drawn.
pub const GRASP_COUNT_HEADER: &str = "x-grasp-count";

/// Parses, queues and awaits one grasp job; records its stage times.
async fn detect(
    state: &AppState,
    request: Request,
    output: Output,
) -> Result<(JobResult, &ModelJson), ApiError> {
    let started = Instant::now();
    let config = state.config();
    state.pool()?;
    let model =
        state.model().ok_or_else(|| ApiError::Internal("workers without a model".into()))?;
    let query = GraspQuery::from_uri(request.uri())?;
    let options = query.options(&config.scales)?;
    let reject_infeasible = query.reject_infeasible()?;
    let query_camera = query.camera()?;
    let raw_size = query.depth_size()?;
    let roi_from_depth = query.roi_from_depth()?;
    let upload = upload(request, config.max_body_bytes).await?;
    // Counted once the body is in: a slow upload holds only its bytes (the connection layer's
    // memory bound and minimum rate), never a slot of the model's.
    let _admitted = state.admit()?;
    if upload.depth.is_none() {
        if raw_size.is_some() {
            return Err(ApiError::MissingDepth("depth_size".into()));
        }
        if roi_from_depth {
            return Err(ApiError::MissingDepth("roi=auto-depth".into()));
        }
    }
    let depth = match (upload.depth, upload.camera, query_camera) {
        (None, None, None) => None,
        (None, Some(_), _) => {
            return Err(ApiError::InvalidMultipart(
                "a \"camera\" part goes with a \"depth\" part".into(),
            ))
        }
        (None, None, Some(_)) => return Err(ApiError::MissingDepth("camera".into())),
        (Some(_), Some(_), Some(_)) => {
            return Err(ApiError::InvalidCamera(
                "the camera is given twice: as a \"camera\" part and as the camera parameter"
                    .into(),
            ))
        }
        (Some(bytes), part, from_query) => {
            // A request's camera (part, else parameter), else the cell's --camera-config.
            let setup = match (part, from_query, config.camera) {
                (Some(json), _, _) => {
                    let text = std::str::from_utf8(json.as_ref()).map_err(|_| {
                        ApiError::InvalidCamera("the camera part is not UTF-8 JSON".into())
                    })?;
                    CameraSetup::from_json(text)?
                }
                (None, Some(setup), _) | (None, None, Some(setup)) => setup,
                (None, None, None) => return Err(ApiError::MissingCamera),
            };
            Some(DepthJob { bytes, raw_size, setup, reject_infeasible, roi_from_depth })
        }
    };
    let job = Job { image: JobImage::Encoded(upload.image), options, output, depth };
    Ok((run_job(state, job, started).await?, model))
}

/// Queues `job` on the worker pool, awaits its answer (within the request timeout counted from
/// `started`) and records its stage times: the one path of every grasp request, whatever its
/// protocol (`/v1/grasps`, the KServe v2 HTTP and gRPC inference). The caller has checked the
/// options and holds an admission permit ([`AppState::admit`]).
pub async fn run_job(state: &AppState, job: Job, started: Instant) -> Result<JobResult, ApiError> {
    let config = state.config();
    let pool = state.pool()?;
    let receiver = pool.submit(job).map_err(|e| match e {
        SubmitError::Full => {
            state.metrics().record_queue_full();
            ApiError::QueueFull { capacity: config.queue, retry_after_s: config.retry_after_s }
        }
        SubmitError::Closed => ApiError::NotReady {
            reason: "the service is shutting down".into(),
            retry_after_s: config.retry_after_s,
        },
    })?;
    let remaining = config.request_timeout.saturating_sub(started.elapsed());
    let timeout = || ApiError::Timeout {
        limit_ms: config.request_timeout.as_millis(),
        retry_after_s: config.retry_after_s,
    };
    let answer = tokio::time::timeout(remaining, receiver).await.map_err(|_| timeout())?;
    let result =
        answer.map_err(|_| ApiError::Internal("the worker dropped the request".into()))??;
    let sample = StageSample {
        queue_ms: result.queue_ms,
        detector: result.detection.timings,
        extra_postprocess_ms: result.overlay_ms,
        request_ms: started.elapsed().as_secs_f64() * 1e3,
    };
    state.metrics().record_stages(&sample);
    state.metrics().record_batch_size(result.detection.batch_size);
    state.latency().record(&sample);
    Ok(result)
}

/// `POST /v1/grasps`: the grasps as JSON.
pub async fn grasps(
    State(state): State<AppState>,
    request: Request,
) -> Result<Json<DetectionJson>, ApiError> {
    let (result, model) = detect(&state, request, Output::Grasps).await?;
    Ok(Json(DetectionJson::new(&result.detection, &model.model_id, &model.backend)))
}

/// `POST /v1/grasps/overlay`: the image with the grasps drawn, as PNG.
pub async fn overlay(
    State(state): State<AppState>,
    request: Request,
) -> Result<Response, ApiError> {
    let (result, _) = detect(&state, request, Output::Overlay).await?;
    let count = result.detection.grasps.len();
    let png = result
        .overlay_png
        .ok_or_else(|| ApiError::Internal("the worker made no overlay".into()))?;
    let mut response = ([(header::CONTENT_TYPE, "image/png")], png).into_response();
    response.headers_mut().insert(GRASP_COUNT_HEADER, HeaderValue::from(count));
    Ok(response)
}

/// `GET /health/live`: the process answers.
pub async fn live() -> Json<HealthJson> {
    Json(HealthJson::alive())
}

/// `GET /health/ready`: 200 once the model is loaded and warmed up, 503 while loading,
/// draining or failed.
pub async fn ready(State(state): State<AppState>) -> (StatusCode, Json<HealthJson>) {
    let phase = state.phase();
    let status =
        if phase == Phase::Ready { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    let reason = match &phase {
        Phase::Failed(reason) => Some(reason.clone()),
        _ => None,
    };
    (status, Json(HealthJson::phase(phase.name(), reason)))
}

/// `GET /v1/model`: configuration, weights id, card accuracy, backend and adapter.
pub async fn model(State(state): State<AppState>) -> Result<Json<ModelJson>, ApiError> {
    state.pool()?;
    state.model().cloned().map(Json).ok_or_else(|| ApiError::Internal("no model".into()))
}

/// `GET /metrics`: Prometheus text.
pub async fn metrics(State(state): State<AppState>) -> Response {
    let text = state.metrics().render(&state.gauges());
    ([(header::CONTENT_TYPE, METRICS_CONTENT_TYPE)], text).into_response()
}

/// `GET /v1/latency`: recent p50 / p90 / p99 / max per stage.
pub async fn latency(State(state): State<AppState>) -> Json<LatencyJson> {
    Json(LatencyJson::from(&state.latency().report()))
}

/// Any unknown path.
pub async fn not_found(request: Request) -> ApiError {
    ApiError::Status {
        status: StatusCode::NOT_FOUND,
        message: format!("no endpoint {} {}", request.method(), request.uri().path()),
    }
}
