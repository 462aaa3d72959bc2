//! The KServe v2 / Open Inference Protocol (the protocol of Triton, KServe, Seldon MLServer and
//! OpenVINO Model Server) beside the service's own `/v1` API: over HTTP/REST under `/v2`
//! (`http`, with the binary tensor extension of `tensor`) and over gRPC
//! (`inference.GRPCInferenceService` on `--grpc-addr`, `grpc`). Both turn a request into the
//! protocol-neutral [`infer::InferCall`] and run it on the same path as `POST /v1/grasps`
//! (`handlers::run_job`: the worker pool, admission limit, timeout, stage metrics), so they
//! answer the same grasps for the same image.
//!
//! The model answers to its model id and to the aliases [`MODEL_ALIASES`], version
//! [`MODEL_VERSION`]. Input `image`: BYTES [1] (a PNG or JPEG file) or UINT8 [H, W, 3] (RGB
//! pixels, row-major). Outputs: `grasps` FP32 [N, 6] (x, y, theta, w, d, confidence),
//! `fingers` FP32 [N, 3, 2] (apex, base finger 1, base finger 2), and on request
//! `detection_json` BYTES [1] (the `/v1/grasps` JSON). Request parameters `top_k`,
//! `min_confidence`, `roi`, `base`, `scales` are the `/v1/grasps` query's.
//!
//! Dependencies: `kserve` uses the server's state, errors, input checks and `run_job`; nothing
//! else in `server` uses `kserve` except `routes` (its routes) and `Server` (the gRPC listener).

pub mod error;
pub mod grpc;
pub mod http;
pub mod infer;
pub mod tensor;

use axum::routing::{get, post};
use axum::Router;

use self::error::KserveError;
use self::infer::OutputKind;
use crate::api::kserve::{V2ModelMetadataJson, V2ServerMetadataJson, V2TensorMetadataJson};
use crate::server::state::AppState;

/// Names the model answers to besides its model id.
pub const MODEL_ALIASES: [&str; 2] = ["trigrasp", "gnac"];

/// The model's one version.
pub const MODEL_VERSION: &str = "1";

/// The input tensor's name.
pub const INPUT_NAME: &str = "image";

/// The server name of the metadata.
pub const SERVER_NAME: &str = "trigrasp";

/// The platform of the model metadata.
pub const PLATFORM: &str = "trigrasp_gnac";

/// The protocol extensions served.
pub const EXTENSIONS: [&str; 1] = ["binary_tensor_data"];

/// Checks that `name` (and `version`, when given) is this server's model.
pub fn resolve(state: &AppState, name: &str, version: Option<&str>) -> Result<(), KserveError> {
    let model_id = state.model().map(|m| m.model_id.as_str());
    if !MODEL_ALIASES.contains(&name) && model_id != Some(name) {
        let mut served: Vec<String> = MODEL_ALIASES.iter().map(|a| format!("{a:?}")).collect();
        match model_id {
            Some(id) => served.push(format!("{id:?}")),
            None => served.push("(the model id, once loaded)".into()),
        }
        return Err(KserveError::UnknownModel {
            name: name.chars().take(128).collect(),
            served: served.join(", "),
        });
    }
    match version {
        Some(v) if !v.is_empty() && v != MODEL_VERSION => Err(KserveError::UnknownVersion {
            name: name.to_string(),
            version: v.chars().take(64).collect(),
            only: MODEL_VERSION,
        }),
        _ => Ok(()),
    }
}

/// The server metadata (`GET /v2`, `ServerMetadata`).
pub fn server_metadata() -> V2ServerMetadataJson {
    V2ServerMetadataJson {
        name: SERVER_NAME.into(),
        version: env!("CARGO_PKG_VERSION").into(),
        extensions: EXTENSIONS.iter().map(|e| e.to_string()).collect(),
    }
}

/// The model metadata under the name asked for (`GET /v2/models/{name}`, `ModelMetadata`).
pub fn model_metadata(name: &str) -> V2ModelMetadataJson {
    let tensor = |name: &str, datatype: &str, shape: Vec<i64>| V2TensorMetadataJson {
        name: name.into(),
        datatype: datatype.into(),
        shape,
    };
    V2ModelMetadataJson {
        name: name.into(),
        versions: vec![MODEL_VERSION.into()],
        platform: PLATFORM.into(),
        inputs: vec![tensor(INPUT_NAME, "BYTES", vec![1])],
        outputs: OutputKind::ALL
            .iter()
            .map(|k| tensor(k.name(), k.datatype(), k.shape()))
            .collect(),
    }
}

/// Whether the model can infer now (loaded, warmed up, not draining).
pub fn is_ready(state: &AppState) -> bool {
    state.phase() == crate::server::state::Phase::Ready
}

/// The `/v2` routes (the version forms are the ones Triton's client may use).
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/v2", get(http::server_metadata))
        .route("/v2/health/live", get(http::live))
        .route("/v2/health/ready", get(http::ready))
        .route("/v2/models/{name}", get(http::model_metadata))
        .route("/v2/models/{name}/versions/{version}", get(http::model_metadata_version))
        .route("/v2/models/{name}/ready", get(http::model_ready))
        .route("/v2/models/{name}/versions/{version}/ready", get(http::model_ready_version))
        .route("/v2/models/{name}/infer", post(http::infer))
        .route("/v2/models/{name}/versions/{version}/infer", post(http::infer_version))
}
