//! Who may call the service: optional API keys (`--api-key-file`, bearer tokens compared in
//! constant time) and an opt-in CORS allow-list for browser clients. The health probes, the
//! demo page and the OpenAPI document stay open so that probes and people need no key;
//! `/metrics` is closed with the rest unless `--open-metrics`.

use std::path::Path;

use axum::extract::{Request, State};
use axum::http::{header, HeaderValue, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use subtle::ConstantTimeEq;
use tower_http::cors::{AllowOrigin, CorsLayer};

use super::config::{AccessConfig, ConfigError};
use super::error::ApiError;
use super::state::AppState;

/// Shortest key accepted from the key file (a guessable key is a configuration error).
pub const MIN_KEY_LEN: usize = 16;

/// The accepted bearer tokens.
#[derive(Clone)]
pub struct ApiKeys(Vec<Vec<u8>>);

impl std::fmt::Debug for ApiKeys {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ApiKeys({} keys)", self.0.len())
    }
}

impl ApiKeys {
    /// Keys from text: one per line; blank lines and lines starting with `#` are skipped.
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut keys = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let key = line.trim();
            if key.is_empty() || key.starts_with('#') {
                continue;
            }
            if key.len() < MIN_KEY_LEN {
                return Err(format!(
                    "line {}: a key must have at least {MIN_KEY_LEN} characters",
                    n + 1
                ));
            }
            if !key.bytes().all(|b| b.is_ascii_graphic()) {
                return Err(format!(
                    "line {}: a key must be printable ASCII without spaces",
                    n + 1
                ));
            }
            keys.push(key.as_bytes().to_vec());
        }
        if keys.is_empty() {
            return Err("the file holds no key".into());
        }
        Ok(Self(keys))
    }

    /// Reads a key file.
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let failed =
            |reason: String| ConfigError::ApiKeys { path: path.display().to_string(), reason };
        let text = std::fs::read_to_string(path).map_err(|e| failed(e.to_string()))?;
        Self::parse(&text).map_err(failed)
    }

    /// Whether `token` is one of the keys; every key is compared, in time independent of
    /// where the bytes differ.
    pub fn accepts(&self, token: &[u8]) -> bool {
        self.0.iter().fold(0u8, |found, key| found | key.as_slice().ct_eq(token).unwrap_u8()) == 1
    }
}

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
    fn key_files_are_parsed_and_checked() {
        let keys =
            ApiKeys::parse("# cell 4\n\n  0123456789abcdef  \nfedcba9876543210-x\n").unwrap();
        assert!(keys.accepts(b"0123456789abcdef"));
        assert!(keys.accepts(b"fedcba9876543210-x"));
        assert!(!keys.accepts(b"0123456789abcdeF"));
        assert!(!keys.accepts(b"0123456789abcde"));
        assert!(!keys.accepts(b""));
        assert!(ApiKeys::parse("# nothing\n").unwrap_err().contains("no key"));
        assert!(ApiKeys::parse("short\n").unwrap_err().contains("at least 16"));
        assert!(ApiKeys::parse("0123456789 abcdef\n").unwrap_err().contains("line 1"));
        assert_eq!(format!("{keys:?}"), "ApiKeys(2 keys)");
    }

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
