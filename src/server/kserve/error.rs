//! The errors of the v2 protocol: its own (unknown model or version, a malformed inference
//! request) and every [`ApiError`] of the shared grasp path, each with its HTTP status; on the
//! wire `{"error": "..."}` (HTTP, with the same status and `Retry-After` as `/v1`) or a gRPC
//! status (`grpc::status_of`).

use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use thiserror::Error;

use crate::api::kserve::V2ErrorJson;
use crate::server::error::ApiError;

/// A v2 request that failed.
#[derive(Debug, Error)]
pub enum KserveError {
    /// No model of that name (404).
    #[error("unknown model {name:?}: this server serves {served}")]
    UnknownModel {
        /// The name asked for.
        name: String,
        /// The names it answers to.
        served: String,
    },
    /// The model has no such version (404).
    #[error("model {name:?} has no version {version:?}: its only version is \"{only}\"")]
    UnknownVersion {
        /// The model asked for.
        name: String,
        /// The version asked for.
        version: String,
        /// The version it has.
        only: &'static str,
    },
    /// The inference request is malformed: bad JSON, a wrong input, datatype or shape, a bad
    /// parameter, a truncated binary part (400).
    #[error("{0}")]
    InvalidRequest(String),
    /// An error of the shared grasp path (options, image, queue, readiness, timeout).
    #[error(transparent)]
    Api(#[from] ApiError),
}

impl KserveError {
    /// A 400 with `message`.
    pub fn invalid(message: impl Into<String>) -> Self {
        KserveError::InvalidRequest(message.into())
    }

    /// The HTTP status.
    pub fn status(&self) -> StatusCode {
        match self {
            KserveError::UnknownModel { .. } | KserveError::UnknownVersion { .. } => {
                StatusCode::NOT_FOUND
            }
            KserveError::InvalidRequest(_) => StatusCode::BAD_REQUEST,
            KserveError::Api(e) => e.status(),
        }
    }

    /// A stable machine-readable code (the `/v1` code for errors of the shared path), for logs.
    pub fn code(&self) -> &'static str {
        match self {
            KserveError::UnknownModel { .. } => "unknown_model",
            KserveError::UnknownVersion { .. } => "unknown_version",
            KserveError::InvalidRequest(_) => "invalid_inference_request",
            KserveError::Api(e) => e.code(),
        }
    }
}

impl IntoResponse for KserveError {
    /// `{"error": "..."}` with the status (and, for 503, the `Retry-After` of `/v1`).
    fn into_response(self) -> Response {
        let body = Json(V2ErrorJson { error: self.to_string() });
        match self {
            // The shared path's answer logs the error and carries its headers; only the body
            // changes to the protocol's shape.
            KserveError::Api(e) => {
                let (parts, _) = e.into_response().into_parts();
                let mut response = body.into_response();
                *response.status_mut() = parts.status;
                for (name, value) in &parts.headers {
                    if name != header::CONTENT_TYPE && name != header::CONTENT_LENGTH {
                        response.headers_mut().insert(name, value.clone());
                    }
                }
                response
            }
            other => {
                tracing::info!(status = other.status().as_u16(), code = other.code(), message = %other, "request refused");
                (other.status(), body).into_response()
            }
        }
    }
}
