//! The service's lifecycle: grasps before the model is up get 503 `not_ready`, a missing weights
//! file stops the server with the reason, and shutdown (in process, and by SIGTERM to the
//! binary) turns readiness off, closes the listener after the drain delay and still serves the
//! requests in flight.

mod server_common;

use std::io::Write;
use std::net::TcpStream;
use std::process::Command;
use std::time::{Duration, Instant};

use axum::Router;
use serde_json::Value;
use server_common::*;
use trigrasp::server::{AppState, Phase, ServerError};

#[test]
fn grasps_before_the_model_is_up_get_503_not_ready() {
    use tower::ServiceExt;
    let state = AppState::new(test_config());
    let app =
        trigrasp::server::routes::with_layers(trigrasp::server::routes::routes(), state.clone());
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let call = |method: &str, path: &str| {
        let request = axum::http::Request::builder()
            .method(method)
            .uri(path)
            .header("content-type", "image/png")
            .body(axum::body::Body::from(frame_png()))
            .unwrap();
        runtime.block_on(app.clone().oneshot(request)).unwrap()
    };
    let answer = call("POST", "/v1/grasps");
    assert_eq!(answer.status(), 503);
    assert!(answer.headers().contains_key("retry-after"));
    let body = runtime.block_on(axum::body::to_bytes(answer.into_body(), 1 << 16)).unwrap();
    let json: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(json["error"]["code"], "not_ready");
    assert_eq!(call("GET", "/health/ready").status(), 503);
    assert_eq!(call("GET", "/health/live").status(), 200);
    assert_eq!(call("GET", "/v1/model").status(), 503);
    state.set_phase(Phase::Draining);
    state.set_phase(Phase::Ready);
    assert_eq!(state.phase(), Phase::Draining, "a draining service never becomes ready again");
}

#[test]
fn a_missing_weights_file_stops_the_server_with_the_reason() {
    let mut config = test_config();
    config.weights = "/nonexistent/weights.safetensors".into();
    let server = TestServer::spawn(config, Router::new());
    let state = server.state.clone();
    match server.join() {
        Err(ServerError::Load(message)) => {
            assert!(message.contains("/nonexistent/weights.safetensors"), "{message}")
        }
        other => panic!("expected a load error, got {other:?}"),
    }
    assert!(matches!(state.phase(), Phase::Failed(_)));
}

#[test]
fn shutdown_turns_readiness_off_and_drains_in_flight_requests() {
    let mut server = TestServer::start_with(|c| c.drain_delay = Duration::from_millis(400));
    let addr = server.addr;
    let png = frame_png();
    let mut in_flight = start_slow_upload(addr, &png);
    server.wait_in_progress(1);
    server.signal_shutdown();
    wait_until("readiness to turn false on the shutdown signal", WAIT, || {
        server.state.phase() == Phase::Draining
    });
    // During the drain delay: still answering, but not ready.
    let ready = get(addr, "/health/ready");
    assert_eq!((ready.status, ready.json()["status"].as_str()), (503, Some("draining")));
    // After the delay the listener is closed, yet the request in flight is served.
    wait_refused(addr, "new connections to be refused after the drain delay");
    assert!(TcpStream::connect(addr).is_err(), "new connections must be refused while draining");
    in_flight.write_all(&png[png.len() / 2..]).unwrap();
    let answer = read_answer(&mut in_flight);
    assert_eq!(answer.status, 200, "{}", answer.text());
    check_detection(&answer.json(), 640, 480, 5);
    server.shutdown().expect("a clean stop");
}

#[test]
fn sigterm_drains_and_exits_the_binary() {
    let mut command = Command::new(env!("CARGO_BIN_EXE_trigrasp"));
    command
        .arg("serve")
        .env("TRIGRASP_ADDR", "127.0.0.1:0")
        .env("TRIGRASP_WEIGHTS", test_weights())
        .env("TRIGRASP_BACKEND", "cpu")
        .env("TRIGRASP_QUEUE", "4")
        .env("TRIGRASP_DRAIN_DELAY_MS", "200");
    let mut child = ServeProcess::start(command);
    let addr = child.addr;
    wait_until(&format!("readiness; log: {:?}", child.log), Duration::from_secs(60), || {
        get(addr, "/health/ready").status == 200
    });
    assert_eq!(
        get(addr, "/metrics").text().lines().find(|l| l.starts_with("trigrasp_queue_capacity ")),
        Some("trigrasp_queue_capacity 4")
    );
    let png = frame_png();
    let mut in_flight = start_slow_upload(addr, &png);
    // In flight: the slow upload and the metrics request that counts it.
    wait_until("the slow upload to be in flight", WAIT, || {
        metric(&get(addr, "/metrics").text(), "trigrasp_http_requests_in_flight") == Some(2.0)
    });
    let killed =
        Command::new("kill").args(["-TERM", &child.child.id().to_string()]).status().unwrap();
    assert!(killed.success());
    // Readiness off (the log says so), then the listener closed after the drain delay: the
    // request in flight is still served.
    let deadline = Instant::now() + WAIT;
    while !child.log.iter().any(|l| l.contains("shutdown signal")) {
        match child.lines.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
            Ok(line) => child.log.push(line),
            Err(_) => {
                panic!("no 'shutdown signal' line within {WAIT:?} of SIGTERM: {:?}", child.log)
            }
        }
    }
    wait_refused(addr, "the binary to stop accepting after the drain delay");
    in_flight.write_all(&png[png.len() / 2..]).unwrap();
    let answer = read_answer(&mut in_flight);
    assert_eq!(answer.status, 200, "{}", answer.text());
    let mut exited = None;
    wait_until("the server to exit after SIGTERM", Duration::from_secs(20), || {
        exited = child.child.try_wait().unwrap();
        exited.is_some()
    });
    let status = exited.unwrap();
    assert!(status.success(), "exit status {status}");
    while let Ok(line) = child.lines.recv_timeout(Duration::from_secs(5)) {
        child.log.push(line);
    }
    let log = child.log.join("\n");
    assert!(log.contains("shutdown signal"), "{log}");
    assert!(log.contains("request{id="), "request spans with ids in the log: {log}");
}
