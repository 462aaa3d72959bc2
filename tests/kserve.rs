//! The KServe v2 / Open Inference Protocol routes, end to end on a loopback server (the small
//! test model on the CPU backend, real Cornell frames): health and metadata, inference with
//! JSON data and with the binary tensor extension (as `tritonclient.http` sends it), BYTES and
//! UINT8 inputs, parameters, the JSON output, every bad request's status and `{"error"}` body,
//! and the same over gRPC with a tonic client. Each inference is checked against
//! `POST /v1/grasps` for the same image.

mod server_common;

use std::net::{SocketAddr, TcpListener};

use serde_json::{json, Value};
use server_common::*;
use trigrasp::server::kserve::grpc::proto::grpc_inference_service_client::GrpcInferenceServiceClient;
use trigrasp::server::kserve::grpc::proto::{
    infer_parameter::ParameterChoice, model_infer_request::InferInputTensor,
    model_infer_request::InferRequestedOutputTensor, InferParameter, ModelInferRequest,
    ModelMetadataRequest, ModelReadyRequest, ServerLiveRequest, ServerMetadataRequest,
    ServerReadyRequest,
};

const INFER: &str = "/v2/models/trigrasp/infer";

/// The grasps of `/v1/grasps` for `png` with `query`, each as [x, y, theta, w, d, confidence].
fn v1_grasps(addr: SocketAddr, png: &[u8], query: &str) -> Vec<[f32; 6]> {
    let answer = post_png(addr, &format!("/v1/grasps?{query}"), png);
    assert_eq!(answer.status, 200, "{}", answer.text());
    let f = |v: &Value| v.as_f64().unwrap() as f32;
    answer.json()["grasps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| {
            [f(&g["x"]), f(&g["y"]), f(&g["theta"]), f(&g["w"]), f(&g["d"]), f(&g["confidence"])]
        })
        .collect()
}

fn rows(values: &[f32]) -> Vec<[f32; 6]> {
    values.chunks(6).map(|c| c.try_into().unwrap()).collect()
}

fn le_f32(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
}

/// A BYTES element in the protocol's raw form.
fn bytes_element(data: &[u8]) -> Vec<u8> {
    let mut out = (data.len() as u32).to_le_bytes().to_vec();
    out.extend_from_slice(data);
    out
}

/// POSTs a binary-extension request: `header` JSON, then `binary`.
fn post_binary(addr: SocketAddr, path: &str, header: &Value, binary: &[u8]) -> Answer {
    let json = serde_json::to_vec(header).unwrap();
    let len = json.len().to_string();
    let mut body = json;
    body.extend_from_slice(binary);
    request(
        addr,
        "POST",
        path,
        &[("Content-Type", "application/octet-stream"), ("Inference-Header-Content-Length", &len)],
        &body,
    )
}

/// The request tritonclient.http sends for one BYTES image, outputs in the binary part.
fn png_request(png: &[u8], parameters: Value) -> (Value, Vec<u8>) {
    let raw = bytes_element(png);
    let header = json!({
        "inputs": [{"name": "image", "datatype": "BYTES", "shape": [1],
                    "parameters": {"binary_data_size": raw.len()}}],
        "outputs": [{"name": "grasps", "parameters": {"binary_data": true}},
                    {"name": "fingers", "parameters": {"binary_data": true}}],
        "parameters": parameters,
    });
    (header, raw)
}

/// The binary outputs of an answer: (JSON part, each output's bytes by name).
fn binary_outputs(answer: &Answer) -> (Value, Vec<(String, Vec<u8>)>) {
    assert_eq!(answer.status, 200, "{}", answer.text());
    let len: usize = answer.header("inference-header-content-length").unwrap().parse().unwrap();
    let json: Value = serde_json::from_slice(&answer.body[..len]).unwrap();
    let mut at = len;
    let mut outputs = Vec::new();
    for o in json["outputs"].as_array().unwrap() {
        let size = o["parameters"]["binary_data_size"].as_u64().unwrap() as usize;
        outputs
            .push((o["name"].as_str().unwrap().to_string(), answer.body[at..at + size].to_vec()));
        at += size;
    }
    assert_eq!(at, answer.body.len(), "the binary part has bytes no output accounts for");
    (json, outputs)
}

/// Checks an error answer: its status, and that its body is exactly `{"error": "<message>"}`;
/// returns the message.
fn v2_error(answer: &Answer, status: u16) -> String {
    assert_eq!(answer.status, status, "{}", answer.text());
    let json = answer.json();
    let object = json.as_object().unwrap_or_else(|| panic!("not an object: {json}"));
    assert_eq!(object.len(), 1, "{json}");
    let message = json["error"].as_str().unwrap_or_else(|| panic!("no error string: {json}"));
    assert!(!message.is_empty());
    message.to_string()
}

#[test]
fn health_and_metadata_routes() {
    let server = TestServer::start(test_config());
    let a = server.addr;
    assert_eq!(get(a, "/v2/health/live").json(), json!({"live": true}));
    let ready = get(a, "/v2/health/ready");
    assert_eq!((ready.status, ready.json()), (200, json!({"ready": true})));
    let meta = get(a, "/v2").json();
    assert_eq!(meta["name"], "trigrasp");
    assert_eq!(meta["extensions"], json!(["binary_tensor_data"]));
    assert_eq!(meta["version"], env!("CARGO_PKG_VERSION"));

    for name in ["trigrasp", "gnac", "golden-mbv2_aspp1246"] {
        let model = get(a, &format!("/v2/models/{name}"));
        assert_eq!(model.status, 200, "{name}: {}", model.text());
        let model = model.json();
        assert_eq!((model["name"].as_str(), &model["versions"]), (Some(name), &json!(["1"])));
        assert_eq!(model["inputs"], json!([{"name": "image", "datatype": "BYTES", "shape": [1]}]));
        let outputs: Vec<_> =
            model["outputs"].as_array().unwrap().iter().map(|o| o["name"].clone()).collect();
        assert_eq!(outputs, vec![json!("grasps"), json!("fingers"), json!("detection_json")]);
        assert_eq!(model["outputs"][0]["shape"], json!([-1, 6]));
        assert_eq!(model["outputs"][1]["shape"], json!([-1, 3, 2]));
        let ready = get(a, &format!("/v2/models/{name}/ready"));
        assert_eq!((ready.status, ready.json()), (200, json!({"ready": true})));
    }
    assert_eq!(get(a, "/v2/models/gnac/versions/1").json()["name"], "gnac");
    assert_eq!(get(a, "/v2/models/gnac/versions/1/ready").status, 200);

    let unknown = v2_error(&get(a, "/v2/models/resnet50"), 404);
    assert!(unknown.contains("resnet50") && unknown.contains("trigrasp"), "{unknown}");
    assert!(v2_error(&get(a, "/v2/models/gnac/versions/2"), 404).contains("version"));
    v2_error(&get(a, "/v2/models/nope/ready"), 404);
    v2_error(&get(a, "/v2/models/gnac/versions/7/ready"), 404);
    v2_error(&post(a, "/v2/models/nope/infer", "application/json", b"{}"), 404);
}

#[test]
fn inference_answers_the_v1_grasps() {
    let server = TestServer::start(test_config());
    let a = server.addr;
    let png = frame_png();
    let expected = v1_grasps(a, &png, "min_confidence=0");
    assert!(!expected.is_empty(), "the test frame should have grasps at min_confidence=0");

    // BYTES in the binary part, outputs in the binary part (tritonclient.http's default).
    let (header, raw) = png_request(&png, json!({"min_confidence": 0}));
    let answer = post_binary(a, INFER, &header, &raw);
    assert_eq!(answer.header("content-type"), Some("application/octet-stream"));
    let (json, outputs) = binary_outputs(&answer);
    assert_eq!(
        (json["model_name"].as_str(), json["model_version"].as_str()),
        (Some("trigrasp"), Some("1"))
    );
    let n = expected.len() as i64;
    assert_eq!(json["outputs"][0]["shape"], json!([n, 6]));
    assert_eq!(json["outputs"][1]["shape"], json!([n, 3, 2]));
    assert_eq!(rows(&le_f32(&outputs[0].1)), expected);
    let fingers = le_f32(&outputs[1].1);
    assert_eq!(fingers.len(), expected.len() * 6);
    let v1 = post_png(a, "/v1/grasps?min_confidence=0", &png).json();
    let g0 = &v1["grasps"][0];
    let v1_fingers = [
        &g0["apex"][0],
        &g0["apex"][1],
        &g0["fingers"][0][0],
        &g0["fingers"][0][1],
        &g0["fingers"][1][0],
        &g0["fingers"][1][1],
    ]
    .map(|v| v.as_f64().unwrap() as f32);
    assert_eq!(fingers[..6], v1_fingers);

    // The same pixels as a UINT8 [H, W, 3] tensor, on the versioned route, with an id; the
    // outputs as JSON data (no binary_data asked for).
    let rgb = image::load_from_memory(&png).unwrap().to_rgb8();
    let (w, h) = rgb.dimensions();
    let header = json!({
        "id": "frame-7",
        "inputs": [{"name": "image", "datatype": "UINT8", "shape": [h, w, 3],
                    "parameters": {"binary_data_size": rgb.as_raw().len()}}],
        "parameters": {"min_confidence": 0.0},
    });
    let answer = post_binary(a, "/v2/models/gnac/versions/1/infer", &header, rgb.as_raw());
    assert_eq!(answer.status, 200, "{}", answer.text());
    let json = answer.json();
    assert_eq!(json["id"], "frame-7");
    assert_eq!(json["outputs"][0]["name"], "grasps");
    let data: Vec<f32> = json["outputs"][0]["data"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(rows(&data), expected);

    // Parameters (roi as a list, top_k) give the grasps of the same /v1 query; JSON UINT8 data
    // of a small crop; the detection_json output is the /v1 answer.
    let crop = image::imageops::crop_imm(&rgb, 200, 150, 120, 100).to_image();
    let crop_png = encode_png(&crop);
    let query = "min_confidence=0&top_k=2&roi=10,0,100,100";
    let expected = v1_grasps(a, &crop_png, query);
    let header = json!({
        "inputs": [{"name": "image", "datatype": "UINT8", "shape": [1, 100, 120, 3],
                    "data": crop.as_raw()}],
        "outputs": [{"name": "detection_json"}, {"name": "grasps"}],
        "parameters": {"min_confidence": 0, "top_k": 2, "roi": [10, 0, 100, 100]},
    });
    let answer = post(a, INFER, "application/json", &serde_json::to_vec(&header).unwrap());
    assert_eq!(answer.status, 200, "{}", answer.text());
    let json = answer.json();
    assert_eq!(json["outputs"][0]["name"], "detection_json");
    let detection: Value =
        serde_json::from_str(json["outputs"][0]["data"][0].as_str().unwrap()).unwrap();
    assert_eq!(detection["roi"], json!([10, 0, 100, 100]));
    assert_eq!(detection["image"], json!({"width": 120, "height": 100}));
    let data: Vec<f32> = json["outputs"][1]["data"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(rows(&data), expected);
    assert!(expected.len() <= 2);
    assert_eq!(detection["grasps"].as_array().unwrap().len(), expected.len());

    // binary_data_output puts every (default) output in the binary part.
    let raw = bytes_element(&crop_png);
    let header = json!({
        "inputs": [{"name": "image", "datatype": "BYTES", "shape": [1, 1],
                    "parameters": {"binary_data_size": raw.len()}}],
        "parameters": {"binary_data_output": true, "min_confidence": "0", "top_k": "2",
                       "roi": "10,0,100,100"},
    });
    let (json, outputs) = binary_outputs(&post_binary(a, INFER, &header, &raw));
    assert_eq!(json["outputs"].as_array().unwrap().len(), 2);
    assert_eq!(rows(&le_f32(&outputs[0].1)), expected);

    // The v2 requests are counted and timed like the v1 ones.
    let metrics = get(a, "/metrics").text();
    let series = "trigrasp_http_requests_total{route=\"/v2/models/{name}/infer\",\
                  method=\"POST\",status=\"200\"}";
    let served = metric(&metrics, series);
    assert_eq!(served, Some(3.0), "{metrics}");
}

#[test]
fn bad_requests_are_refused_with_the_protocol_error() {
    let server = TestServer::start(test_config());
    let a = server.addr;
    let png = frame_png();
    let json_post = |v: Value| post(a, INFER, "application/json", &serde_json::to_vec(&v).unwrap());
    let image_input = |datatype: &str, shape: Value, data: Value| {
        let input = json!({"name": "image", "datatype": datatype, "shape": shape, "data": data});
        json!({ "inputs": [input] })
    };

    // Wrong datatype, wrong shapes, missing or extra inputs, unknown names.
    let m =
        v2_error(&json_post(image_input("FP32", json!([1, 1, 3]), json!([0.0, 0.0, 0.0]))), 400);
    assert!(m.contains("FP32") && m.contains("BYTES") && m.contains("UINT8"), "{m}");
    let m = v2_error(&json_post(image_input("UINT8", json!([2, 2]), json!([1, 2, 3, 4]))), 400);
    assert!(m.contains("[H, W, 3]"), "{m}");
    let m = v2_error(&json_post(image_input("UINT8", json!([2, 2, 3]), json!([1, 2, 3]))), 400);
    assert!(m.contains("12 bytes"), "{m}");
    v2_error(&json_post(image_input("UINT8", json!([1, 1, 3]), json!([1, 2, 300]))), 400);
    v2_error(&json_post(image_input("BYTES", json!([2]), json!(["a", "b"]))), 400);
    let m = v2_error(&json_post(json!({"inputs": []})), 400);
    assert!(m.contains("exactly one input"), "{m}");
    let m = v2_error(
        &json_post(
            json!({"inputs": [{"name": "input0", "datatype": "BYTES", "shape": [1], "data": ["x"]}]}),
        ),
        400,
    );
    assert!(m.contains("input0"), "{m}");
    let m = v2_error(
        &json_post(json!({"inputs": [{"name": "image", "datatype": "BYTES", "shape": [1]}]})),
        400,
    );
    assert!(m.contains("no data"), "{m}");
    v2_error(&json_post(json!({"outputs": []})), 400);
    v2_error(&post(a, INFER, "application/json", b"{\"inputs\": ["), 400);

    // Bad parameters: the /v1 checks and messages, unknown names, wrong types.
    let (header, raw) = png_request(&png, json!({"top_k": 0}));
    assert!(v2_error(&post_binary(a, INFER, &header, &raw), 400).contains("top_k"));
    let (header, raw) = png_request(&png, json!({"min_confidence": 2}));
    assert!(v2_error(&post_binary(a, INFER, &header, &raw), 400).contains("min_confidence"));
    let (header, raw) = png_request(&png, json!({"topk": 3}));
    assert!(v2_error(&post_binary(a, INFER, &header, &raw), 400).contains("unknown parameter"));
    let (header, raw) = png_request(&png, json!({"base": {"px": 3}}));
    v2_error(&post_binary(a, INFER, &header, &raw), 400);
    let (header, raw) = png_request(&png, json!({"roi": "600,400,300,300"}));
    v2_error(&post_binary(a, INFER, &header, &raw), 422);
    let (mut header, raw) = png_request(&png, json!({}));
    header["outputs"] = json!([{"name": "boxes"}]);
    assert!(v2_error(&post_binary(a, INFER, &header, &raw), 400).contains("boxes"));

    // Truncated or inconsistent binary parts.
    let (header, raw) = png_request(&png, json!({}));
    let m = v2_error(&post_binary(a, INFER, &header, &raw[..raw.len() - 10]), 400);
    assert!(m.contains("truncated"), "{m}");
    let m = v2_error(&post_binary(a, INFER, &header, &[&raw[..], b"extra"].concat()), 400);
    assert!(m.contains("5 byte"), "{m}");
    let mut short = raw.clone();
    short[..4].copy_from_slice(&(png.len() as u32 + 1).to_le_bytes());
    assert!(v2_error(&post_binary(a, INFER, &header, &short), 400).contains("truncated"));
    let body = b"{\"inputs\": []}";
    let answer = request(a, "POST", INFER, &[("Inference-Header-Content-Length", "99")], body);
    assert!(v2_error(&answer, 400).contains("Inference-Header-Content-Length"));
    let answer = request(a, "POST", INFER, &[("Inference-Header-Content-Length", "x")], body);
    v2_error(&answer, 400);

    // Bytes that are no image, an empty image.
    let (header, raw) = png_request(b"GIF89a not really", json!({}));
    v2_error(&post_binary(a, INFER, &header, &raw), 422);
    let (header, raw) = png_request(b"", json!({}));
    v2_error(&post_binary(a, INFER, &header, &raw), 400);

    // Nothing of the above reached the model; the server still answers.
    let (header, raw) = png_request(&png, json!({}));
    assert_eq!(post_binary(a, INFER, &header, &raw).status, 200);
}

#[test]
fn an_image_over_the_pixel_limit_is_refused_before_inference() {
    let server = TestServer::start_with(|c| c.image_limits.max_pixels = 100);
    let header = json!({"inputs": [{"name": "image", "datatype": "UINT8", "shape": [20, 20, 3],
                                     "parameters": {"binary_data_size": 1200}}]});
    let m = v2_error(&post_binary(server.addr, INFER, &header, &[7; 1200]), 413);
    assert!(m.contains("100"), "{m}");
}

/// A free loopback port (bound, read, released: the server binds it right after).
fn free_port() -> SocketAddr {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap()
}

#[test]
fn grpc_answers_the_v1_grasps() {
    let grpc_addr = free_port();
    let server = TestServer::start_with(|c| c.grpc_addr = Some(grpc_addr));
    let png = frame_png();
    let expected = v1_grasps(server.addr, &png, "min_confidence=0&top_k=3");
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let mut client =
            GrpcInferenceServiceClient::connect(format!("http://{grpc_addr}")).await.unwrap();
        assert!(client.server_live(ServerLiveRequest {}).await.unwrap().into_inner().live);
        assert!(client.server_ready(ServerReadyRequest {}).await.unwrap().into_inner().ready);
        let meta = client.server_metadata(ServerMetadataRequest {}).await.unwrap().into_inner();
        assert_eq!((meta.name.as_str(), meta.extensions.len()), ("trigrasp", 1));
        let ready =
            client.model_ready(ModelReadyRequest { name: "gnac".into(), version: String::new() });
        assert!(ready.await.unwrap().into_inner().ready);
        let model = client
            .model_metadata(ModelMetadataRequest { name: "trigrasp".into(), version: "1".into() })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            (model.inputs[0].name.as_str(), model.inputs[0].datatype.as_str()),
            ("image", "BYTES")
        );
        assert_eq!(model.outputs.len(), 3);
        let unknown = client
            .model_metadata(ModelMetadataRequest { name: "x".into(), version: String::new() });
        assert_eq!(unknown.await.unwrap_err().code(), tonic::Code::NotFound);

        let param = |p: ParameterChoice| InferParameter { parameter_choice: Some(p) };
        let infer = |datatype: &str, shape: Vec<i64>, raw: Vec<u8>, top_k: i64| ModelInferRequest {
            model_name: "trigrasp".into(),
            id: "g-1".into(),
            parameters: [
                ("min_confidence".to_string(), param(ParameterChoice::DoubleParam(0.0))),
                ("top_k".to_string(), param(ParameterChoice::Int64Param(top_k))),
            ]
            .into(),
            inputs: vec![InferInputTensor {
                name: "image".into(),
                datatype: datatype.into(),
                shape,
                ..Default::default()
            }],
            outputs: vec![InferRequestedOutputTensor {
                name: "grasps".into(),
                ..Default::default()
            }],
            raw_input_contents: vec![raw.into()],
            ..Default::default()
        };
        let answer = client
            .model_infer(infer("BYTES", vec![1], bytes_element(&png), 3))
            .await
            .unwrap()
            .into_inner();
        assert_eq!((answer.id.as_str(), answer.outputs.len()), ("g-1", 1));
        assert_eq!(answer.outputs[0].shape, vec![expected.len() as i64, 6]);
        assert_eq!(rows(&le_f32(&answer.raw_output_contents[0])), expected);

        let rgb = image::load_from_memory(&png).unwrap().to_rgb8();
        let (w, h) = rgb.dimensions();
        let pixels = infer("UINT8", vec![h as i64, w as i64, 3], rgb.into_raw(), 3);
        let answer = client.model_infer(pixels).await.unwrap().into_inner();
        assert_eq!(rows(&le_f32(&answer.raw_output_contents[0])), expected);

        let bad =
            client.model_infer(infer("BYTES", vec![1], bytes_element(&png), 0)).await.unwrap_err();
        assert_eq!(bad.code(), tonic::Code::InvalidArgument);
        assert!(bad.message().contains("top_k"), "{}", bad.message());
        let truncated = infer("BYTES", vec![1], bytes_element(&png)[..100].to_vec(), 3);
        let bad = client.model_infer(truncated).await.unwrap_err();
        assert_eq!(bad.code(), tonic::Code::InvalidArgument);
        assert!(bad.message().contains("truncated"), "{}", bad.message());
    });
    let metrics = get(server.addr, "/metrics").text();
    let series =
        "trigrasp_http_requests_total{route=\"/inference.GRPCInferenceService/ModelInfer\",\
                  method=\"POST\",status=\"200\"}";
    assert_eq!(metric(&metrics, series), Some(2.0), "{metrics}");
    // The gRPC service stops with the server (drain).
    drop(runtime);
    server.shutdown().unwrap();
    wait_refused(grpc_addr, "the gRPC port to close");
}

/// With API keys: the v2 HTTP routes but the probes want the bearer key, and every gRPC call
/// the `authorization` metadata.
#[test]
fn api_keys_guard_v2_http_and_grpc() {
    let dir = std::env::temp_dir().join(format!("trigrasp-kserve-keys-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("keys");
    std::fs::write(&file, "grpc-and-http-key-0123456789\n").unwrap();
    let keys = trigrasp::server::keys::ApiKeys::read(&file).unwrap();
    let grpc_addr = free_port();
    let server = TestServer::start_with(|c| {
        c.grpc_addr = Some(grpc_addr);
        c.access.api_keys = Some(keys);
    });
    assert_eq!(get(server.addr, "/v2/health/ready").status, 200, "probes stay open");
    assert_eq!(get(server.addr, "/v2").status, 401);
    let with_key = request(
        server.addr,
        "GET",
        "/v2",
        &[("Authorization", "Bearer grpc-and-http-key-0123456789")],
        &[],
    );
    assert_eq!(with_key.status, 200);
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let mut client =
            GrpcInferenceServiceClient::connect(format!("http://{grpc_addr}")).await.unwrap();
        let refused = client.server_live(ServerLiveRequest {}).await.unwrap_err();
        assert_eq!(refused.code(), tonic::Code::Unauthenticated, "{refused:?}");
        let mut call = tonic::Request::new(ServerLiveRequest {});
        call.metadata_mut()
            .insert("authorization", "Bearer grpc-and-http-key-0123456789".parse().unwrap());
        assert!(client.server_live(call).await.unwrap().into_inner().live);
        let mut wrong = tonic::Request::new(ServerLiveRequest {});
        wrong.metadata_mut().insert("authorization", "Bearer nope-nope-nope-nope".parse().unwrap());
        assert_eq!(
            client.server_live(wrong).await.unwrap_err().code(),
            tonic::Code::Unauthenticated
        );
    });
    let _ = std::fs::remove_dir_all(&dir);
}
