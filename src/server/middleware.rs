//! The layers around every handler: request ids (`x-request-id`, kept from the client or made
//! here), a tracing span per request, request metrics, a panic catcher, the request timeout, and
//! a last step that turns any error answer without a JSON body (routing, timeouts, extractor
//! rejections) into the service's error JSON.

use std::any::Any;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use axum::body::Body;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tower_http::request_id::{MakeRequestId, RequestId};

use super::error::ApiError;
use super::panic::panic_message;
use super::request_log::ErrorNote;
use super::state::AppState;

/// The request id header.
pub const REQUEST_ID_HEADER: &str = "x-request-id";

/// Makes request ids `<process tag>-<counter>`, unique within a run and across restarts.
#[derive(Clone)]
pub struct RequestIds {
    tag: Arc<str>,
    next: Arc<AtomicU64>,
}

impl Default for RequestIds {
    fn default() -> Self {
        let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
        let tag = format!("{:08x}", (nanos ^ (u64::from(std::process::id()) << 32)) as u32);
        Self { tag: tag.into(), next: Arc::new(AtomicU64::new(1)) }
    }
}

impl MakeRequestId for RequestIds {
    fn make_request_id<B>(&mut self, _request: &axum::http::Request<B>) -> Option<RequestId> {
        let n = self.next.fetch_add(1, Ordering::Relaxed);
        HeaderValue::from_str(&format!("{}-{n:06}", self.tag)).ok().map(RequestId::new)
    }
}

/// Longest client request id kept.
pub const MAX_REQUEST_ID_LEN: usize = 64;

/// Whether a client's request id is kept: 1 to 64 characters of letters, digits and `._:-`;
/// anything else (long, binary, spaces) is replaced by one made here, so that it is neither
/// echoed into the answer nor written into the log.
pub fn acceptable_request_id(value: &[u8]) -> bool {
    (1..=MAX_REQUEST_ID_LEN).contains(&value.len())
        && value.iter().all(|b| b.is_ascii_alphanumeric() || b"._:-".contains(b))
}

/// Drops a client request id that [`acceptable_request_id`] refuses (before ids are made).
pub async fn sanitize_request_id(mut request: Request, next: Next) -> Response {
    let refused = request
        .headers()
        .get_all(REQUEST_ID_HEADER)
        .iter()
        .any(|v| !acceptable_request_id(v.as_bytes()));
    if refused || request.headers().get_all(REQUEST_ID_HEADER).iter().count() > 1 {
        request.headers_mut().remove(REQUEST_ID_HEADER);
    }
    next.run(request).await
}

/// Security headers on every answer: no MIME sniffing, not framed by other sites, no referrer
/// (a page's own stricter Content-Security-Policy is kept).
pub async fn security_headers(mut response: Response) -> Response {
    let headers = response.headers_mut();
    headers.insert("x-content-type-options", HeaderValue::from_static("nosniff"));
    headers.insert("referrer-policy", HeaderValue::from_static("no-referrer"));
    if !headers.contains_key(header::CONTENT_SECURITY_POLICY) {
        headers.insert(
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_static("frame-ancestors 'none'"),
        );
    }
    response
}

/// The tracing span of one request: its id, method and path.
pub fn request_span(request: &axum::http::Request<Body>) -> tracing::Span {
    let id = request.headers().get(REQUEST_ID_HEADER).and_then(|v| v.to_str().ok()).unwrap_or("-");
    tracing::info_span!("request", id = %id, method = %request.method(), path = %request.uri().path())
}

/// Counts the request (in flight, then by route and status, with its duration).
pub async fn track(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let route =
        request.extensions().get::<MatchedPath>().map_or("unmatched", |m| m.as_str()).to_string();
    let method = request.method().clone();
    let _in_flight = state.metrics().start_request();
    let start = Instant::now();
    let response = next.run(request).await;
    if let Some(note) = response.extensions().get::<ErrorNote>() {
        state.metrics().record_error(note.code);
    }
    state.metrics().record_request(
        &route,
        method.as_str(),
        response.status().as_u16(),
        start.elapsed().as_secs_f64(),
    );
    response
}

/// Longest non-JSON error body kept as the message.
const MAX_MESSAGE_BYTES: usize = 1024;

/// Gives every error answer the error JSON (keeps its status and headers).
pub async fn json_errors(response: Response) -> Response {
    let status = response.status();
    let is_json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    let text = axum::body::to_bytes(body, MAX_MESSAGE_BYTES)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string());
    let message = match text {
        Ok(t) if !t.is_empty() => t,
        _ => match status {
            StatusCode::REQUEST_TIMEOUT => {
                "the request did not arrive in time: send the whole body promptly".to_string()
            }
            StatusCode::METHOD_NOT_ALLOWED => {
                "this endpoint does not take that method (see /openapi.json)".to_string()
            }
            _ => status.canonical_reason().unwrap_or("error").to_string(),
        },
    };
    let (json_parts, json) = ApiError::Status { status, message }.into_response().into_parts();
    if let Some(note) = json_parts.extensions.get::<ErrorNote>() {
        parts.extensions.insert(note.clone());
    }
    parts.headers.remove(header::CONTENT_LENGTH);
    parts.headers.insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    Response::from_parts(parts, json)
}

/// The answer to a handler that panicked: 500 with the error JSON; the server goes on.
pub fn panic_response(payload: Box<dyn Any + Send + 'static>) -> Response {
    tracing::error!(panic = %panic_message(payload.as_ref()), "handler panicked");
    ApiError::Status {
        status: StatusCode::INTERNAL_SERVER_ERROR,
        message: "internal error: the handler failed".into(),
    }
    .into_response()
}
