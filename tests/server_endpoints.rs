//! The service's endpoints besides the grasps: `/health/*`, `/v1/model`, the demo page, the
//! OpenAPI document (each answer's fields against its schema), request ids and security headers
//! on every answer, `/metrics` and `/v1/latency` counting what happened, and `trigrasp probe`
//! (the images' health check) against a live service and a stopped one.

mod server_common;

use std::process::Command;

use serde_json::Value;
use server_common::*;

#[test]
fn metrics_and_latency_count_what_happened() {
    let server = TestServer::start(test_config());
    let png = frame_png();
    for _ in 0..3 {
        assert_eq!(post_png(server.addr, "/v1/grasps", &png).status, 200);
    }
    assert_eq!(post_png(server.addr, "/v1/grasps/overlay", &png).status, 200);
    assert_eq!(post(server.addr, "/v1/grasps", "text/plain", b"x").status, 415);
    assert_eq!(post_png(server.addr, "/v1/grasps", b"garbage").status, 422);
    assert_eq!(get(server.addr, "/nowhere").status, 404);
    let answer = get(server.addr, "/metrics");
    assert_eq!(answer.status, 200);
    assert!(answer.header("content-type").unwrap().starts_with("text/plain; version=0.0.4"));
    let text = answer.text();
    let count = |s: &str| metric(&text, s).unwrap_or_else(|| panic!("no series {s} in\n{text}"));
    assert_eq!(
        count(r#"trigrasp_http_requests_total{route="/v1/grasps",method="POST",status="200"}"#),
        3.0
    );
    assert_eq!(
        count(
            r#"trigrasp_http_requests_total{route="/v1/grasps/overlay",method="POST",status="200"}"#
        ),
        1.0
    );
    assert_eq!(
        count(r#"trigrasp_http_requests_total{route="/v1/grasps",method="POST",status="415"}"#),
        1.0
    );
    assert_eq!(
        count(r#"trigrasp_http_requests_total{route="/v1/grasps",method="POST",status="422"}"#),
        1.0
    );
    assert_eq!(
        count(r#"trigrasp_http_requests_total{route="unmatched",method="GET",status="404"}"#),
        1.0
    );
    assert_eq!(count(r#"trigrasp_http_request_duration_seconds_count{route="/v1/grasps"}"#), 5.0);
    assert_eq!(
        count(r#"trigrasp_http_request_duration_seconds_bucket{route="/v1/grasps",le="+Inf"}"#),
        5.0
    );
    for stage in ["queue", "decode", "preprocess", "inference", "postprocess", "request"] {
        assert_eq!(
            count(&format!(r#"trigrasp_stage_duration_seconds_count{{stage="{stage}"}}"#)),
            4.0,
            "{stage}"
        );
        assert!(
            count(&format!(r#"trigrasp_stage_duration_seconds_sum{{stage="{stage}"}}"#)) >= 0.0
        );
    }
    assert!(count(r#"trigrasp_stage_duration_seconds_sum{stage="inference"}"#) > 0.0);
    assert_eq!(count("trigrasp_http_requests_in_flight"), 1.0, "only the metrics request itself");
    assert_eq!(count("trigrasp_queue_depth"), 0.0);
    assert_eq!(count("trigrasp_queue_capacity"), 16.0);
    assert_eq!(count("trigrasp_ready"), 1.0);
    assert_eq!(count("trigrasp_queue_full_total"), 0.0);
    assert!(text.contains(r#"trigrasp_model_info{model_id="golden-mbv2_aspp1246""#));

    let latency = get(server.addr, "/v1/latency").json();
    assert_eq!(latency["window"], 1024);
    for stage in ["queue", "decode", "preprocess", "inference", "postprocess", "request"] {
        let s = &latency["stages"][stage];
        assert_eq!(s["count"], 4, "{stage}");
        let [p50, p90, p99, max] =
            ["p50_ms", "p90_ms", "p99_ms", "max_ms"].map(|k| s[k].as_f64().unwrap());
        assert!(0.0 <= p50 && p50 <= p90 && p90 <= p99 && p99 <= max, "{stage}: {s}");
    }
    println!("latency after 4 requests (ms): {}", latency["stages"]);
}

#[test]
fn model_health_page_and_openapi_endpoints() {
    let server = TestServer::start(test_config());
    let live = get(server.addr, "/health/live");
    assert_eq!((live.status, live.json()["status"].as_str()), (200, Some("alive")));
    let ready = get(server.addr, "/health/ready");
    assert_eq!((ready.status, ready.json()["status"].as_str()), (200, Some("ready")));

    let model = get(server.addr, "/v1/model").json();
    assert_eq!(model["model_id"], "golden-mbv2_aspp1246");
    assert_eq!(model["config"]["input_size"], 96);
    assert_eq!(model["config"]["aspp_rates"], serde_json::json!([1, 2, 4, 6]));
    assert!(model["backend"].as_str().unwrap().starts_with("cpu"));
    assert_eq!(model["precision"], "f32", "the default precision");
    assert!(model["adapter"].is_null(), "no GPU adapter on the cpu backend");
    assert!(model["auto"].is_null(), "a backend named, not chosen by auto");
    assert_eq!(model["card"]["golden"], true);
    assert!(model["accuracy"].is_null(), "the golden card has no accuracy");
    assert!(model["weights"].as_str().unwrap().ends_with("weights.safetensors"));
    assert_eq!(model["max_batch"], 1, "auto is 1 on the cpu backend");
    assert_eq!(model["batch_wait_us"], 0);

    let page = get(server.addr, "/");
    assert_eq!(page.status, 200);
    assert!(page.header("content-type").unwrap().starts_with("text/html"));
    assert!(page.header("content-security-policy").unwrap().contains("default-src 'none'"));
    let html = page.text();
    assert!(
        html.contains("<canvas") && html.contains("/v1/grasps") && html.contains("grasp-count")
    );
    assert!(
        !html.contains("http://") && !html.contains("https://"),
        "the page must load nothing from elsewhere"
    );

    let doc = get(server.addr, "/openapi.json");
    assert_eq!(doc.header("content-type"), Some("application/json"));
    let doc = doc.json();
    assert_eq!(doc["openapi"], "3.1.0");
    assert!(doc["paths"]["/v1/grasps"]["post"]["requestBody"]["content"]["multipart/form-data"]
        .is_object());
    // Every answer has the fields its schema requires, and none it does not name (optional
    // fields such as a grasp's `spatial` appear only with the request that asks for them).
    let fields = |v: &Value| -> Vec<String> {
        v.as_object().unwrap_or_else(|| panic!("not an object: {v}")).keys().cloned().collect()
    };
    let schemas = &doc["components"]["schemas"];
    let detection = post_png(server.addr, "/v1/grasps?min_confidence=0", &frame_png()).json();
    let latency = get(server.addr, "/v1/latency").json();
    let error = get(server.addr, "/nowhere").json();
    for (answer, schema) in [
        (&detection, "Detection"),
        (&detection["grasps"][0], "Grasp"),
        (&model, "ModelInfo"),
        (&latency, "Latency"),
        (&latency["stages"]["request"], "StageLatency"),
        (&error, "Error"),
    ] {
        let (named, got) = (fields(&schemas[schema]["properties"]), fields(answer));
        assert!(got.iter().all(|f| named.contains(f)), "{schema}: {got:?} beyond {named:?}");
        let required: Vec<String> = schemas[schema]["required"]
            .as_array()
            .map(|r| r.iter().map(|v| v.as_str().unwrap().to_string()).collect())
            .unwrap_or_else(|| named.clone());
        assert!(required.iter().all(|f| got.contains(f)), "{schema}: {required:?} not in {got:?}");
    }
    let health = fields(&schemas["Health"]["properties"]);
    assert!(fields(&ready.json()).iter().all(|f| health.contains(f)), "Health");

    // A client's request id is kept; otherwise one is made.
    let answer =
        request(server.addr, "GET", "/health/live", &[("x-request-id", "cell-7-frame-42")], &[]);
    assert_eq!(answer.header("x-request-id"), Some("cell-7-frame-42"));
    // An id too long, or with other characters, is not echoed: the service makes its own.
    for bad in ["x".repeat(65), "a b".to_string(), "<script>".to_string(), "id;rm".to_string()] {
        let answer = request(server.addr, "GET", "/health/live", &[("x-request-id", &bad)], &[]);
        let id = answer.header("x-request-id").unwrap();
        assert!(id != bad && !id.is_empty() && id.len() <= 64, "{bad:?} -> {id:?}");
    }
    // Security headers on every answer; the page keeps its own stricter policy.
    let live = get(server.addr, "/health/live");
    assert_eq!(live.header("x-content-type-options"), Some("nosniff"));
    assert_eq!(live.header("content-security-policy"), Some("frame-ancestors 'none'"));
    assert!(get(server.addr, "/nowhere").header("x-content-type-options").is_some());
    assert!(!get(server.addr, "/health/live").header("x-request-id").unwrap().is_empty());
}

/// `trigrasp probe` (the images' HEALTHCHECK): 0 on the live service's 200, 1 with the status
/// on another path, 1 with "no answer" once the service is gone.
#[test]
fn probe_command_reports_the_service_health() {
    let server = TestServer::start(test_config());
    let probe = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_trigrasp"))
            .arg("probe")
            .args(["--addr", &server.addr.to_string(), "--timeout-ms", "10000"])
            .args(args)
            .output()
            .unwrap()
    };
    let ready = probe(&[]);
    assert!(ready.status.success(), "probe of a ready service: {ready:?}");
    assert!(String::from_utf8_lossy(&ready.stdout).contains(" 200 "), "{ready:?}");
    let live = probe(&["--path", "/health/live"]);
    assert!(live.status.success(), "probe of /health/live: {live:?}");
    let missing = probe(&["--path", "/no/such/path"]);
    assert_eq!(missing.status.code(), Some(1), "{missing:?}");
    assert!(String::from_utf8_lossy(&missing.stderr).contains("answered 404"), "{missing:?}");
    let addr = server.addr;
    server.shutdown().unwrap();
    wait_refused(addr, "the server to stop listening");
    let gone = Command::new(env!("CARGO_BIN_EXE_trigrasp"))
        .args(["probe", "--addr", &addr.to_string()])
        .output()
        .unwrap();
    assert_eq!(gone.status.code(), Some(1), "{gone:?}");
    assert!(String::from_utf8_lossy(&gone.stderr).contains("no answer from"), "{gone:?}");
}
