//! The backend and precision the service runs and what it says of them: `--backend auto` tells on
//! `/v1/model` how it chose (in the fields its schema names), and `--precision` is served where
//! the CPU has it (`auto`: bf16 on AMX, else f32) and refused with the reason where it has not.

mod server_common;

use axum::Router;
use server_common::*;
use trigrasp::backend::BackendChoice;
use trigrasp::server::ServerError;

/// `--backend auto`: `/v1/model` says what it chose and why, in the fields its schema names
/// (here, without a hardware GPU, the CPU untimed; with one, both timed).
#[test]
fn auto_backend_says_on_v1_model_how_it_chose() {
    let server = TestServer::start_with(|c| c.backend = BackendChoice::Auto);
    server.wait_ready();
    let model = get(server.addr, "/v1/model").json();
    let auto = &model["auto"];
    let chosen = auto["chosen"].as_str().unwrap();
    let reason = auto["reason"].as_str().unwrap();
    let timings = auto["timings"].as_array().unwrap();
    match timings.len() {
        0 => {
            assert_eq!(chosen, "cpu");
            assert!(
                reason.starts_with("no gpu adapter") && reason.ends_with("untimed"),
                "{reason}"
            );
            assert!(model["backend"].as_str().unwrap().starts_with("cpu"));
        }
        _ => {
            let names: Vec<_> = timings.iter().map(|t| t["backend"].as_str().unwrap()).collect();
            assert_eq!(names, ["gpu", "cpu"], "{reason}");
            assert!(["gpu", "cpu"].contains(&chosen));
        }
    }
    let doc = get(server.addr, "/openapi.json").json();
    let schema = &doc["components"]["schemas"]["ModelInfo"]["properties"]["auto"];
    let named: Vec<&String> = schema["properties"].as_object().unwrap().keys().collect();
    let got: Vec<&String> = auto.as_object().unwrap().keys().collect();
    assert_eq!(got.len(), named.len());
    assert!(got.iter().all(|f| named.contains(f)), "{got:?} vs {named:?}");
}

#[test]
fn the_service_runs_the_precision_it_is_given_and_refuses_one_the_cpu_lacks() {
    use trigrasp::backend::native::kernels::amx;
    use trigrasp::backend::PrecisionChoice;
    let mut config = test_config();
    config.precision = PrecisionChoice::Auto;
    let server = TestServer::start(config);
    let answer = post_png(server.addr, "/v1/grasps?top_k=3&min_confidence=0", &frame_png());
    assert_eq!(answer.status, 200, "{}", answer.text());
    let json = answer.json();
    check_detection(&json, 640, 480, 3);
    let expected = if amx::available() { "bf16" } else { "f32" };
    assert!(
        json["backend"].as_str().unwrap().contains(expected),
        "{} should run {expected}",
        json["backend"]
    );
    drop(server);
    // bf16 asked for: served where AMX is, else the server stops with the reason.
    let mut config = test_config();
    config.precision = PrecisionChoice::Bf16;
    if amx::available() {
        let server = TestServer::start(config);
        let answer = post_png(server.addr, "/v1/grasps?top_k=1&min_confidence=0", &frame_png());
        assert_eq!(answer.status, 200, "{}", answer.text());
    } else {
        match TestServer::spawn(config, Router::new()).join() {
            Err(ServerError::Load(message)) => assert!(message.contains("AMX"), "{message}"),
            other => panic!("expected a load error, got {other:?}"),
        }
        let why = "no AMX on this CPU (the refusal was checked)";
        trigrasp::backend::HardwarePath::Amx.not_run("serving in bf16", why);
    }
}
