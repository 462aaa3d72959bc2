//! The demo page of `GET /`: one self-contained HTML file (`page.html`, no external assets;
//! the Content-Security-Policy forbids any) that posts an image to `/v1/grasps` and draws the
//! triangles on a canvas with their confidences. With an optional depth file it posts a
//! multipart form (image, depth, the camera JSON of its text area, prefilled with the Cornell
//! Kinect's nominal intrinsics) and shows each grasp's figures in metres and its checks, the
//! grasps failing one dashed in red as on the overlay.

use axum::http::header;
use axum::response::{Html, IntoResponse};

/// The page.
pub const PAGE_HTML: &str = include_str!("page.html");

/// Only this origin, inline script and style, and images made in the page.
const CSP: &str = "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; img-src blob: data:; connect-src 'self'; form-action 'none'; base-uri 'none'";

/// `GET /`.
pub async fn page() -> impl IntoResponse {
    ([(header::CONTENT_SECURITY_POLICY, CSP), (header::CACHE_CONTROL, "no-cache")], Html(PAGE_HTML))
}
