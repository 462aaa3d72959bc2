//! The routes and the order of the layers around them.

use std::time::Duration;

use axum::extract::DefaultBodyLimit;
use axum::http::{HeaderName, StatusCode};
use axum::routing::{get, post};
use axum::Router;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::request_id::{PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;

use super::auth::{cors_layer, require_key};
use super::conn::body_failures;
use super::middleware::{
    json_errors, panic_response, request_span, sanitize_request_id, security_headers, track,
    RequestIds, REQUEST_ID_HEADER,
};
use super::state::AppState;
use super::{handlers, kserve, openapi, page};

/// Every endpoint: (method, path). The OpenAPI document describes exactly these.
pub const ENDPOINTS: [(&str, &str); 18] = [
    ("get", "/"),
    ("post", "/v1/grasps"),
    ("post", "/v1/grasps/overlay"),
    ("get", "/v1/model"),
    ("get", "/v1/latency"),
    ("get", "/health/live"),
    ("get", "/health/ready"),
    ("get", "/metrics"),
    ("get", "/openapi.json"),
    ("get", "/v2"),
    ("get", "/v2/health/live"),
    ("get", "/v2/health/ready"),
    ("get", "/v2/models/{name}"),
    ("get", "/v2/models/{name}/versions/{version}"),
    ("get", "/v2/models/{name}/ready"),
    ("get", "/v2/models/{name}/versions/{version}/ready"),
    ("post", "/v2/models/{name}/infer"),
    ("post", "/v2/models/{name}/versions/{version}/infer"),
];

/// Time past the request timeout after which the outer layer answers 408 (the handler's own
/// timeout, 503, comes first while the request waits for the model).
const OUTER_TIMEOUT_GRACE: Duration = Duration::from_secs(1);

/// The service's routes (the `/v1` API, health, metrics, page, and the KServe v2 routes of
/// `kserve`), without layers.
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/", get(page::page))
        .route("/v1/grasps", post(handlers::grasps))
        .route("/v1/grasps/overlay", post(handlers::overlay))
        .route("/v1/model", get(handlers::model))
        .route("/v1/latency", get(handlers::latency))
        .route("/health/live", get(handlers::live))
        .route("/health/ready", get(handlers::ready))
        .route("/metrics", get(handlers::metrics))
        .route("/openapi.json", get(openapi::document))
        .merge(kserve::routes())
}

/// `routes` (the service's, plus any an embedding program merged in) with every layer:
/// from the outside in, request id check (a bad client id dropped), request id, trace span
/// (and the request's rate-limited log line), request id on the answer, CORS (when origins are
/// configured), metrics, security headers, error JSON, API key, panic catcher, timeout, body
/// limit, body failures (a body cut off by the connection layer answers for itself).
pub fn with_layers(routes: Router<AppState>, state: AppState) -> Router {
    let config = state.config();
    let request_id = HeaderName::from_static(REQUEST_ID_HEADER);
    // Failures are logged where they arise (ApiError, the panic handler), not again per 5xx:
    // a readiness probe's 503 while the model loads is no error.
    let trace = TraceLayer::new_for_http()
        .make_span_with(request_span)
        .on_response(state.request_log().clone())
        .on_failure(());
    // Each `layer` call wraps the ones before it (and maps its answer back to an axum response).
    let router = routes
        .fallback(handlers::not_found)
        .layer(axum::middleware::from_fn_with_state(state.clone(), body_failures))
        .layer(DefaultBodyLimit::max(config.max_body_bytes))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            config.request_timeout + OUTER_TIMEOUT_GRACE,
        ))
        .layer(CatchPanicLayer::custom(panic_response))
        .layer(axum::middleware::from_fn_with_state(state.clone(), require_key))
        .layer(axum::middleware::map_response(json_errors))
        .layer(axum::middleware::map_response(security_headers))
        .layer(axum::middleware::from_fn_with_state(state.clone(), track));
    let router = match cors_layer(&config.access) {
        Some(cors) => router.layer(cors),
        None => router,
    };
    router
        .layer(PropagateRequestIdLayer::new(request_id.clone()))
        .layer(trace)
        .layer(SetRequestIdLayer::new(request_id, RequestIds::default()))
        .layer(axum::middleware::from_fn(sanitize_request_id))
        .with_state(state)
}
