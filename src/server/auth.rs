//! Who may call the service: optional API keys (`--api-key-file`, bearer tokens compared in
//! constant time) and an opt-in CORS allow-list for browser clients. The health probes, the
//! demo page and the OpenAPI document stay open so that probes and people need no key;
//! `/metrics` is closed with the rest unless `--open-metrics`.

use axum::extract::{Request, State};
use axum::http::{header, HeaderValue, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tower_http::cors::{AllowOrigin, CorsLayer};

use super::config::AccessConfig;
use super::error::ApiError;
use super::state::AppState;

/// Paths answered without a key: the probes (also the Open Inference Protocol's), the demo
/// page, the OpenAPI document and, with `open_metrics`, `/metrics`.
pub fn is_open(path: &str, open_metrics: bool) -> bool {
    matches!(
        path,
        "/" | "/openapi.json"
            | "/health/live"
            | "/health/ready"
            | "/v2/health/live"
            | "/v2/health/ready"
    ) || (open_metrics && path == "/metrics")
}

/// The token of an `Authorization` value (HTTP header or gRPC metadata) of the bearer scheme.
pub fn bearer_token(value: &[u8]) -> Option<&[u8]> {
    let scheme = value.get(..7)?;
    scheme.eq_ignore_ascii_case(b"bearer ").then(|| value[7..].trim_ascii())
}

/// The bearer token of a request, if it sent one.
fn bearer(request: &Request) -> Option<&[u8]> {
    bearer_token(request.headers().get(header::AUTHORIZATION)?.as_bytes())
}

/// Refuses a request to a closed path without an accepted key (401 `unauthorized`).
pub async fn require_key(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let access = &state.config().access;
    let Some(keys) = &access.api_keys else {
        return next.run(request).await;
    };
    if request.method() == Method::OPTIONS || is_open(request.uri().path(), access.open_metrics) {
        return next.run(request).await;
    }
    match bearer(&request) {
        Some(token) if keys.accepts(token) => next.run(request).await,
        sent => {
            let mut response = ApiError::Unauthorized { sent_key: sent.is_some() }.into_response();
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"trigrasp\""),
            );
            response
        }
    }
}

/// The CORS layer for the configured origins, or none when no origin is allowed (then a
/// preflight is answered 405 like any unknown method, and browsers refuse cross-origin calls).
pub fn cors_layer(access: &AccessConfig) -> Option<CorsLayer> {
    if access.cors_origins.is_empty() {
        return None;
    }
    let origins: Vec<HeaderValue> =
        access.cors_origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()).collect();
    Some(
        CorsLayer::new()
            .allow_origin(AllowOrigin::list(origins))
            .allow_methods([Method::GET, Method::POST])
            .allow_headers([
                header::AUTHORIZATION,
                header::CONTENT_TYPE,
                "x-request-id".parse().unwrap_or(header::ACCEPT),
            ])
            .expose_headers([
                header::RETRY_AFTER,
                "x-request-id".parse().unwrap_or(header::ACCEPT),
                "x-grasp-count".parse().unwrap_or(header::ACCEPT),
            ])
            .max_age(std::time::Duration::from_secs(600)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probes_and_documents_are_open_the_rest_closed() {
        for open in ["/", "/openapi.json", "/health/live", "/health/ready", "/v2/health/ready"] {
            assert!(is_open(open, false), "{open}");
        }
        for closed in
            ["/v1/grasps", "/v1/model", "/metrics", "/v2/models/gnac/infer", "/health/live/x"]
        {
            assert!(!is_open(closed, false), "{closed}");
        }
        assert!(is_open("/metrics", true));
    }
}
