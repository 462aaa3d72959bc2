//! What a grasp request carries: the detection options from the query string, and the image
//! bytes from the body, raw (`image/png`, `image/jpeg`, `application/octet-stream`) or as the
//! field `image` of a `multipart/form-data` body, under the body limit.

use std::str::FromStr;

use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, FailedToBufferBody};
use axum::extract::{FromRequest, Multipart, Query, Request};
use axum::http::{header, HeaderMap, StatusCode, Uri};
use serde::Deserialize;

use super::error::ApiError;
use crate::grasp::depth_roi::RoiChoice;
use crate::grasp::spatial::CameraSetup;
use crate::grasp::{parse_scales, DetectOptions, MAX_TOP_K};

/// The query string of the grasp endpoints; values are parsed by [`GraspQuery::options`] so
/// that each error names its parameter.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspQuery {
    /// Most grasps, 1..=100.
    pub top_k: Option<String>,
    /// Smallest confidence, [0, 1].
    pub min_confidence: Option<String>,
    /// Region of interest `x,y,w,h`, or `auto-depth` (chosen from the depth part).
    pub roi: Option<String>,
    /// Base d, pixels.
    pub base: Option<String>,
    /// Multi-scale detection: comma-separated factors of the region, e.g. `1,0.67`, or `auto`.
    pub scales: Option<String>,
    /// With depth: drop the grasps that fail a gripper check (`true` or `false`).
    pub reject_infeasible: Option<String>,
    /// With depth: the camera description JSON (URL-encoded), instead of a `camera` part.
    pub camera: Option<String>,
    /// With depth: `WxH` of a raw depth part (little-endian f32 metres, row by row).
    pub depth_size: Option<String>,
}

fn parse<T: FromStr>(name: &str, value: &str, what: &str) -> Result<T, ApiError> {
    value.trim().parse().map_err(|_| {
        ApiError::InvalidQuery(format!("{name} must be {what}, not {:?}", clip(value)))
    })
}

fn clip(value: &str) -> String {
    value.chars().take(64).collect()
}

impl GraspQuery {
    /// Parses the query string of `uri`.
    pub fn from_uri(uri: &Uri) -> Result<Self, ApiError> {
        Query::<Self>::try_from_uri(uri).map(|Query(q)| q).map_err(|e| {
            ApiError::InvalidQuery(format!(
                "bad query string: {}; parameters are top_k, min_confidence, roi, base, scales, reject_infeasible, camera, depth_size",
                e.body_text()
            ))
        })
    }

    /// The detection options, checked; `default_scales` where the query names none (the
    /// service's `--scales`).
    pub fn options(&self, default_scales: &[f32]) -> Result<DetectOptions, ApiError> {
        let defaults = DetectOptions::default();
        let top_k = match &self.top_k {
            Some(v) => parse("top_k", v, &format!("an integer from 1 to {MAX_TOP_K}"))?,
            None => defaults.top_k,
        };
        let min_confidence = match &self.min_confidence {
            Some(v) => parse("min_confidence", v, "a number in [0, 1]")?,
            None => defaults.min_confidence,
        };
        let roi = match self.roi_choice()? {
            Some(RoiChoice::Given(roi)) => Some(roi),
            Some(RoiChoice::FromDepth) | None => None,
        };
        let base = match &self.base {
            Some(v) => Some(parse("base", v, "a number of pixels from 0.01 to 100000")?),
            None => None,
        };
        let scales = match &self.scales {
            Some(v) => parse_scales(v)?,
            None => default_scales.to_vec(),
        };
        let options = DetectOptions { roi, top_k, min_confidence, base, scales };
        options.validate()?;
        Ok(options)
    }
}

impl GraspQuery {
    /// The `camera` parameter: a camera description, checked (400 `invalid_camera`).
    pub fn camera(&self) -> Result<Option<CameraSetup>, ApiError> {
        self.camera.as_deref().map(CameraSetup::from_json).transpose().map_err(ApiError::from)
    }

    /// `depth_size=WxH`: the size of a raw f32 depth part (400 `invalid_query` when malformed).
    pub fn depth_size(&self) -> Result<Option<(u32, u32)>, ApiError> {
        let Some(v) = &self.depth_size else { return Ok(None) };
        let bad = || {
            ApiError::InvalidQuery(format!(
                "depth_size must be WxH in pixels (e.g. 640x480), not {:?}",
                clip(v)
            ))
        };
        // As strict as the OpenAPI pattern: 1 to 6 digits a side, no sign, no leading zero.
        let side = |s: &str| {
            let plain = (1..=6).contains(&s.len())
                && s.bytes().all(|b| b.is_ascii_digit())
                && !s.starts_with('0');
            plain.then(|| s.parse::<u32>().ok()).flatten()
        };
        let (w, h) = v.split_once('x').ok_or_else(bad)?;
        Ok(Some((side(w).ok_or_else(bad)?, side(h).ok_or_else(bad)?)))
    }

    /// The `roi` parameter: a rectangle or `auto-depth`.
    fn roi_choice(&self) -> Result<Option<RoiChoice>, ApiError> {
        self.roi
            .as_deref()
            .map(|v| {
                RoiChoice::from_str(v).map_err(|e| {
                    ApiError::InvalidQuery(format!("{e} (or roi=auto-depth with a depth part)"))
                })
            })
            .transpose()
    }

    /// Whether the region of interest is to be chosen from the depth part (`roi=auto-depth`).
    pub fn roi_from_depth(&self) -> Result<bool, ApiError> {
        Ok(self.roi_choice()? == Some(RoiChoice::FromDepth))
    }

    /// `reject_infeasible`, default false.
    pub fn reject_infeasible(&self) -> Result<bool, ApiError> {
        match &self.reject_infeasible {
            Some(v) => parse("reject_infeasible", v, "true or false"),
            None => Ok(false),
        }
    }
}

/// What a grasp request's body carries: the image, and for grasps in metres the depth image
/// and the camera description (multipart fields `depth` and `camera`).
#[derive(Debug)]
pub struct Upload {
    /// PNG or JPEG bytes.
    pub image: Bytes,
    /// Depth aligned with the image: a 16-bit PNG or TIFF, or a float TIFF.
    pub depth: Option<Bytes>,
    /// The camera description, JSON.
    pub camera: Option<Bytes>,
}

/// How the body carries the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyKind {
    /// The body is the image.
    Raw,
    /// A multipart form with a field `image`.
    Multipart,
}

/// Content types taken as a raw image (the bytes decide PNG or JPEG).
const RAW_TYPES: [&str; 4] = ["image/png", "image/jpeg", "image/jpg", "application/octet-stream"];

fn media_type(value: &str) -> String {
    value.split(';').next().unwrap_or("").trim().to_ascii_lowercase()
}

/// Whether a content type names a raw image (also true for none: a multipart part may omit it).
fn is_raw_image(content_type: Option<&str>) -> bool {
    content_type.is_none_or(|t| RAW_TYPES.contains(&media_type(t).as_str()))
}

/// Whether a content type names a TIFF (a depth part may be one).
fn is_tiff(content_type: Option<&str>) -> bool {
    content_type.is_some_and(|t| media_type(t) == "image/tiff")
}

/// The body kind from the Content-Type header (415 for any other or none).
pub fn body_kind(headers: &HeaderMap) -> Result<BodyKind, ApiError> {
    let value = headers.get(header::CONTENT_TYPE).map(|v| v.to_str().unwrap_or("(not text)"));
    match value {
        None => Err(ApiError::UnsupportedMediaType("(none)".into())),
        Some(v) if media_type(v) == "multipart/form-data" => Ok(BodyKind::Multipart),
        Some(v) if is_raw_image(Some(v)) => Ok(BodyKind::Raw),
        Some(v) => Err(ApiError::UnsupportedMediaType(clip(v))),
    }
}

/// Refuses a body whose declared length is over `limit` before reading any of it.
pub fn check_declared_length(headers: &HeaderMap, limit: usize) -> Result<(), ApiError> {
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    match declared {
        Some(n) if n > limit as u64 => Err(ApiError::BodyTooLarge { limit }),
        _ => Ok(()),
    }
}

/// The error of a body that could not be read (413 past `limit`).
pub fn buffer_error(rejection: BytesRejection, limit: usize) -> ApiError {
    match rejection {
        BytesRejection::FailedToBufferBody(FailedToBufferBody::LengthLimitError(_)) => {
            ApiError::BodyTooLarge { limit }
        }
        other => ApiError::Status { status: other.status(), message: other.body_text() },
    }
}

/// The parts of a request (the body limit is the router's `DefaultBodyLimit`, `limit`): a raw
/// body is the image alone; a multipart form has the field `image` and may have `depth` and
/// `camera`.
pub async fn upload(request: Request, limit: usize) -> Result<Upload, ApiError> {
    check_declared_length(request.headers(), limit)?;
    let upload = match body_kind(request.headers())? {
        BodyKind::Raw => {
            let image =
                Bytes::from_request(request, &()).await.map_err(|r| buffer_error(r, limit))?;
            Upload { image, depth: None, camera: None }
        }
        BodyKind::Multipart => multipart_parts(request, limit).await?,
    };
    if upload.image.is_empty() {
        return Err(ApiError::EmptyBody);
    }
    Ok(upload)
}

async fn multipart_parts(request: Request, limit: usize) -> Result<Upload, ApiError> {
    let mut form = Multipart::from_request(request, &())
        .await
        .map_err(|e| ApiError::InvalidMultipart(e.body_text()))?;
    let field_error = |e: axum::extract::multipart::MultipartError| match e.status() {
        StatusCode::PAYLOAD_TOO_LARGE => ApiError::BodyTooLarge { limit },
        _ => ApiError::InvalidMultipart(e.body_text()),
    };
    let (mut image, mut depth, mut camera) = (None, None, None);
    while let Some(field) = form.next_field().await.map_err(field_error)? {
        let slot = match field.name() {
            Some("image") => &mut image,
            Some("depth") => &mut depth,
            Some("camera") => &mut camera,
            other => {
                return Err(ApiError::InvalidMultipart(format!(
                    "unknown field {:?}: the fields are image, depth and camera",
                    clip(other.unwrap_or_default())
                )))
            }
        };
        if slot.is_some() {
            return Err(ApiError::InvalidMultipart(format!(
                "the field {:?} appears twice",
                field.name().unwrap_or_default()
            )));
        }
        let allowed = match field.name() {
            Some("camera") => true,
            Some("depth") => is_raw_image(field.content_type()) || is_tiff(field.content_type()),
            _ => is_raw_image(field.content_type()),
        };
        if !allowed {
            return Err(ApiError::UnsupportedMediaType(clip(
                field.content_type().unwrap_or_default(),
            )));
        }
        *slot = Some(field.bytes().await.map_err(field_error)?);
    }
    let image = image.ok_or(ApiError::MissingImage)?;
    Ok(Upload { image, depth, camera })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::Roi;

    fn query(q: &str) -> Result<DetectOptions, ApiError> {
        GraspQuery::from_uri(&format!("/v1/grasps?{q}").parse().unwrap())?.options(&[1.0])
    }

    #[test]
    fn query_values_are_parsed_and_checked() {
        let o = query("top_k=3&min_confidence=0.5&roi=10,20,300,200&base=12.5").unwrap();
        assert_eq!((o.top_k, o.min_confidence, o.base), (3, 0.5, Some(12.5)));
        assert_eq!(o.roi, Some(Roi { x: 10, y: 20, w: 300, h: 200 }));
        assert_eq!(query("").unwrap(), DetectOptions::default());
        for bad in [
            "top_k=0",
            "top_k=abc",
            "top_k=101",
            "min_confidence=2",
            "min_confidence=nan",
            "base=-1",
            "roi=1,2,3",
            "topk=3",
        ] {
            let e = query(bad).unwrap_err();
            assert_eq!(e.code(), "invalid_query", "{bad}: {e}");
        }
        assert!(query("top_k=abc").unwrap_err().to_string().contains("top_k"));
    }

    #[test]
    fn scales_auto_and_roi_from_depth() {
        assert_eq!(query("scales=auto").unwrap().scales, vec![1.0, 0.67]);
        assert_eq!(query("scales=1,0.75,0.5").unwrap().scales, vec![1.0, 0.75, 0.5]);
        let q =
            |s: &str| GraspQuery::from_uri(&format!("/v1/grasps?{s}").parse().unwrap()).unwrap();
        // The service's default applies where the query names no scales.
        assert_eq!(q("").options(&[1.0, 0.67]).unwrap().scales, vec![1.0, 0.67]);
        for bad in ["scales=automatic", "scales=", "scales=1,,2", "scales=9", "scales=1,1,1,1,1"] {
            let e = query(bad).unwrap_err();
            assert_eq!(e.code(), "invalid_query", "{bad}: {e}");
            assert!(e.to_string().contains("scale"), "{bad}: {e}");
        }
        assert!(query("scales=auto2").unwrap_err().to_string().contains("\"auto\""));
        let depth = q("roi=auto-depth");
        assert!(depth.roi_from_depth().unwrap());
        assert_eq!(depth.options(&[1.0]).unwrap().roi, None);
        assert!(!q("roi=1,2,3,4").roi_from_depth().unwrap());
        let e = q("roi=auto").options(&[1.0]).unwrap_err();
        assert_eq!(e.code(), "invalid_query");
        assert!(e.to_string().contains("auto-depth"), "{e}");
    }

    #[test]
    fn content_types_pick_the_body_kind() {
        let kind = |t: &str| {
            let mut h = HeaderMap::new();
            h.insert(header::CONTENT_TYPE, t.parse().unwrap());
            body_kind(&h).map_err(|e| e.code())
        };
        assert_eq!(kind("image/png"), Ok(BodyKind::Raw));
        assert_eq!(kind("IMAGE/JPEG; q=1"), Ok(BodyKind::Raw));
        assert_eq!(kind("multipart/form-data; boundary=x"), Ok(BodyKind::Multipart));
        assert_eq!(kind("text/plain"), Err("unsupported_media_type"));
        assert_eq!(
            body_kind(&HeaderMap::new()).map_err(|e| e.code()),
            Err("unsupported_media_type")
        );
    }
}
