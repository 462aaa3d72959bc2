//! Every error the service answers, with its HTTP status and a stable machine-readable code.
//! On the wire: [`ErrorJson`], `{"error": {"code": "...", "message": "..."}}`; 503s carry
//! `Retry-After`. The errors of the layers below (the detector's, the workers') become an
//! [`ApiError`] here, by `From`; those layers know nothing of it.
//!
//! | status | codes |
//! |---|---|
//! | 400 | `empty_body`, `invalid_query`, `invalid_multipart`, `missing_image`, `missing_camera` (depth without a camera description), `malformed_request` (not valid HTTP/1.1: bad characters in the target, bad or repeated Content-Length, bad chunking), `bad_request` (another malformed part) |
//! | 401 | `unauthorized` (with `--api-key-file`: no or a wrong bearer token) |
//! | 404 / 405 | `not_found`, `method_not_allowed` |
//! | 408 | `request_timeout` (the client was too slow sending the request), `header_timeout` (the headers did not arrive within `--header-timeout-ms`), `body_too_slow` (the body arrived slower than `--min-body-rate`) |
//! | 413 | `body_too_large`, `image_too_large` (pixel limit, from the header; nothing decoded) |
//! | 414 / 431 | `uri_too_long`, `headers_too_large` (from the protocol layer) |
//! | 415 | `unsupported_media_type` (the Content-Type is not PNG, JPEG, octet-stream or multipart) |
//! | 422 | `not_an_image`, `corrupt_image` (the bytes are not a decodable PNG/JPEG), `invalid_roi`, `invalid_camera` (the camera description is not its JSON, or its values are unusable, or it came twice), `missing_depth` (the `camera` or `depth_size` parameter without a depth part), `invalid_depth` (not a 16-bit PNG/TIFF or float TIFF, another size than the image, no valid reading, no table plane for `roi=auto-depth`) |
//! | 500 | `internal` |
//! | 503 | `queue_full`, `overloaded` (too many requests in progress, the body memory bound reached, or too many connections), `not_ready`, `timeout` |

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use thiserror::Error;

use super::request_log::ErrorNote;
use super::worker::JobError;
use crate::api::ErrorJson;
use crate::grasp::depth_roi::DepthRoiError;
use crate::grasp::spatial::SpatialError;
use crate::grasp::{DetectError, ImageError, PreprocessError};

/// An error answer.
#[derive(Debug, Error)]
pub enum ApiError {
    /// The request had no body.
    #[error("the request body is empty: send a PNG or JPEG image")]
    EmptyBody,
    /// A query parameter is malformed or out of range.
    #[error("{0}")]
    InvalidQuery(String),
    /// The multipart body could not be read.
    #[error("the multipart body is malformed: {0}")]
    InvalidMultipart(String),
    /// A multipart body without a field `image`.
    #[error("the multipart body has no field named \"image\"")]
    MissingImage,
    /// The Content-Type is not one the endpoint takes.
    #[error("unsupported Content-Type {0:?}: send image/png, image/jpeg, application/octet-stream or multipart/form-data with a field \"image\"")]
    UnsupportedMediaType(String),
    /// The body is larger than the configured limit.
    #[error("the request body is larger than the limit of {limit} bytes")]
    BodyTooLarge {
        /// The limit, bytes.
        limit: usize,
    },
    /// The image could not be used.
    #[error(transparent)]
    Image(#[from] ImageError),
    /// The region of interest does not fit the image.
    #[error("{0}")]
    InvalidRoi(String),
    /// The camera description (intrinsics, pose, gripper) cannot be used.
    #[error("{0}")]
    InvalidCamera(String),
    /// Depth was sent but no camera description (neither a `camera` part nor the server's).
    #[error("a depth image needs the camera's intrinsics: send a multipart field \"camera\" (JSON) or the camera query parameter, or start the service with --camera-config")]
    MissingCamera,
    /// The depth image cannot be used.
    #[error("{0}")]
    InvalidDepth(String),
    /// The queue of waiting requests is full.
    #[error("the service is busy: {capacity} requests are already waiting; retry after {retry_after_s} s")]
    QueueFull {
        /// Queue capacity.
        capacity: usize,
        /// Seconds to wait.
        retry_after_s: u64,
    },
    /// Too many grasp requests in progress, or the bound on buffered request bodies reached.
    #[error("the service is overloaded: {reason}; retry after {retry_after_s} s")]
    Overloaded {
        /// Which limit.
        reason: String,
        /// Seconds to wait.
        retry_after_s: u64,
    },
    /// A query parameter about the depth image (`camera`, `depth_size`) without a depth part.
    #[error("the {0} parameter goes with a multipart \"depth\" part, and there is none")]
    MissingDepth(String),
    /// With API keys: no bearer token, or not an accepted one.
    #[error("{}", if *sent_key { "the bearer token is not an accepted API key" } else { "this endpoint needs an API key: send Authorization: Bearer <key>" })]
    Unauthorized {
        /// Whether the request sent a token at all.
        sent_key: bool,
    },
    /// The request is not valid HTTP/1.1 (its body's chunking, here; the protocol layer's own
    /// head errors are rewritten in `conn::io` with the same code).
    #[error("the request is not valid HTTP/1.1: {0}")]
    Malformed(String),
    /// The body arrived slower than the minimum rate.
    #[error("the request body arrived slower than {min_rate} bytes/s: send it at once")]
    BodyTooSlow {
        /// The minimum rate, bytes/s.
        min_rate: u64,
    },
    /// The model is not loaded yet (or failed to load).
    #[error("the service is not ready: {reason}")]
    NotReady {
        /// Why.
        reason: String,
        /// Seconds to wait.
        retry_after_s: u64,
    },
    /// The request took longer than the configured limit.
    #[error("the request took longer than the limit of {limit_ms} ms")]
    Timeout {
        /// The limit.
        limit_ms: u128,
        /// Seconds to wait.
        retry_after_s: u64,
    },
    /// Anything else: the service's fault.
    #[error("internal error: {0}")]
    Internal(String),
    /// Another status from a layer below the handlers (routing, timeouts).
    #[error("{message}")]
    Status {
        /// The status.
        status: StatusCode,
        /// What to say.
        message: String,
    },
}

impl From<DetectError> for ApiError {
    fn from(e: DetectError) -> Self {
        match e {
            DetectError::Image(e) => ApiError::Image(e),
            DetectError::Preprocess(PreprocessError::Roi(e)) => ApiError::InvalidRoi(e.to_string()),
            DetectError::Options(m) => ApiError::InvalidQuery(m),
            DetectError::DepthRoi(DepthRoiError::Camera(e)) => e.into(),
            DetectError::DepthRoi(e) => ApiError::InvalidDepth(e.to_string()),
            DetectError::Spatial(e) => e.into(),
            other => ApiError::Internal(other.to_string()),
        }
    }
}

impl From<JobError> for ApiError {
    fn from(e: JobError) -> Self {
        match e {
            JobError::Detect(e) => e.into(),
            JobError::Spatial(e) => e.into(),
            other => ApiError::Internal(other.to_string()),
        }
    }
}

impl From<SpatialError> for ApiError {
    fn from(e: SpatialError) -> Self {
        match e {
            SpatialError::Camera(_)
            | SpatialError::Intrinsics(_)
            | SpatialError::Pose(_)
            | SpatialError::Gripper(_) => ApiError::InvalidCamera(e.to_string()),
            _ => ApiError::InvalidDepth(e.to_string()),
        }
    }
}

/// The code of a status with no more specific error.
pub fn status_code_name(status: StatusCode) -> &'static str {
    match status.as_u16() {
        400 => "bad_request",
        401 => "unauthorized",
        404 => "not_found",
        405 => "method_not_allowed",
        408 => "request_timeout",
        413 => "body_too_large",
        414 => "uri_too_long",
        415 => "unsupported_media_type",
        431 => "headers_too_large",
        422 => "unprocessable",
        503 => "unavailable",
        s if s >= 500 => "internal",
        _ => "error",
    }
}

impl ApiError {
    /// The HTTP status.
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::EmptyBody
            | ApiError::InvalidQuery(_)
            | ApiError::InvalidMultipart(_)
            | ApiError::MissingImage
            | ApiError::MissingCamera => StatusCode::BAD_REQUEST,
            ApiError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::BodyTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::Image(ImageError::Empty) => StatusCode::BAD_REQUEST,
            ApiError::Image(ImageError::TooManyPixels { .. } | ImageError::TooLarge { .. }) => {
                StatusCode::PAYLOAD_TOO_LARGE
            }
            ApiError::Image(ImageError::UnsupportedFormat { .. } | ImageError::Corrupt { .. })
            | ApiError::InvalidRoi(_)
            | ApiError::InvalidCamera(_)
            | ApiError::MissingDepth(_)
            | ApiError::InvalidDepth(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::QueueFull { .. }
            | ApiError::Overloaded { .. }
            | ApiError::NotReady { .. }
            | ApiError::Timeout { .. } => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Unauthorized { .. } => StatusCode::UNAUTHORIZED,
            ApiError::Malformed(_) => StatusCode::BAD_REQUEST,
            ApiError::BodyTooSlow { .. } => StatusCode::REQUEST_TIMEOUT,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
            ApiError::Status { status, .. } => *status,
        }
    }

    /// The stable code.
    pub fn code(&self) -> &'static str {
        match self {
            ApiError::EmptyBody | ApiError::Image(ImageError::Empty) => "empty_body",
            ApiError::InvalidQuery(_) => "invalid_query",
            ApiError::InvalidMultipart(_) => "invalid_multipart",
            ApiError::MissingImage => "missing_image",
            ApiError::UnsupportedMediaType(_) => "unsupported_media_type",
            ApiError::BodyTooLarge { .. } => "body_too_large",
            ApiError::Image(ImageError::TooManyPixels { .. } | ImageError::TooLarge { .. }) => {
                "image_too_large"
            }
            ApiError::Image(ImageError::UnsupportedFormat { .. }) => "not_an_image",
            ApiError::Image(ImageError::Corrupt { .. }) => "corrupt_image",
            ApiError::InvalidRoi(_) => "invalid_roi",
            ApiError::InvalidCamera(_) => "invalid_camera",
            ApiError::MissingCamera => "missing_camera",
            ApiError::InvalidDepth(_) => "invalid_depth",
            ApiError::MissingDepth(_) => "missing_depth",
            ApiError::QueueFull { .. } => "queue_full",
            ApiError::Overloaded { .. } => "overloaded",
            ApiError::NotReady { .. } => "not_ready",
            ApiError::Timeout { .. } => "timeout",
            ApiError::Unauthorized { .. } => "unauthorized",
            ApiError::Malformed(_) => "malformed_request",
            ApiError::BodyTooSlow { .. } => "body_too_slow",
            ApiError::Internal(_) => "internal",
            ApiError::Status { status, .. } => status_code_name(*status),
        }
    }

    fn retry_after_s(&self) -> Option<u64> {
        match self {
            ApiError::QueueFull { retry_after_s, .. }
            | ApiError::Overloaded { retry_after_s, .. }
            | ApiError::NotReady { retry_after_s, .. }
            | ApiError::Timeout { retry_after_s, .. } => Some(*retry_after_s),
            _ => None,
        }
    }

    /// The JSON body.
    pub fn body(&self) -> ErrorJson {
        ErrorJson::new(self.code(), self.to_string())
    }
}

impl IntoResponse for ApiError {
    /// The error JSON with its status; logged in the request's span (500 as an error, 503 as a warning).
    fn into_response(self) -> Response {
        let status = self.status();
        let note = ErrorNote { code: self.code(), message: self.to_string() };
        let mut response = (status, Json(self.body())).into_response();
        if let Some(seconds) = self.retry_after_s() {
            response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(seconds));
        }
        // The request's one log line (request_log) says what went wrong.
        response.extensions_mut().insert(note);
        response
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_errors_map_to_their_statuses() {
        let cases = [
            (ImageError::Empty, 400, "empty_body"),
            (ImageError::UnsupportedFormat { detected: None }, 422, "not_an_image"),
            (ImageError::Corrupt { reason: "x".into() }, 422, "corrupt_image"),
            (
                ImageError::TooManyPixels { width: 9, height: 9, max_pixels: 1 },
                413,
                "image_too_large",
            ),
        ];
        for (e, status, code) in cases {
            let api = ApiError::from(e);
            assert_eq!((api.status().as_u16(), api.code()), (status, code));
        }
    }

    #[test]
    fn busy_answers_say_when_to_retry() {
        let r = ApiError::QueueFull { capacity: 4, retry_after_s: 2 }.into_response();
        assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(r.headers()[header::RETRY_AFTER], "2");
    }
}
