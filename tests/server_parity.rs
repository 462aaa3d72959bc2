//! The service's grasps pinned to the library's: a `POST /v1/grasps` answer must carry, number
//! for number, what [`Detector`] finds when run directly on the same bytes with the same options
//! and the same backend. The other service tests compare the service with itself (v2 with v1,
//! batched with alone), so a decoding or option bug shared by every route would pass them; these
//! do not. On the native CPU backend with the shipped weights (in process), and through the
//! binary's `serve --backend software` (the GPU kernels on Mesa's software adapter).

mod server_common;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::Duration;

use image::{ExtendedColorType, ImageEncoder, Rgb, RgbImage};
use serde_json::Value;
use server_common::*;
use trigrasp::api::DetectionJson;
use trigrasp::backend::{BackendChoice, Engine, HeadEvaluation, PrecisionChoice};
use trigrasp::grasp::{DetectOptions, DetectRequest, Detection, Detector, ImageLimits, Roi};
use trigrasp::model::Model;

/// The weights the repository ships (the service's default).
fn shipped_weights() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(trigrasp::args::SHIPPED_WEIGHTS)
}

/// An unlabelled Cornell frame (640x480 PNG), read in place from ../shared.
fn cornell_frame(name: &str) -> Vec<u8> {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/cornell/unlabelled").join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

/// A made-up 512x384 scene (a table with a few blocks and a ring), as JPEG: not a Cornell
/// frame, and decoded by the other decoder.
fn made_up_jpeg() -> Vec<u8> {
    let image = RgbImage::from_fn(512, 384, |x, y| {
        let (xf, yf) = (x as f32, y as f32);
        let in_box = |x0: f32, y0: f32, w: f32, h: f32| {
            (x0..x0 + w).contains(&xf) && (y0..y0 + h).contains(&yf)
        };
        let ring = ((xf - 330.0).powi(2) + (yf - 230.0).powi(2)).sqrt();
        if in_box(120.0, 110.0, 90.0, 40.0) {
            Rgb([200, 40, 30])
        } else if in_box(250.0, 90.0, 30.0, 110.0) {
            Rgb([30, 60, 190])
        } else if (28.0..40.0).contains(&ring) {
            Rgb([40, 150, 60])
        } else {
            let grain = ((x * 7 + y * 13) % 17) as u8;
            Rgb([180 + grain, 170 + grain, 150 + grain])
        }
    });
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 92)
        .write_image(image.as_raw(), image.width(), image.height(), ExtendedColorType::Rgb8)
        .unwrap();
    out
}

/// The first four Cornell frames tiled 2x2 (1280x960 PNG): more grasps above the default
/// threshold than the default `top_k` keeps.
fn mosaic_png() -> Vec<u8> {
    let mut mosaic = RgbImage::new(1280, 960);
    for (k, path) in cornell_frames().iter().take(4).enumerate() {
        let frame = image::open(path).unwrap().to_rgb8();
        assert_eq!(frame.dimensions(), (640, 480));
        image::imageops::replace(&mut mosaic, &frame, (k % 2) as i64 * 640, (k / 2) as i64 * 480);
    }
    encode_png(&mosaic)
}

/// A detector as one of the service's workers makes it, but with its own engine here: `weights`
/// on `backend` in the service's default precision (f32), heads at the peaks (the default), the
/// default image limits, batches of one (`--max-batch auto` on the CPU and the software
/// adapter). Also the backend's description, which the answer must name.
fn library_detector(weights: &Path, backend: BackendChoice) -> (Detector, String, String) {
    let model = Arc::new(Model::load(weights).unwrap());
    let backend = backend.open_with(PrecisionChoice::default()).unwrap();
    let described = backend.describe();
    let engine = Engine::new(model.clone(), backend)
        .unwrap()
        .with_head_evaluation(HeadEvaluation::default());
    (Detector::new(engine, ImageLimits::default()), model.model_id.clone(), described)
}

/// The options a request without a query gets, as the served OpenAPI document states them:
/// its `top_k` and `min_confidence` defaults; the centred square, the model's base and one scale
/// (the service's `--scales` default, 1) otherwise. Written out, not `DetectOptions::default()`,
/// so that a default changed on either side shows.
fn documented_defaults(addr: SocketAddr) -> DetectOptions {
    let doc = get(addr, "/openapi.json").json();
    let parameters = doc["paths"]["/v1/grasps"]["post"]["parameters"].as_array().unwrap().clone();
    let default = |name: &str| {
        parameters.iter().find(|p| p["name"] == name).unwrap_or_else(|| panic!("no {name}"))
            ["schema"]["default"]
            .clone()
    };
    let top_k = default("top_k").as_u64().expect("a documented top_k default") as usize;
    let min_confidence =
        default("min_confidence").as_f64().expect("a documented min_confidence default") as f32;
    assert_eq!((top_k, min_confidence), (5, 0.1), "the documented defaults moved");
    DetectOptions { roi: None, top_k, min_confidence, base: None, scales: vec![1.0] }
}

/// `value` (a JSON number the service wrote from an f32) as that f32: serde writes the shortest
/// decimal that reads back as the same f32.
fn f32_of(value: &Value, what: &str) -> f32 {
    value.as_f64().unwrap_or_else(|| panic!("{what}: not a number: {value}")) as f32
}

/// Asserts that `answer` (a `/v1/grasps` body) carries `detection`'s grasps exactly: every field
/// of every grasp the same f32, bit for bit, and the answer's grasps, image size and region the
/// same JSON as the library's wire type made from `detection`, serialised as the service does.
fn assert_same_detection(answer: &Value, detection: &Detection, model: &str, backend: &str) {
    assert_eq!(answer["model"], model);
    assert_eq!(answer["backend"], backend, "the answer names the detector's backend");
    let grasps = answer["grasps"].as_array().unwrap();
    assert!(!detection.grasps.is_empty(), "the detector finds grasps here");
    assert_eq!(
        grasps.len(),
        detection.grasps.len(),
        "as many grasps as the detector: {answer} vs {:?}",
        detection.grasps
    );
    for (i, (json, g)) in grasps.iter().zip(&detection.grasps).enumerate() {
        let apex = g.apex();
        let [f1, f2] = g.fingers();
        let expected = [
            ("x", &json["x"], g.x),
            ("y", &json["y"], g.y),
            ("theta", &json["theta"], g.theta),
            ("theta_deg", &json["theta_deg"], g.theta.to_degrees()),
            ("w", &json["w"], g.width),
            ("d", &json["d"], g.base),
            ("confidence", &json["confidence"], g.confidence),
            ("apex x", &json["apex"][0], apex.x),
            ("apex y", &json["apex"][1], apex.y),
            ("finger 1 x", &json["fingers"][0][0], f1.x),
            ("finger 1 y", &json["fingers"][0][1], f1.y),
            ("finger 2 x", &json["fingers"][1][0], f2.x),
            ("finger 2 y", &json["fingers"][1][1], f2.y),
        ];
        for (field, got, want) in expected {
            let got = f32_of(got, field);
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "grasp {i}, {field}: the service says {got:e}, the detector {want:e}"
            );
        }
        match detection.scales.get(i) {
            Some(scale) => assert_eq!(f32_of(&json["scale"], "scale").to_bits(), scale.to_bits()),
            None => {
                assert!(json.get("scale").is_none(), "grasp {i}: a scale on a one-scale answer")
            }
        }
    }
    let wire: Value = serde_json::from_slice(
        &serde_json::to_vec(&DetectionJson::new(detection, model, backend)).unwrap(),
    )
    .unwrap();
    for field in ["grasps", "image", "roi"] {
        assert_eq!(answer[field], wire[field], "{field}: the service vs the detector");
    }
}

#[test]
fn the_service_answers_the_detectors_grasps_bit_for_bit() {
    let weights = shipped_weights();
    let server = TestServer::start_with(|c| c.weights = weights.clone());
    let (mut detector, model, backend) = library_detector(&weights, BackendChoice::Cpu);
    let frame = cornell_frame("pcd0251r.png");

    // No query at all: the documented defaults. On the frame the default threshold decides
    // how many grasps come back, on the mosaic the default top_k: a default changed on the
    // service's side (or a different decoding) shows in one or the other.
    let defaults = documented_defaults(server.addr);
    let mosaic = mosaic_png();
    let looser =
        |top_k, min_confidence| DetectOptions { top_k, min_confidence, ..defaults.clone() };
    let alone =
        detector.run(&DetectRequest::encoded(&frame).with_options(defaults.clone())).unwrap();
    let unthresholded = detector
        .run(&DetectRequest::encoded(&frame).with_options(looser(defaults.top_k, 0.0)))
        .unwrap();
    assert!(
        alone.grasps.len() < unthresholded.grasps.len(),
        "the default threshold must bind on the frame"
    );
    let untopped = detector
        .run(&DetectRequest::encoded(&mosaic).with_options(looser(20, defaults.min_confidence)))
        .unwrap();
    assert!(untopped.grasps.len() > defaults.top_k, "the default top_k must bind on the mosaic");
    for (what, png, expected) in [
        ("frame", &frame, alone.clone()),
        ("mosaic", &mosaic, {
            detector.run(&DetectRequest::encoded(&mosaic).with_options(defaults.clone())).unwrap()
        }),
    ] {
        let answer = post_png(server.addr, "/v1/grasps", png);
        assert_eq!(answer.status, 200, "{what}: {}", answer.text());
        assert_same_detection(&answer.json(), &expected, &model, &backend);
    }

    // Every option named, the frame as a multipart upload, two scales.
    let (content_type, body) = multipart(&[("image", "pcd0251r.png", "image/png", &frame)]);
    let answer = post(
        server.addr,
        "/v1/grasps?top_k=12&min_confidence=0.02&roi=120,40,400,400&base=30&scales=1,0.67",
        &content_type,
        &body,
    );
    assert_eq!(answer.status, 200, "{}", answer.text());
    let options = DetectOptions {
        roi: Some(Roi { x: 120, y: 40, w: 400, h: 400 }),
        top_k: 12,
        min_confidence: 0.02,
        base: Some(30.0),
        scales: vec![1.0, 0.67],
    };
    let named = detector.run(&DetectRequest::encoded(&frame).with_options(options)).unwrap();
    assert!(named.grasps.len() > alone.grasps.len(), "the looser options find more grasps");
    assert_same_detection(&answer.json(), &named, &model, &backend);

    // A made-up scene as a raw JPEG body, every peak kept.
    let jpeg = made_up_jpeg();
    let answer = post(server.addr, "/v1/grasps?top_k=6&min_confidence=0", "image/jpeg", &jpeg);
    assert_eq!(answer.status, 200, "{}", answer.text());
    let options = DetectOptions { top_k: 6, min_confidence: 0.0, ..defaults };
    assert_same_detection(
        &answer.json(),
        &detector.run(&DetectRequest::encoded(&jpeg).with_options(options)).unwrap(),
        &model,
        &backend,
    );
}

/// The binary's server, killed when dropped (a failing test leaves no process behind).
/// `trigrasp serve --backend software` (the binary, as a user starts it) with the shipped
/// weights: a real detection over HTTP from the WGSL kernels, on the adapter
/// `TRIGRASP_REQUIRE_ADAPTER` names where it is set (CI: llvmpipe), equal bit for bit to the
/// library's detector on the same adapter in this process (the native CPU backend's numbers
/// differ from the adapter's in the last bits, so this equality also says which backend served).
#[test]
fn serve_backend_software_answers_what_the_detector_finds_on_that_adapter() {
    let weights = shipped_weights();
    let mut command = Command::new(env!("CARGO_BIN_EXE_trigrasp"));
    command
        .args(["serve", "--backend", "software", "--addr", "127.0.0.1:0", "--weights"])
        .arg(&weights);
    let mut child = ServeProcess::start(command);
    let addr = child.addr;
    wait_until("readiness of serve --backend software", Duration::from_secs(300), || {
        child.read_log();
        assert!(
            child.child.try_wait().unwrap().is_none(),
            "the server exited; log: {:#?}",
            child.log
        );
        get(addr, "/health/ready").status == 200
    });

    let (mut detector, model, backend) = library_detector(&weights, BackendChoice::Software);
    let info = get(addr, "/v1/model").json();
    assert_eq!(info["backend"], backend.as_str(), "{info}");
    let adapter = info["adapter"]["name"].as_str().unwrap_or_else(|| panic!("no adapter: {info}"));
    assert_eq!(info["adapter"]["is_software"], true, "{info}");
    if let Ok(required) = std::env::var("TRIGRASP_REQUIRE_ADAPTER") {
        assert!(
            adapter.to_lowercase().contains(&required.to_lowercase()),
            "serving on {adapter:?}, TRIGRASP_REQUIRE_ADAPTER={required}"
        );
    }
    for (name, query, options) in [
        (
            "pcd0251r.png",
            "top_k=5&min_confidence=0",
            DetectOptions { min_confidence: 0.0, ..DetectOptions::default() },
        ),
        (
            "pcd0289r.png",
            "top_k=3&min_confidence=0&scales=1,0.67",
            DetectOptions {
                top_k: 3,
                min_confidence: 0.0,
                scales: vec![1.0, 0.67],
                ..DetectOptions::default()
            },
        ),
    ] {
        let frame = cornell_frame(name);
        let answer = post_png(addr, &format!("/v1/grasps?{query}"), &frame);
        assert_eq!(answer.status, 200, "{name}: {}", answer.text());
        let json = answer.json();
        assert_eq!(json["image"], serde_json::json!({"width": 640, "height": 480}));
        let alone = detector.run(&DetectRequest::encoded(&frame).with_options(options)).unwrap();
        assert_same_detection(&json, &alone, &model, &backend);
    }
}
