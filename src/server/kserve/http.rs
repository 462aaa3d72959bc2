//! The v2 protocol over HTTP/REST: health, metadata and inference handlers under `/v2`. An
//! inference body is JSON, or with the binary tensor extension a JSON header of
//! `Inference-Header-Content-Length` bytes followed by the tensors' bytes (as Triton's
//! `tritonclient.http` sends them); outputs come back as JSON data, or in a binary part when
//! asked for with `binary_data` (per output) or `binary_data_output` (request).

use std::time::Instant;

use axum::body::Bytes;
use axum::extract::{FromRequest, Path, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::{Map, Value};

use super::error::KserveError;
use super::infer::{
    infer as run_infer, InferAnswer, InferCall, Input, InputData, OutputData, Param,
};
use super::tensor::{header_length, split_body, HEADER_CONTENT_LENGTH};
use super::{is_ready, model_metadata as metadata_of, resolve, server_metadata as server_json};
use crate::api::kserve::{
    V2DataJson, V2InferRequestJson, V2InferResponseJson, V2LiveJson, V2ModelMetadataJson,
    V2OutputJson, V2ReadyJson, V2ServerMetadataJson,
};
use crate::server::input::{buffer_error, check_declared_length};
use crate::server::state::AppState;

/// `GET /v2/health/live`.
pub async fn live() -> Json<V2LiveJson> {
    Json(V2LiveJson { live: true })
}

fn ready_answer(ready: bool) -> (StatusCode, Json<V2ReadyJson>) {
    let status = if ready { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (status, Json(V2ReadyJson { ready }))
}

/// `GET /v2/health/ready`: 200 once the model is warmed up, 503 while loading or draining.
pub async fn ready(State(state): State<AppState>) -> (StatusCode, Json<V2ReadyJson>) {
    ready_answer(is_ready(&state))
}

/// `GET /v2`.
pub async fn server_metadata() -> Json<V2ServerMetadataJson> {
    Json(server_json())
}

/// `GET /v2/models/{name}`.
pub async fn model_metadata(
    State(state): State<AppState>,
    Path(name): Path<String>,
) -> Result<Json<V2ModelMetadataJson>, KserveError> {
    resolve(&state, &name, None)?;
    Ok(Json(metadata_of(&name)))
}

/// `GET /v2/models/{name}/versions/{version}`.
pub async fn model_metadata_version(
    State(state): State<AppState>,
    Path((name, version)): Path<(String, String)>,
) -> Result<Json<V2ModelMetadataJson>, KserveError> {
    resolve(&state, &name, Some(&version))?;
    Ok(Json(metadata_of(&name)))
}

/// `GET /v2/models/{name}/ready`: 200 when ready, 503 when not, 404 for another model.
pub async fn model_ready(
    State(state): State<AppState>,
    Path(name): Path<String>,
) -> Result<(StatusCode, Json<V2ReadyJson>), KserveError> {
    resolve(&state, &name, None)?;
    Ok(ready_answer(is_ready(&state)))
}

/// `GET /v2/models/{name}/versions/{version}/ready`.
pub async fn model_ready_version(
    State(state): State<AppState>,
    Path((name, version)): Path<(String, String)>,
) -> Result<(StatusCode, Json<V2ReadyJson>), KserveError> {
    resolve(&state, &name, Some(&version))?;
    Ok(ready_answer(is_ready(&state)))
}

/// `POST /v2/models/{name}/infer`.
pub async fn infer(
    State(state): State<AppState>,
    Path(name): Path<String>,
    request: Request,
) -> Result<Response, KserveError> {
    infer_http(&state, name, None, request).await
}

/// `POST /v2/models/{name}/versions/{version}/infer`.
pub async fn infer_version(
    State(state): State<AppState>,
    Path((name, version)): Path<(String, String)>,
    request: Request,
) -> Result<Response, KserveError> {
    infer_http(&state, name, Some(version), request).await
}

async fn infer_http(
    state: &AppState,
    name: String,
    version: Option<String>,
    request: Request,
) -> Result<Response, KserveError> {
    let started = Instant::now();
    resolve(state, &name, version.as_deref())?;
    state.pool()?;
    let _admitted = state.admit()?;
    let limit = state.config().max_body_bytes;
    check_declared_length(request.headers(), limit)?;
    let json_len = match request.headers().get(HEADER_CONTENT_LENGTH) {
        Some(v) => Some(header_length(v.as_bytes())?),
        None => None,
    };
    let body = Bytes::from_request(request, &()).await.map_err(|r| buffer_error(r, limit))?;
    let (json, binary) = match json_len {
        Some(n) => split_body(body, n)?,
        None => (body, Bytes::new()),
    };
    let parsed: V2InferRequestJson = serde_json::from_slice(&json).map_err(|e| {
        KserveError::invalid(format!("the inference request is not the protocol's JSON: {e}"))
    })?;
    let (call, binary_outputs) = call_of(parsed, binary, name)?;
    let answer = run_infer(state, call, started).await?;
    Ok(response(answer, &binary_outputs))
}

fn param_of(name: &str, value: Value) -> Result<Param, KserveError> {
    let bad = || {
        KserveError::invalid(format!(
            "parameter {name} must be a number, a string or a list of numbers"
        ))
    };
    Ok(match value {
        Value::Bool(b) => Param::Bool(b),
        Value::String(s) => Param::Str(s),
        Value::Number(n) => match (n.as_i64(), n.as_u64(), n.as_f64()) {
            (Some(i), _, _) => Param::Int(i),
            (None, Some(u), _) => Param::Uint(u),
            (None, None, Some(f)) => Param::Double(f),
            _ => return Err(bad()),
        },
        Value::Array(items) => {
            Param::List(items.iter().map(Value::as_f64).collect::<Option<_>>().ok_or_else(bad)?)
        }
        _ => return Err(bad()),
    })
}

fn flag(parameters: &Map<String, Value>, key: &str) -> Result<Option<bool>, KserveError> {
    match parameters.get(key) {
        None => Ok(None),
        Some(Value::Bool(b)) => Ok(Some(*b)),
        Some(_) => Err(KserveError::invalid(format!("parameter {key} must be true or false"))),
    }
}

/// Every leaf of a (nested) JSON array, row-major.
fn leaves(value: &Value, out: &mut Vec<Value>) {
    match value {
        Value::Array(items) => items.iter().for_each(|v| leaves(v, out)),
        other => out.push(other.clone()),
    }
}

fn json_data(name: &str, datatype: &str, data: &Value) -> Result<InputData, KserveError> {
    let mut flat = Vec::new();
    leaves(data, &mut flat);
    match datatype {
        "BYTES" => flat
            .into_iter()
            .map(|v| match v {
                Value::String(s) => Ok(Bytes::from(s)),
                _ => Err(KserveError::invalid(format!(
                    "input {name:?} is BYTES: its data must be strings (send an image in the binary part)"
                ))),
            })
            .collect::<Result<_, _>>()
            .map(InputData::Bytes),
        "UINT8" => flat
            .iter()
            .map(|v| v.as_u64().and_then(|n| u8::try_from(n).ok()))
            .collect::<Option<Vec<u8>>>()
            .map(InputData::Uint8)
            .ok_or_else(|| {
                KserveError::invalid(format!(
                    "input {name:?} is UINT8: its data must be integers from 0 to 255"
                ))
            }),
        // `infer::image` names the datatypes it takes.
        _ => Ok(InputData::Missing),
    }
}

/// The protocol-neutral call of a parsed request and its binary part; also which outputs go in
/// the answer's binary part.
fn call_of(
    request: V2InferRequestJson,
    binary: Bytes,
    model_name: String,
) -> Result<(InferCall, Vec<(String, bool)>), KserveError> {
    let mut parameters = request.parameters;
    let binary_default = flag(&parameters, "binary_data_output")?.unwrap_or(false);
    parameters.remove("binary_data_output");
    let parameters = parameters
        .into_iter()
        .map(|(k, v)| param_of(&k, v).map(|p| (k, p)))
        .collect::<Result<Vec<_>, _>>()?;
    let mut offset = 0usize;
    let mut inputs = Vec::with_capacity(request.inputs.len());
    for input in request.inputs {
        let data = match input.parameters.get("binary_data_size") {
            Some(size) => {
                let size =
                    size.as_u64().and_then(|s| usize::try_from(s).ok()).ok_or_else(|| {
                        KserveError::invalid(format!(
                            "input {:?}: binary_data_size must be a byte count",
                            input.name
                        ))
                    })?;
                let left = binary.len() - offset;
                if size > left {
                    return Err(KserveError::invalid(format!(
                        "the binary part is truncated: input {:?} has binary_data_size {size} but only {left} byte(s) are left",
                        input.name
                    )));
                }
                offset += size;
                InputData::Raw(binary.slice(offset - size..offset))
            }
            None => match &input.data {
                Some(data) => json_data(&input.name, &input.datatype, data)?,
                None => InputData::Missing,
            },
        };
        inputs.push(Input { name: input.name, datatype: input.datatype, shape: input.shape, data });
    }
    if offset != binary.len() {
        return Err(KserveError::invalid(format!(
            "the binary part has {} byte(s) that no input's binary_data_size accounts for",
            binary.len() - offset
        )));
    }
    let mut outputs = Vec::new();
    let mut binary_outputs = Vec::new();
    for output in request.outputs.unwrap_or_default() {
        let binary = flag(&output.parameters, "binary_data")?.unwrap_or(binary_default);
        binary_outputs.push((output.name.clone(), binary));
        outputs.push(output.name);
    }
    if outputs.is_empty() {
        binary_outputs.push((String::new(), binary_default));
    }
    let call = InferCall { model_name, id: request.id, parameters, inputs, outputs };
    Ok((call, binary_outputs))
}

/// Whether output `name` goes in the binary part (an entry with an empty name: every output).
fn is_binary(binary_outputs: &[(String, bool)], name: &str) -> bool {
    binary_outputs.iter().any(|(n, b)| *b && (n == name || n.is_empty()))
}

fn response(answer: InferAnswer, binary_outputs: &[(String, bool)]) -> Response {
    let mut binary = Vec::new();
    let outputs = answer
        .outputs
        .into_iter()
        .map(|o| {
            let name = o.kind.name();
            let (parameters, data) = if is_binary(binary_outputs, name) {
                let raw = o.data.raw();
                let mut p = Map::new();
                p.insert("binary_data_size".into(), Value::from(raw.len()));
                binary.extend_from_slice(&raw);
                (Some(p), None)
            } else {
                let data = match o.data {
                    OutputData::Fp32(v) => V2DataJson::Fp32(v),
                    OutputData::Bytes(e) => V2DataJson::Strings(
                        e.iter().map(|b| String::from_utf8_lossy(b).into_owned()).collect(),
                    ),
                };
                (None, Some(data))
            };
            V2OutputJson {
                name: name.into(),
                datatype: o.kind.datatype().into(),
                shape: o.shape,
                parameters,
                data,
            }
        })
        .collect();
    let json = V2InferResponseJson {
        model_name: answer.model_name,
        model_version: answer.model_version.into(),
        id: answer.id,
        outputs,
    };
    if binary.is_empty() && !binary_outputs.iter().any(|(_, b)| *b) {
        return Json(json).into_response();
    }
    // Serialising these plain types cannot fail.
    let mut body = serde_json::to_vec(&json).unwrap_or_default();
    let json_len = body.len();
    body.extend_from_slice(&binary);
    let mut response = ([(header::CONTENT_TYPE, "application/octet-stream")], body).into_response();
    response.headers_mut().insert(HEADER_CONTENT_LENGTH, HeaderValue::from(json_len));
    response
}
