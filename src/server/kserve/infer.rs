//! One v2 inference, whatever its transport: the request in a protocol-neutral form
//! ([`InferCall`], made by `http` and `grpc`), checked into a grasp job (the input tensor into
//! an image, the request parameters into [`DetectOptions`] through [`GraspQuery`], so the same
//! checks and messages as `/v1/grasps`), run on the shared path ([`run_job`]), and its answer
//! as output tensors.

use std::time::Instant;

use axum::body::Bytes;
use image::RgbImage;

use super::error::KserveError;
use super::tensor::{bytes_elements, encode_bytes_elements, encode_fp32};
use super::{INPUT_NAME, MODEL_VERSION};
use crate::api::DetectionJson;
use crate::grasp::{DetectOptions, ImageError, ImageLimits};
use crate::server::handlers::run_job;
use crate::server::input::GraspQuery;
use crate::server::state::AppState;
use crate::server::worker::{Job, JobImage, Output};

/// The request parameters that set detection options (as the `/v1/grasps` query does).
pub const OPTION_PARAMETERS: [&str; 5] = ["top_k", "min_confidence", "roi", "base", "scales"];

/// A parameter value, as either transport carries it.
#[derive(Clone, Debug, PartialEq)]
pub enum Param {
    /// A boolean.
    Bool(bool),
    /// A signed integer.
    Int(i64),
    /// An unsigned integer.
    Uint(u64),
    /// A floating-point number.
    Double(f64),
    /// A string.
    Str(String),
    /// A list of numbers (JSON only: `roi` as `[x, y, w, h]`, `scales`).
    List(Vec<f64>),
}

/// An input tensor's elements.
#[derive(Debug)]
pub enum InputData {
    /// The raw form (HTTP binary part, gRPC `raw_input_contents`).
    Raw(Bytes),
    /// BYTES elements (JSON strings, gRPC `bytes_contents`).
    Bytes(Vec<Bytes>),
    /// UINT8 elements (JSON numbers, gRPC `uint_contents`), already checked to fit a byte.
    Uint8(Vec<u8>),
    /// No elements were sent.
    Missing,
}

/// An input tensor.
#[derive(Debug)]
pub struct Input {
    /// Its name.
    pub name: String,
    /// Its protocol datatype.
    pub datatype: String,
    /// Its shape.
    pub shape: Vec<i64>,
    /// Its elements.
    pub data: InputData,
}

/// One inference request, transport aside.
#[derive(Debug)]
pub struct InferCall {
    /// The model's name as asked (already resolved).
    pub model_name: String,
    /// The request id, echoed.
    pub id: Option<String>,
    /// Request parameters (the transport's own, like `binary_data_output`, taken out).
    pub parameters: Vec<(String, Param)>,
    /// The inputs.
    pub inputs: Vec<Input>,
    /// Outputs asked for by name (empty: the default ones).
    pub outputs: Vec<String>,
}

/// An output of the model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputKind {
    /// `grasps` FP32 [N, 6]: x, y, theta, w, d, confidence.
    Grasps,
    /// `fingers` FP32 [N, 3, 2]: apex, base finger 1, base finger 2, each (x, y).
    Fingers,
    /// `detection_json` BYTES [1]: the `/v1/grasps` JSON answer.
    DetectionJson,
}

impl OutputKind {
    /// Every output, in the model metadata's order.
    pub const ALL: [OutputKind; 3] =
        [OutputKind::Grasps, OutputKind::Fingers, OutputKind::DetectionJson];

    /// The outputs answered when none are asked for.
    pub const DEFAULT: [OutputKind; 2] = [OutputKind::Grasps, OutputKind::Fingers];

    /// The tensor name.
    pub fn name(self) -> &'static str {
        match self {
            OutputKind::Grasps => "grasps",
            OutputKind::Fingers => "fingers",
            OutputKind::DetectionJson => "detection_json",
        }
    }

    /// The protocol datatype.
    pub fn datatype(self) -> &'static str {
        match self {
            OutputKind::Grasps | OutputKind::Fingers => "FP32",
            OutputKind::DetectionJson => "BYTES",
        }
    }

    /// The metadata shape (-1: the number of grasps).
    pub fn shape(self) -> Vec<i64> {
        match self {
            OutputKind::Grasps => vec![-1, 6],
            OutputKind::Fingers => vec![-1, 3, 2],
            OutputKind::DetectionJson => vec![1],
        }
    }

    fn by_name(name: &str) -> Result<Self, KserveError> {
        Self::ALL.into_iter().find(|k| k.name() == name).ok_or_else(|| {
            KserveError::invalid(format!(
                "unknown output {name:?}: the outputs are grasps, fingers and detection_json"
            ))
        })
    }
}

/// An output tensor's elements.
#[derive(Debug, PartialEq)]
pub enum OutputData {
    /// FP32, flat row-major.
    Fp32(Vec<f32>),
    /// BYTES elements.
    Bytes(Vec<Vec<u8>>),
}

impl OutputData {
    /// The raw form (little-endian; BYTES length-prefixed).
    pub fn raw(&self) -> Vec<u8> {
        match self {
            OutputData::Fp32(v) => encode_fp32(v),
            OutputData::Bytes(e) => encode_bytes_elements(e),
        }
    }
}

/// An output tensor of an answer.
#[derive(Debug)]
pub struct OutputTensor {
    /// Which output.
    pub kind: OutputKind,
    /// Its shape.
    pub shape: Vec<i64>,
    /// Its elements.
    pub data: OutputData,
}

/// The answer to an [`InferCall`].
#[derive(Debug)]
pub struct InferAnswer {
    /// The model's name as asked.
    pub model_name: String,
    /// The version that ran.
    pub model_version: &'static str,
    /// The request's id.
    pub id: Option<String>,
    /// The outputs, in the order asked for.
    pub outputs: Vec<OutputTensor>,
}

fn param_text(name: &str, value: &Param) -> Result<String, KserveError> {
    let list = |v: &[f64]| v.iter().map(f64::to_string).collect::<Vec<_>>().join(",");
    match value {
        Param::Int(v) => Ok(v.to_string()),
        Param::Uint(v) => Ok(v.to_string()),
        Param::Double(v) => Ok(v.to_string()),
        Param::Str(v) => Ok(v.clone()),
        Param::List(v) => Ok(list(v)),
        Param::Bool(_) => Err(KserveError::invalid(format!(
            "parameter {name} must be a number or a string, not a boolean"
        ))),
    }
}

/// The detection options of the request parameters, with `/v1/grasps`'s checks and messages.
pub fn options(
    parameters: &[(String, Param)],
    default_scales: &[f32],
) -> Result<DetectOptions, KserveError> {
    let mut query = GraspQuery::default();
    for (name, value) in parameters {
        let slot = match name.as_str() {
            "top_k" => &mut query.top_k,
            "min_confidence" => &mut query.min_confidence,
            "roi" => &mut query.roi,
            "base" => &mut query.base,
            "scales" => &mut query.scales,
            other => {
                return Err(KserveError::invalid(format!(
                    "unknown parameter {:?}: the parameters are {}",
                    other.chars().take(64).collect::<String>(),
                    OPTION_PARAMETERS.join(", ")
                )))
            }
        };
        if slot.is_some() {
            return Err(KserveError::invalid(format!("parameter {name} is given twice")));
        }
        *slot = Some(param_text(name, value)?);
    }
    Ok(query.options(default_scales)?)
}

fn dims(shape: &[i64]) -> Result<Vec<u64>, KserveError> {
    shape.iter().map(|&d| u64::try_from(d)).collect::<Result<_, _>>().map_err(|_| {
        KserveError::invalid(format!(
            "input {INPUT_NAME:?}: shape {shape:?} has a negative dimension"
        ))
    })
}

/// The image of the request's one input.
pub fn image(inputs: Vec<Input>, limits: &ImageLimits) -> Result<JobImage, KserveError> {
    let usage =
        "send one input \"image\": BYTES [1] (a PNG or JPEG file) or UINT8 [H, W, 3] (RGB pixels)";
    let mut inputs = inputs.into_iter();
    let (Some(input), None) = (inputs.next(), inputs.next()) else {
        return Err(KserveError::invalid(format!("the request needs exactly one input: {usage}")));
    };
    if input.name != INPUT_NAME {
        return Err(KserveError::invalid(format!(
            "unknown input {:?}: {usage}",
            input.name.chars().take(64).collect::<String>()
        )));
    }
    let shape = dims(&input.shape)?;
    match input.datatype.as_str() {
        "BYTES" => {
            if shape.is_empty() || shape.len() > 2 || shape.iter().any(|&d| d != 1) {
                return Err(KserveError::invalid(format!(
                    "input \"image\" (BYTES) holds one encoded image: shape [1], not {:?}",
                    input.shape
                )));
            }
            let mut elements =
                match input.data {
                    InputData::Raw(raw) => bytes_elements(&raw, "input \"image\"")?,
                    InputData::Bytes(e) => e,
                    InputData::Uint8(_) => return Err(KserveError::invalid(
                        "input \"image\" is BYTES but its data are numbers: send the file's bytes",
                    )),
                    InputData::Missing => return Err(missing_data()),
                };
            if elements.len() != 1 {
                return Err(KserveError::invalid(format!(
                    "input \"image\" (BYTES, shape [1]) must hold one element, not {}",
                    elements.len()
                )));
            }
            Ok(JobImage::Encoded(elements.remove(0)))
        }
        "UINT8" => {
            let (h, w) = match shape[..] {
                [h, w, 3] | [1, h, w, 3] => (h, w),
                _ => {
                    return Err(KserveError::invalid(format!(
                        "input \"image\" (UINT8) holds RGB pixels: shape [H, W, 3] or [1, H, W, 3], not {:?}",
                        input.shape
                    )))
                }
            };
            if h == 0 || w == 0 {
                return Err(KserveError::invalid(format!(
                    "input \"image\" has no pixels: shape {:?}",
                    input.shape
                )));
            }
            let pixels = h.saturating_mul(w);
            if pixels > limits.max_pixels || h > u64::from(u32::MAX) || w > u64::from(u32::MAX) {
                let side = |v: u64| u32::try_from(v).unwrap_or(u32::MAX);
                let too_many = ImageError::TooManyPixels {
                    width: side(w),
                    height: side(h),
                    max_pixels: limits.max_pixels,
                };
                return Err(KserveError::Api(too_many.into()));
            }
            let bytes: Vec<u8> =
                match input.data {
                    InputData::Raw(raw) => raw.to_vec(),
                    InputData::Uint8(v) => v,
                    InputData::Bytes(_) => return Err(KserveError::invalid(
                        "input \"image\" is UINT8 but its data are strings: send the pixel values",
                    )),
                    InputData::Missing => return Err(missing_data()),
                };
            let expected = pixels * 3;
            if bytes.len() as u64 != expected {
                return Err(KserveError::invalid(format!(
                    "input \"image\" (UINT8 {:?}) needs {expected} bytes, got {}",
                    input.shape,
                    bytes.len()
                )));
            }
            // The sizes were checked above, so this cannot fail.
            RgbImage::from_raw(w as u32, h as u32, bytes).map(JobImage::Pixels).ok_or_else(|| {
                KserveError::invalid("input \"image\": the pixels do not fit its shape")
            })
        }
        other => Err(KserveError::invalid(format!(
            "input \"image\" has datatype {:?}: {usage}",
            other.chars().take(16).collect::<String>()
        ))),
    }
}

fn missing_data() -> KserveError {
    KserveError::invalid(
        "input \"image\" carries no data: give its \"data\", or its binary part with \"binary_data_size\"",
    )
}

/// The outputs asked for, checked (none: [`OutputKind::DEFAULT`]).
pub fn requested_outputs(names: &[String]) -> Result<Vec<OutputKind>, KserveError> {
    if names.is_empty() {
        return Ok(OutputKind::DEFAULT.to_vec());
    }
    let mut kinds = Vec::with_capacity(names.len());
    for name in names {
        let kind = OutputKind::by_name(name)?;
        if kinds.contains(&kind) {
            return Err(KserveError::invalid(format!("output {name:?} is asked for twice")));
        }
        kinds.push(kind);
    }
    Ok(kinds)
}

/// Runs `call` on the shared grasp path. The caller has resolved the model name and holds an
/// admission permit; `started` is when the request arrived.
pub async fn infer(
    state: &AppState,
    call: InferCall,
    started: Instant,
) -> Result<InferAnswer, KserveError> {
    let options = options(&call.parameters, &state.config().scales)?;
    let kinds = requested_outputs(&call.outputs)?;
    let image = image(call.inputs, &state.config().image_limits)?;
    let job = Job { image, options, output: Output::Grasps, depth: None };
    let result = run_job(state, job, started).await?;
    let detection = &result.detection;
    let n = detection.grasps.len() as i64;
    let outputs = kinds
        .into_iter()
        .map(|kind| {
            let (shape, data) = match kind {
                OutputKind::Grasps => {
                    let values = detection
                        .grasps
                        .iter()
                        .flat_map(|g| [g.x, g.y, g.theta, g.width, g.base, g.confidence])
                        .collect();
                    (vec![n, 6], OutputData::Fp32(values))
                }
                OutputKind::Fingers => {
                    let values = detection
                        .grasps
                        .iter()
                        .flat_map(|g| {
                            let a = g.apex();
                            let [f1, f2] = g.fingers();
                            [a.x, a.y, f1.x, f1.y, f2.x, f2.y]
                        })
                        .collect();
                    (vec![n, 3, 2], OutputData::Fp32(values))
                }
                OutputKind::DetectionJson => {
                    let (model, backend) =
                        state.model().map_or(("", ""), |m| (&m.model_id, &m.backend));
                    let json = serde_json::to_vec(&DetectionJson::new(detection, model, backend))
                        .unwrap_or_default();
                    (vec![1], OutputData::Bytes(vec![json]))
                }
            };
            OutputTensor { kind, shape, data }
        })
        .collect();
    Ok(InferAnswer {
        model_name: call.model_name,
        model_version: MODEL_VERSION,
        id: call.id,
        outputs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(datatype: &str, shape: &[i64], data: InputData) -> Vec<Input> {
        vec![Input { name: "image".into(), datatype: datatype.into(), shape: shape.to_vec(), data }]
    }

    #[test]
    fn parameters_are_checked_like_the_v1_query() {
        let p = |k: &str, v: Param| vec![(k.to_string(), v)];
        let o = options(&p("top_k", Param::Int(3)), &[1.0]).unwrap();
        assert_eq!(o.top_k, 3);
        let o = options(&p("roi", Param::List(vec![1.0, 2.0, 30.0, 40.0])), &[1.0]).unwrap();
        assert_eq!(o.roi.map(|r| (r.x, r.y, r.w, r.h)), Some((1, 2, 30, 40)));
        assert_eq!(
            options(&p("min_confidence", Param::Double(0.25)), &[1.0]).unwrap().min_confidence,
            0.25
        );
        for (k, v) in [
            ("top_k", Param::Int(0)),
            ("top_k", Param::Str("abc".into())),
            ("min_confidence", Param::Double(2.0)),
            ("base", Param::Bool(true)),
            ("topk", Param::Int(3)),
        ] {
            assert!(options(&p(k, v.clone()), &[1.0]).is_err(), "{k} {v:?}");
        }
        let e = options(&p("top_k", Param::Int(0)), &[1.0]).unwrap_err();
        assert_eq!(e.code(), "invalid_query");
        assert!(e.to_string().contains("top_k"));
    }

    #[test]
    fn the_input_must_be_one_image_tensor() {
        let limits = ImageLimits::default();
        let ok = image(input("UINT8", &[2, 3, 3], InputData::Uint8(vec![9; 18])), &limits).unwrap();
        assert!(matches!(ok, JobImage::Pixels(ref i) if i.dimensions() == (3, 2)));
        let bytes =
            image(input("BYTES", &[1], InputData::Bytes(vec![Bytes::from_static(b"x")])), &limits);
        assert!(matches!(bytes, Ok(JobImage::Encoded(_))));
        let bad = [
            input("UINT8", &[2, 3, 3], InputData::Uint8(vec![9; 17])),
            input("UINT8", &[2, 3], InputData::Uint8(vec![9; 6])),
            input("UINT8", &[0, 3, 3], InputData::Uint8(vec![])),
            input("UINT8", &[-1, 3, 3], InputData::Uint8(vec![])),
            input("FP32", &[2, 3, 3], InputData::Raw(Bytes::new())),
            input("BYTES", &[2], InputData::Bytes(vec![Bytes::new(), Bytes::new()])),
            input("BYTES", &[1], InputData::Missing),
            input("BYTES", &[1], InputData::Raw(Bytes::from_static(&[9, 0, 0, 0, 1]))),
            Vec::new(),
        ];
        for inputs in bad {
            let e = image(inputs, &limits).unwrap_err();
            assert_eq!(e.status().as_u16(), 400, "{e}");
        }
        let big = image(input("UINT8", &[10_000, 10_000, 3], InputData::Missing), &limits);
        assert_eq!(big.unwrap_err().status().as_u16(), 413);
        let mut named = input("BYTES", &[1], InputData::Missing);
        named[0].name = "input".into();
        assert!(image(named, &limits).unwrap_err().to_string().contains("unknown input"));
    }

    #[test]
    fn outputs_are_checked() {
        assert_eq!(requested_outputs(&[]).unwrap(), OutputKind::DEFAULT.to_vec());
        let names = ["detection_json".to_string(), "grasps".to_string()];
        assert_eq!(
            requested_outputs(&names).unwrap(),
            vec![OutputKind::DetectionJson, OutputKind::Grasps]
        );
        assert!(requested_outputs(&["nope".to_string()]).is_err());
        assert!(requested_outputs(&["grasps".to_string(), "grasps".to_string()]).is_err());
    }
}
