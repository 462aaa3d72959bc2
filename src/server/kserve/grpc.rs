//! The v2 protocol over gRPC: `inference.GRPCInferenceService` (messages of
//! `proto/grpc_predict_v2.proto`, compiled by build.rs) served with tonic on its own listener
//! (`--grpc-addr`). It shares the HTTP side's state: the same worker pool, admission limit,
//! request timeout (also on the whole call) and body limit (as the largest message), request
//! metrics (route `/inference.GRPCInferenceService/<Rpc>`), and drain: it stops taking calls
//! when the service drains (after the drain delay) or fails, and lets calls in progress finish.

use std::time::{Duration, Instant};

use tokio::net::TcpListener;
use tonic::transport::server::TcpIncoming;
use tonic::{Code, Request, Response, Status};

use super::error::KserveError;
use super::infer::{infer as run_infer, InferCall, Input, InputData, Param};
use super::{is_ready, model_metadata, resolve, server_metadata};
use crate::server::auth::bearer_token;
use crate::server::state::{AppState, Phase};

/// The generated messages, server and client of `proto/grpc_predict_v2.proto`.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod proto {
    tonic::include_proto!("inference");
}

use proto::grpc_inference_service_server::{GrpcInferenceService, GrpcInferenceServiceServer};
use proto::infer_parameter::ParameterChoice;
use proto::model_infer_response::InferOutputTensor;
use proto::model_metadata_response::TensorMetadata;
use proto::{
    ModelInferRequest, ModelInferResponse, ModelMetadataRequest, ModelMetadataResponse,
    ModelReadyRequest, ModelReadyResponse, ServerLiveRequest, ServerLiveResponse,
    ServerMetadataRequest, ServerMetadataResponse, ServerReadyRequest, ServerReadyResponse,
};

/// The gRPC status of a v2 error (503s carry a `retry-after` metadata entry).
pub fn status_of(e: &KserveError, retry_after_s: u64) -> Status {
    let code = match e.status().as_u16() {
        400 | 413 | 415 | 422 => Code::InvalidArgument,
        404 => Code::NotFound,
        408 => Code::DeadlineExceeded,
        503 => Code::Unavailable,
        _ => Code::Internal,
    };
    let mut status = Status::new(code, e.to_string());
    if code == Code::Unavailable {
        if let Ok(v) = retry_after_s.to_string().parse() {
            status.metadata_mut().insert("retry-after", v);
        }
    }
    status
}

/// The service; cheap to clone.
#[derive(Clone)]
pub struct Service {
    state: AppState,
}

impl Service {
    /// Runs `call` and records it as a request of `rpc`.
    async fn counted<T>(
        &self,
        rpc: &str,
        call: impl std::future::Future<Output = Result<T, KserveError>>,
    ) -> Result<Response<T>, Status> {
        let _in_flight = self.state.metrics().start_request();
        let start = Instant::now();
        let result = call.await;
        let status = result.as_ref().map_or_else(|e| e.status().as_u16(), |_| 200);
        let route = format!("/inference.GRPCInferenceService/{rpc}");
        self.state.metrics().record_request(&route, "POST", status, start.elapsed().as_secs_f64());
        result.map(Response::new).map_err(|e| {
            tracing::info!(rpc, status, code = e.code(), message = %e, "gRPC call refused");
            status_of(&e, self.state.config().retry_after_s)
        })
    }
}

fn param_of(p: proto::InferParameter) -> Param {
    match p.parameter_choice {
        Some(ParameterChoice::BoolParam(b)) => Param::Bool(b),
        Some(ParameterChoice::Int64Param(i)) => Param::Int(i),
        Some(ParameterChoice::Uint64Param(u)) => Param::Uint(u),
        Some(ParameterChoice::DoubleParam(d)) => Param::Double(d),
        Some(ParameterChoice::StringParam(s)) => Param::Str(s),
        None => Param::Str(String::new()),
    }
}

/// The protocol-neutral call of a gRPC request.
fn call_of(request: ModelInferRequest) -> Result<InferCall, KserveError> {
    let raw = request.raw_input_contents;
    if !raw.is_empty() && raw.len() != request.inputs.len() {
        return Err(KserveError::invalid(format!(
            "raw_input_contents has {} entries for {} inputs: give one per input",
            raw.len(),
            request.inputs.len()
        )));
    }
    let mut raw = raw.into_iter();
    let mut inputs = Vec::with_capacity(request.inputs.len());
    for input in request.inputs {
        let data = match (raw.next(), input.contents) {
            (Some(bytes), _) => InputData::Raw(bytes),
            (None, Some(c)) if input.datatype == "BYTES" => {
                InputData::Bytes(c.bytes_contents.into_iter().map(Into::into).collect())
            }
            (None, Some(c)) if input.datatype == "UINT8" => c
                .uint_contents
                .iter()
                .map(|&v| u8::try_from(v).ok())
                .collect::<Option<Vec<u8>>>()
                .map(InputData::Uint8)
                .ok_or_else(|| {
                    KserveError::invalid(format!(
                        "input {:?} is UINT8: its uint_contents must be from 0 to 255",
                        input.name
                    ))
                })?,
            _ => InputData::Missing,
        };
        inputs.push(Input { name: input.name, datatype: input.datatype, shape: input.shape, data });
    }
    let mut parameters: Vec<(String, Param)> =
        request.parameters.into_iter().map(|(k, v)| (k, param_of(v))).collect();
    parameters.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(InferCall {
        model_name: request.model_name,
        id: (!request.id.is_empty()).then_some(request.id),
        parameters,
        inputs,
        outputs: request.outputs.into_iter().map(|o| o.name).collect(),
    })
}

fn metadata_of(name: &str) -> ModelMetadataResponse {
    let json = model_metadata(name);
    let tensors = |t: Vec<crate::api::kserve::V2TensorMetadataJson>| {
        t.into_iter()
            .map(|t| TensorMetadata { name: t.name, datatype: t.datatype, shape: t.shape })
            .collect()
    };
    ModelMetadataResponse {
        name: json.name,
        versions: json.versions,
        platform: json.platform,
        inputs: tensors(json.inputs),
        outputs: tensors(json.outputs),
    }
}

#[tonic::async_trait]
impl GrpcInferenceService for Service {
    async fn server_live(
        &self,
        _: Request<ServerLiveRequest>,
    ) -> Result<Response<ServerLiveResponse>, Status> {
        self.counted("ServerLive", async { Ok(ServerLiveResponse { live: true }) }).await
    }

    async fn server_ready(
        &self,
        _: Request<ServerReadyRequest>,
    ) -> Result<Response<ServerReadyResponse>, Status> {
        let ready = is_ready(&self.state);
        self.counted("ServerReady", async { Ok(ServerReadyResponse { ready }) }).await
    }

    async fn model_ready(
        &self,
        request: Request<ModelReadyRequest>,
    ) -> Result<Response<ModelReadyResponse>, Status> {
        let r = request.into_inner();
        self.counted("ModelReady", async {
            resolve(&self.state, &r.name, Some(&r.version))?;
            Ok(ModelReadyResponse { ready: is_ready(&self.state) })
        })
        .await
    }

    async fn server_metadata(
        &self,
        _: Request<ServerMetadataRequest>,
    ) -> Result<Response<ServerMetadataResponse>, Status> {
        self.counted("ServerMetadata", async {
            let m = server_metadata();
            Ok(ServerMetadataResponse {
                name: m.name,
                version: m.version,
                extensions: m.extensions,
            })
        })
        .await
    }

    async fn model_metadata(
        &self,
        request: Request<ModelMetadataRequest>,
    ) -> Result<Response<ModelMetadataResponse>, Status> {
        let r = request.into_inner();
        self.counted("ModelMetadata", async {
            resolve(&self.state, &r.name, Some(&r.version))?;
            Ok(metadata_of(&r.name))
        })
        .await
    }

    async fn model_infer(
        &self,
        request: Request<ModelInferRequest>,
    ) -> Result<Response<ModelInferResponse>, Status> {
        let started = Instant::now();
        let r = request.into_inner();
        let state = &self.state;
        self.counted("ModelInfer", async move {
            resolve(state, &r.model_name, Some(&r.model_version))?;
            state.pool()?;
            let _admitted = state.admit()?;
            let answer = run_infer(state, call_of(r)?, started).await?;
            let mut raw = Vec::with_capacity(answer.outputs.len());
            let outputs = answer
                .outputs
                .into_iter()
                .map(|o| {
                    raw.push(o.data.raw());
                    InferOutputTensor {
                        name: o.kind.name().into(),
                        datatype: o.kind.datatype().into(),
                        shape: o.shape,
                        parameters: Default::default(),
                        contents: None,
                    }
                })
                .collect();
            Ok(ModelInferResponse {
                model_name: answer.model_name,
                model_version: answer.model_version.into(),
                id: answer.id.unwrap_or_default(),
                parameters: Default::default(),
                outputs,
                raw_output_contents: raw,
            })
        })
        .await
    }
}

/// Resolves when the service drains (after its drain delay) or fails to load.
async fn stopped(state: AppState) {
    let mut phase = state.watch_phase();
    loop {
        let now = phase.borrow_and_update().clone();
        match now {
            Phase::Draining => {
                tokio::time::sleep(state.config().drain_delay).await;
                return;
            }
            Phase::Failed(_) => return,
            _ => {}
        }
        if phase.changed().await.is_err() {
            return;
        }
    }
}

/// Serves the gRPC service on `listener` until the service drains or fails; calls in progress
/// finish first.
pub async fn serve(listener: TcpListener, state: AppState) -> Result<(), tonic::transport::Error> {
    let config = state.config();
    let inner = GrpcInferenceServiceServer::new(Service { state: state.clone() })
        .max_decoding_message_size(config.max_body_bytes);
    // With --api-key-file every RPC wants `authorization: Bearer <key>` metadata (the probes
    // are HTTP's /health/*).
    let keys = config.access.api_keys.clone();
    let service = tonic::service::interceptor::InterceptedService::new(
        inner,
        move |request: Request<()>| -> Result<Request<()>, Status> {
            let Some(keys) = &keys else { return Ok(request) };
            let token =
                request.metadata().get("authorization").and_then(|v| bearer_token(v.as_bytes()));
            match token {
                Some(token) if keys.accepts(token) => Ok(request),
                Some(_) => {
                    Err(Status::unauthenticated("the bearer token is not an accepted API key"))
                }
                None => Err(Status::unauthenticated(
                    "this service needs an API key: send metadata authorization: Bearer <key>",
                )),
            }
        },
    );
    // A call that is still arriving when the request timeout (plus the HTTP side's grace) has
    // passed is cut off, as a slow HTTP upload is.
    let timeout = config.request_timeout + Duration::from_secs(1);
    let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
    tonic::transport::Server::builder()
        .timeout(timeout)
        .add_service(service)
        .serve_with_incoming_shutdown(incoming, stopped(state))
        .await
}
