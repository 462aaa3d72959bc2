//! The JSON bodies of the KServe v2 / Open Inference Protocol's HTTP/REST form (`/v2/...`):
//! health, server and model metadata, the inference request and answer, and the protocol's
//! error shape `{"error": "..."}`. The service's own `/v1` answers are the other modules'.
//! Requests are read into these types first, then checked by `server::kserve`.

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

/// `GET /v2/health/live`.
#[derive(Debug, Serialize)]
pub struct V2LiveJson {
    /// Always true (the process answers).
    pub live: bool,
}

/// `GET /v2/health/ready`, `GET /v2/models/{name}/ready`.
#[derive(Debug, Serialize)]
pub struct V2ReadyJson {
    /// True once the model is loaded and warmed up, false while loading or draining.
    pub ready: bool,
}

/// `GET /v2`: the server's metadata.
#[derive(Debug, Serialize)]
pub struct V2ServerMetadataJson {
    /// The server's name.
    pub name: String,
    /// Its version.
    pub version: String,
    /// The protocol extensions it serves.
    pub extensions: Vec<String>,
}

/// A tensor of the model's metadata.
#[derive(Debug, Serialize)]
pub struct V2TensorMetadataJson {
    /// Tensor name.
    pub name: String,
    /// Protocol datatype (`BYTES`, `UINT8`, `FP32`).
    pub datatype: String,
    /// Shape; -1 for a dimension of any size.
    pub shape: Vec<i64>,
}

/// `GET /v2/models/{name}`: the model's metadata.
#[derive(Debug, Serialize)]
pub struct V2ModelMetadataJson {
    /// The model's name as asked.
    pub name: String,
    /// Its versions.
    pub versions: Vec<String>,
    /// What runs it.
    pub platform: String,
    /// The inputs it takes.
    pub inputs: Vec<V2TensorMetadataJson>,
    /// The outputs it answers with.
    pub outputs: Vec<V2TensorMetadataJson>,
}

/// An input tensor of an inference request.
#[derive(Debug, Deserialize)]
pub struct V2InputJson {
    /// Tensor name.
    pub name: String,
    /// Protocol datatype.
    pub datatype: String,
    /// Shape.
    pub shape: Vec<i64>,
    /// Tensor parameters (`binary_data_size` for the binary extension).
    #[serde(default)]
    pub parameters: Map<String, Value>,
    /// The elements, flat or nested row-major (absent when they are in the binary part).
    pub data: Option<Value>,
}

/// An output an inference request asks for.
#[derive(Debug, Deserialize)]
pub struct V2RequestedOutputJson {
    /// Output name.
    pub name: String,
    /// Output parameters (`binary_data`: answer it in the binary part).
    #[serde(default)]
    pub parameters: Map<String, Value>,
}

/// `POST /v2/models/{name}/infer`: the request (the JSON part, with the binary extension).
#[derive(Debug, Deserialize)]
pub struct V2InferRequestJson {
    /// Request id, echoed in the answer.
    #[serde(default)]
    pub id: Option<String>,
    /// Request parameters: the detection options, `binary_data_output`.
    #[serde(default)]
    pub parameters: Map<String, Value>,
    /// Input tensors.
    pub inputs: Vec<V2InputJson>,
    /// Outputs asked for (absent: the model's default outputs).
    #[serde(default)]
    pub outputs: Option<Vec<V2RequestedOutputJson>>,
}

/// An output tensor of an inference answer.
#[derive(Debug, Serialize)]
pub struct V2OutputJson {
    /// Output name.
    pub name: String,
    /// Protocol datatype.
    pub datatype: String,
    /// Shape.
    pub shape: Vec<i64>,
    /// `binary_data_size` when the elements are in the binary part.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parameters: Option<Map<String, Value>>,
    /// The elements, flat row-major (absent when they are in the binary part).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub data: Option<V2DataJson>,
}

/// An output tensor's elements as JSON data.
#[derive(Debug, Serialize)]
#[serde(untagged)]
pub enum V2DataJson {
    /// FP32 elements, written in f32's shortest form.
    Fp32(Vec<f32>),
    /// BYTES elements as strings.
    Strings(Vec<String>),
}

/// The answer to an inference request.
#[derive(Debug, Serialize)]
pub struct V2InferResponseJson {
    /// The model's name as asked.
    pub model_name: String,
    /// The version that ran.
    pub model_version: String,
    /// The request's id, when it had one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// Output tensors.
    pub outputs: Vec<V2OutputJson>,
}

/// The protocol's error answer.
#[derive(Debug, Serialize)]
pub struct V2ErrorJson {
    /// What went wrong.
    pub error: String,
}
