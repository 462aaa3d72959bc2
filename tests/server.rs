//! The grasp service, end to end: a real server on a loopback port with the small test model
//! on the CPU backend, real Cornell frames, every bad input, metrics, concurrency, a full
//! queue, panics, timeouts, and graceful shutdown (in process and by SIGTERM to the binary).

mod server_common;

use std::io::Write;
use std::net::{SocketAddr, TcpStream};
use std::process::Command;
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use axum::routing::get as get_route;
use axum::Router;
use image::codecs::jpeg::JpegEncoder;
use image::{ExtendedColorType, ImageEncoder, RgbImage};
use serde_json::Value;
use server_common::*;
use trigrasp::backend::BackendChoice;
use trigrasp::server::{AppState, Phase, ServerError};

fn encode_jpeg(img: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    JpegEncoder::new_with_quality(&mut out, 90)
        .write_image(img.as_raw(), img.width(), img.height(), ExtendedColorType::Rgb8)
        .unwrap();
    out
}

fn frame_image() -> RgbImage {
    image::load_from_memory(&frame_png()).unwrap().to_rgb8()
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for b in bytes {
        crc ^= u32::from(*b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

/// A PNG whose header declares `width x height` RGB pixels, with an empty data stream: what a
/// decompression bomb looks like until its pixels are decoded.
fn png_header_only(width: u32, height: u32) -> Vec<u8> {
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut chunk = |kind: &[u8], data: &[u8]| {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let typed: Vec<u8> = kind.iter().chain(data).copied().collect();
        out.extend_from_slice(&typed);
        out.extend_from_slice(&crc32(&typed).to_be_bytes());
    };
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&width.to_be_bytes());
    ihdr.extend_from_slice(&height.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    chunk(b"IHDR", &ihdr);
    chunk(b"IDAT", &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]); // an empty zlib stream
    chunk(b"IEND", &[]);
    out
}

/// Checks a detection answer against its image: every grasp (centre, apex, fingers) inside
/// it, confidences in [0, 1] and sorted, the wire fields present.
fn check_detection(json: &Value, width: u32, height: u32, top_k: usize) -> Vec<Value> {
    assert_eq!(json["image"]["width"], width);
    assert_eq!(json["image"]["height"], height);
    assert_eq!(json["model"], "golden-mbv2_aspp1246");
    assert!(json["backend"].as_str().unwrap().starts_with("cpu"), "{}", json["backend"]);
    for stage in ["decode", "preprocess", "inference", "postprocess", "total"] {
        assert!(json["timings_ms"][stage].as_f64().unwrap() >= 0.0, "timing {stage}");
    }
    assert!(json["batch_size"].as_u64().unwrap() >= 1, "batch_size {}", json["batch_size"]);
    let grasps = json["grasps"].as_array().unwrap().clone();
    assert!(
        !grasps.is_empty() && grasps.len() <= top_k,
        "{} grasps for top_k {top_k}",
        grasps.len()
    );
    let mut last = f64::INFINITY;
    for g in &grasps {
        let (x, y) = (g["x"].as_f64().unwrap(), g["y"].as_f64().unwrap());
        assert!(
            (0.0..width as f64).contains(&x) && (0.0..height as f64).contains(&y),
            "grasp centre ({x}, {y}) outside the image"
        );
        let c = g["confidence"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&c) && c <= last, "confidences not in [0, 1] best first");
        last = c;
        let theta = g["theta"].as_f64().unwrap();
        assert!((0.0..std::f64::consts::TAU).contains(&theta));
        assert!((g["theta_deg"].as_f64().unwrap() - theta.to_degrees()).abs() < 1e-3);
        assert!(g["w"].as_f64().unwrap() > 0.0 && g["d"].as_f64().unwrap() > 0.0);
        assert_eq!(g["apex"].as_array().unwrap().len(), 2);
        assert_eq!(g["fingers"].as_array().unwrap().len(), 2);
    }
    grasps
}

#[test]
fn cornell_frames_give_grasps_inside_the_image() {
    let server = TestServer::start(test_config());
    for path in cornell_frames().iter().take(4) {
        let png = std::fs::read(path).unwrap();
        let answer = post_png(server.addr, "/v1/grasps?top_k=3&min_confidence=0", &png);
        assert_eq!(answer.status, 200, "{}: {}", path.display(), answer.text());
        assert_eq!(answer.header("content-type"), Some("application/json"));
        check_detection(&answer.json(), 640, 480, 3);
    }
    // The same frame as JPEG, as a multipart upload, and with every option.
    let jpeg = encode_jpeg(&frame_image());
    let answer = post(server.addr, "/v1/grasps?min_confidence=0", "image/jpeg", &jpeg);
    assert_eq!(answer.status, 200, "{}", answer.text());
    check_detection(&answer.json(), 640, 480, 5);
    let (content_type, body) = multipart(&[("image", "frame.png", "image/png", &frame_png())]);
    let answer = post(server.addr, "/v1/grasps?top_k=2&min_confidence=0", &content_type, &body);
    assert_eq!(answer.status, 200, "{}", answer.text());
    check_detection(&answer.json(), 640, 480, 2);
    let answer = post_png(
        server.addr,
        "/v1/grasps?top_k=4&min_confidence=0&roi=200,100,240,240&base=33",
        &frame_png(),
    );
    assert_eq!(answer.status, 200, "{}", answer.text());
    let json = answer.json();
    assert_eq!(json["roi"], serde_json::json!([200, 100, 240, 240]));
    for g in check_detection(&json, 640, 480, 4) {
        let (x, y) = (g["x"].as_f64().unwrap(), g["y"].as_f64().unwrap());
        assert!(
            (199.0..=440.0).contains(&x) && (99.0..=340.0).contains(&y),
            "grasp ({x}, {y}) outside the ROI"
        );
        assert_eq!(g["d"].as_f64().unwrap(), 33.0);
    }
}

#[test]
fn the_overlay_is_the_image_with_the_triangles_drawn() {
    let server = TestServer::start(test_config());
    let answer = post_png(server.addr, "/v1/grasps/overlay?top_k=3&min_confidence=0", &frame_png());
    assert_eq!(answer.status, 200, "{}", answer.text());
    assert_eq!(answer.header("content-type"), Some("image/png"));
    let count: usize = answer.header("x-grasp-count").unwrap().parse().unwrap();
    assert!((1..=3).contains(&count));
    let drawn = image::load_from_memory(&answer.body).unwrap().to_rgb8();
    let original = frame_image();
    assert_eq!(drawn.dimensions(), original.dimensions());
    let changed = drawn.pixels().zip(original.pixels()).filter(|(a, b)| a != b).count();
    assert!(changed > 100, "only {changed} pixels changed");
}

/// (what, method, path, headers, body, expected status, expected code).
type Case =
    (&'static str, &'static str, String, Vec<(&'static str, String)>, Vec<u8>, u16, &'static str);

#[test]
fn every_bad_input_gets_its_status_and_a_json_error() {
    let server = TestServer::start_with(|c| {
        c.max_body_bytes = 1 << 20;
        c.image_limits.max_pixels = 4_000_000;
    });
    let png = frame_png();
    let jpeg = encode_jpeg(&frame_image());
    let mut seed = 0x2545_F491_4F6C_DD1Du64;
    let mut noise = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed as u8
    };
    let big =
        encode_png(&RgbImage::from_fn(800, 600, |_, _| image::Rgb([noise(), noise(), noise()])));
    assert!(
        png.len() < 1 << 20 && big.len() > 1 << 20,
        "the frame must fit the body limit, the noise image not"
    );
    let gif = b"GIF89a\x01\x00\x01\x00\x80\x00\x00\xff\xff\xff\x00\x00\x00!\xf9\x04\x00\x00\x00\x00\x00,\x00\x00\x00\x00\x01\x00\x01\x00\x00\x02\x02D\x01\x00;".to_vec();
    let (missing_ct, missing_body) = multipart(&[("depth", "x.png", "image/png", &png)]);
    let (unknown_ct, unknown_body) = multipart(&[("file", "x.png", "image/png", &png)]);
    let (text_part_ct, text_part_body) = multipart(&[("image", "x.txt", "text/plain", b"hello")]);
    let ct = |v: &str| vec![("Content-Type", v.to_string())];
    let grasps = |q: &str| format!("/v1/grasps{q}");
    let cases: Vec<Case> = vec![
        ("empty body", "POST", grasps(""), ct("image/png"), vec![], 400, "empty_body"),
        (
            "text, not an image",
            "POST",
            grasps(""),
            ct("image/png"),
            b"hello, I am not an image".to_vec(),
            422,
            "not_an_image",
        ),
        (
            "GIF bytes sent as PNG",
            "POST",
            grasps(""),
            ct("image/png"),
            gif.clone(),
            422,
            "not_an_image",
        ),
        (
            "truncated PNG",
            "POST",
            grasps(""),
            ct("image/png"),
            png[..png.len() / 2].to_vec(),
            422,
            "corrupt_image",
        ),
        (
            "PNG with its data zeroed",
            "POST",
            grasps(""),
            ct("image/png"),
            [&png[..100], &vec![0u8; 4000][..]].concat(),
            422,
            "corrupt_image",
        ),
        (
            "JPEG cut before its scan",
            "POST",
            grasps(""),
            ct("image/jpeg"),
            jpeg[..300].to_vec(),
            422,
            "corrupt_image",
        ),
        (
            "GIF content type",
            "POST",
            grasps(""),
            ct("image/gif"),
            gif,
            415,
            "unsupported_media_type",
        ),
        (
            "text content type",
            "POST",
            grasps(""),
            ct("text/plain"),
            png.clone(),
            415,
            "unsupported_media_type",
        ),
        ("no content type", "POST", grasps(""), vec![], png.clone(), 415, "unsupported_media_type"),
        (
            "form-urlencoded (curl -d)",
            "POST",
            grasps(""),
            ct("application/x-www-form-urlencoded"),
            png.clone(),
            415,
            "unsupported_media_type",
        ),
        (
            "body over the limit",
            "POST",
            grasps(""),
            ct("image/png"),
            big.clone(),
            413,
            "body_too_large",
        ),
        (
            "multipart over the limit",
            "POST",
            grasps(""),
            ct("multipart/form-data; boundary=b"),
            big,
            413,
            "body_too_large",
        ),
        (
            "pixel bomb header",
            "POST",
            grasps(""),
            ct("image/png"),
            png_header_only(100_000, 100_000),
            413,
            "image_too_large",
        ),
        (
            "over the pixel limit",
            "POST",
            grasps(""),
            ct("image/png"),
            png_header_only(2500, 2000),
            413,
            "image_too_large",
        ),
        (
            "ROI outside the image",
            "POST",
            grasps("?roi=600,400,100,100"),
            ct("image/png"),
            png.clone(),
            422,
            "invalid_roi",
        ),
        (
            "ROI syntax",
            "POST",
            grasps("?roi=1,2,three,4"),
            ct("image/png"),
            png.clone(),
            400,
            "invalid_query",
        ),
        (
            "ROI of zero size",
            "POST",
            grasps("?roi=0,0,0,10"),
            ct("image/png"),
            png.clone(),
            400,
            "invalid_query",
        ),
        (
            "top_k zero",
            "POST",
            grasps("?top_k=0"),
            ct("image/png"),
            png.clone(),
            400,
            "invalid_query",
        ),
        (
            "top_k too large",
            "POST",
            grasps("?top_k=1000"),
            ct("image/png"),
            png.clone(),
            400,
            "invalid_query",
        ),
        (
            "top_k not a number",
            "POST",
            grasps("?top_k=five"),
            ct("image/png"),
            png.clone(),
            400,
            "invalid_query",
        ),
        (
            "min_confidence over 1",
            "POST",
            grasps("?min_confidence=1.5"),
            ct("image/png"),
            png.clone(),
            400,
            "invalid_query",
        ),
        (
            "negative base",
            "POST",
            grasps("?base=-3"),
            ct("image/png"),
            png.clone(),
            400,
            "invalid_query",
        ),
        (
            "unknown parameter",
            "POST",
            grasps("?topk=3"),
            ct("image/png"),
            png.clone(),
            400,
            "invalid_query",
        ),
        (
            "multipart with an unknown field",
            "POST",
            grasps(""),
            vec![("Content-Type", unknown_ct)],
            unknown_body,
            400,
            "invalid_multipart",
        ),
        (
            "multipart without image",
            "POST",
            grasps(""),
            vec![("Content-Type", missing_ct)],
            missing_body,
            400,
            "missing_image",
        ),
        (
            "multipart image part of text",
            "POST",
            grasps(""),
            vec![("Content-Type", text_part_ct)],
            text_part_body,
            415,
            "unsupported_media_type",
        ),
        (
            "multipart without boundary",
            "POST",
            grasps(""),
            ct("multipart/form-data"),
            png.clone(),
            400,
            "invalid_multipart",
        ),
        (
            "multipart garbage",
            "POST",
            grasps(""),
            ct("multipart/form-data; boundary=zz"),
            b"not multipart at all".to_vec(),
            400,
            "invalid_multipart",
        ),
        (
            "overlay: corrupt PNG",
            "POST",
            "/v1/grasps/overlay".into(),
            ct("image/png"),
            png[..1000].to_vec(),
            422,
            "corrupt_image",
        ),
        ("unknown path", "GET", "/v2/grasps".into(), vec![], vec![], 404, "not_found"),
        ("wrong method", "GET", grasps(""), vec![], vec![], 405, "method_not_allowed"),
    ];
    for (what, method, path, headers, body, status, code) in cases {
        let headers: Vec<(&str, &str)> = headers.iter().map(|(n, v)| (*n, v.as_str())).collect();
        let answer = request(server.addr, method, &path, &headers, &body);
        assert_eq!(answer.status, status, "{what}: {}", answer.text());
        assert_eq!(answer.error_code(), code, "{what}");
        assert_eq!(answer.header("content-type"), Some("application/json"), "{what}");
        assert!(answer.header("x-request-id").is_some(), "{what}: no request id");
    }
    // A chunked body over the limit (no Content-Length to check up front).
    let mut stream = connect(server.addr);
    let head = "POST /v1/grasps HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Type: image/png\r\nTransfer-Encoding: chunked\r\n\r\n";
    stream.write_all(head.as_bytes()).unwrap();
    for _ in 0..80 {
        if stream.write_all(format!("{:x}\r\n", 16 << 10).as_bytes()).is_err()
            || stream.write_all(&[7u8; 16 << 10]).is_err()
        {
            break;
        }
        let _ = stream.write_all(b"\r\n");
    }
    let _ = stream.write_all(b"0\r\n\r\n");
    let answer = read_answer(&mut stream);
    assert_eq!((answer.status, answer.error_code().as_str()), (413, "body_too_large"));
    // After all that, the server serves as before.
    let answer = post_png(server.addr, "/v1/grasps?min_confidence=0", &png);
    assert_eq!(answer.status, 200, "{}", answer.text());
}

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
fn concurrent_requests_all_succeed_with_the_same_answers() {
    let server = TestServer::start_with(|c| {
        c.workers = 2;
        c.queue = 32;
    });
    let frames: Vec<Vec<u8>> =
        cornell_frames().iter().take(4).map(|p| std::fs::read(p).unwrap()).collect();
    let expected: Vec<Value> = frames
        .iter()
        .map(|f| post_png(server.addr, "/v1/grasps?min_confidence=0", f).json()["grasps"].clone())
        .collect();
    let clients = 16;
    let start = Instant::now();
    let answers = post_all_at_once(
        server.addr,
        "/v1/grasps?min_confidence=0",
        (0..clients).map(|i| frames[i % frames.len()].clone()).collect(),
    );
    let elapsed = start.elapsed();
    let mut ids = std::collections::HashSet::new();
    for (i, answer) in answers.iter().enumerate() {
        assert_eq!(answer.status, 200, "client {i}: {}", answer.text());
        assert_eq!(
            answer.json()["grasps"],
            expected[i % frames.len()],
            "client {i} got another frame's grasps"
        );
        assert!(
            ids.insert(answer.header("x-request-id").unwrap().to_string()),
            "request ids must differ"
        );
    }
    println!(
        "{clients} concurrent requests, 2 workers: {:.0} ms in all, {:.1} requests/s",
        elapsed.as_secs_f64() * 1e3,
        clients as f64 / elapsed.as_secs_f64()
    );
}

/// The count of `trigrasp_batch_size` observations above 1 in the metrics text.
fn batched_requests(addr: SocketAddr) -> u64 {
    let text = get(addr, "/metrics").text();
    let value = |line: &str| -> u64 {
        text.lines()
            .find_map(|l| l.strip_prefix(line))
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or_else(|| panic!("no {line} in the metrics"))
    };
    value("trigrasp_batch_size_count") - value("trigrasp_batch_size_bucket{le=\"1\"}")
}

#[test]
fn concurrent_requests_batched_get_the_grasps_they_get_alone() {
    let server = TestServer::start_with(|c| {
        c.workers = 1;
        c.queue = 32;
        c.max_batch = trigrasp::server::MaxBatch::Fixed(4);
        c.batch_wait = Duration::from_millis(50);
    });
    let model = get(server.addr, "/v1/model").json();
    assert_eq!(
        (model["max_batch"].as_u64(), model["batch_wait_us"].as_u64()),
        (Some(4), Some(50_000))
    );
    let frames: Vec<Vec<u8>> =
        cornell_frames().iter().take(4).map(|p| std::fs::read(p).unwrap()).collect();
    // Requests of different options: each keeps its own top_k and threshold in a batch.
    let paths = [
        "/v1/grasps?min_confidence=0&top_k=7",
        "/v1/grasps?min_confidence=0.2&top_k=3",
        "/v1/grasps?top_k=1",
        "/v1/grasps?min_confidence=0.05&top_k=20&base=12",
    ];
    // One at a time: each request runs alone (batch 1).
    let alone: Vec<Value> = (0..4)
        .map(|i| {
            let answer = post_png(server.addr, paths[i], &frames[i]).json();
            assert_eq!(answer["batch_size"], 1, "a lone request runs alone");
            answer["grasps"].clone()
        })
        .collect();
    assert_eq!(batched_requests(server.addr), 0);
    // All at once, several rounds: the worker gathers them (50 ms wait) into batches.
    let mut batched = 0;
    for round in 0..5 {
        let barrier = Arc::new(Barrier::new(8));
        let handles: Vec<_> = (0..8)
            .map(|i| {
                let (barrier, png, path) = (barrier.clone(), frames[i % 4].clone(), paths[i % 4]);
                let addr = server.addr;
                std::thread::spawn(move || {
                    barrier.wait();
                    post_png(addr, path, &png)
                })
            })
            .collect();
        for (i, h) in handles.into_iter().enumerate() {
            let answer = h.join().unwrap();
            assert_eq!(answer.status, 200, "round {round}, client {i}: {}", answer.text());
            let json = answer.json();
            assert_eq!(json["grasps"], alone[i % 4], "round {round}, client {i}: batched != alone");
            let size = json["batch_size"].as_u64().unwrap();
            assert!((1..=4).contains(&size), "batch_size {size} within --max-batch 4");
            batched += u64::from(size > 1);
        }
        if batched > 0 {
            break;
        }
    }
    assert!(batched > 0, "8 requests at once with a 50 ms wait were never batched");
    assert_eq!(batched_requests(server.addr), batched, "the histogram counts the batched requests");

    // A bad image among batched requests fails alone, with its own status; the rest answer.
    let mut bodies: Vec<Vec<u8>> = frames[..3].to_vec();
    bodies.push(frames[3][..frames[3].len() / 2].to_vec()); // a truncated PNG
    let barrier = Arc::new(Barrier::new(bodies.len()));
    let handles: Vec<_> = bodies
        .into_iter()
        .enumerate()
        .map(|(i, png)| {
            let (barrier, addr) = (barrier.clone(), server.addr);
            std::thread::spawn(move || {
                barrier.wait();
                post_png(addr, paths[i], &png)
            })
        })
        .collect();
    for (i, h) in handles.into_iter().enumerate() {
        let answer = h.join().unwrap();
        if i == 3 {
            assert_eq!(answer.status, 422, "the truncated PNG: {}", answer.text());
            assert_eq!(answer.json()["error"]["code"], "corrupt_image");
        } else {
            assert_eq!(answer.status, 200, "client {i} beside a bad image: {}", answer.text());
            assert_eq!(answer.json()["grasps"], alone[i], "client {i} beside a bad image");
        }
    }
}

#[test]
fn a_full_queue_answers_503_with_retry_after() {
    let server = TestServer::start_with(|c| {
        c.queue = 1;
        c.retry_after_s = 3;
    });
    // A large image keeps the one worker busy decoding it.
    let png = encode_png(&RgbImage::from_fn(1600, 1200, |x, y| {
        image::Rgb([(x ^ y) as u8, (x * 3) as u8, (y * 5) as u8])
    }));
    let clients = 12;
    let answers = post_all_at_once(server.addr, "/v1/grasps", vec![png; clients]);
    let ok = answers.iter().filter(|a| a.status == 200).count();
    let busy: Vec<_> = answers.iter().filter(|a| a.status == 503).collect();
    assert_eq!(
        ok + busy.len(),
        clients,
        "only 200 or 503: {:?}",
        answers.iter().map(|a| a.status).collect::<Vec<_>>()
    );
    assert!(ok >= 1 && !busy.is_empty(), "{ok} served, {} refused", busy.len());
    for a in &busy {
        assert_eq!(a.error_code(), "queue_full");
        assert_eq!(a.header("retry-after"), Some("3"));
    }
    let text = get(server.addr, "/metrics").text();
    assert_eq!(metric(&text, "trigrasp_queue_full_total"), Some(busy.len() as f64));
    println!(
        "{clients} simultaneous requests, queue 1: {ok} served, {} refused with 503",
        busy.len()
    );
}

#[test]
fn too_many_requests_in_progress_get_503_overloaded_and_a_slow_upload_holds_no_slot() {
    let server = TestServer::start_with(|c| {
        c.max_in_flight = 1;
        c.queue = 64;
    });
    let png = frame_png();
    // A slow upload is not counted against max_in_flight while its body arrives.
    let mut slow = start_slow_upload(server.addr, &png);
    server.wait_in_progress(1);
    assert_eq!(post_png(server.addr, "/v1/grasps", &png).status, 200, "the upload holds no slot");
    slow.write_all(&png[png.len() / 2..]).unwrap();
    assert_eq!(read_answer(&mut slow).status, 200);
    // Requests whose bodies are in compete for the one slot.
    let answers = post_all_at_once(server.addr, "/v1/grasps", vec![png.clone(); 8]);
    let refused: Vec<_> = answers.iter().filter(|a| a.status == 503).collect();
    assert!(answers.iter().all(|a| a.status == 200 || a.status == 503));
    assert!(!refused.is_empty(), "one slot, 8 at once: some are refused");
    for a in &refused {
        assert_eq!(a.error_code(), "overloaded");
        assert_eq!(a.header("retry-after"), Some("1"));
    }
    assert_eq!(post_png(server.addr, "/v1/grasps", &png).status, 200, "the permit is given back");
}

#[test]
fn a_panicking_handler_gives_500_and_the_server_goes_on() {
    let extra: Router<AppState> =
        Router::new().route("/test/panic", get_route(|| async { panic!("boom") as &'static str }));
    let server = TestServer::spawn(test_config(), extra);
    server.wait_ready();
    for _ in 0..2 {
        let answer = get(server.addr, "/test/panic");
        assert_eq!((answer.status, answer.error_code().as_str()), (500, "internal"));
    }
    assert_eq!(get(server.addr, "/health/live").status, 200);
    assert_eq!(post_png(server.addr, "/v1/grasps", &frame_png()).status, 200);
    let text = get(server.addr, "/metrics").text();
    assert_eq!(
        metric(
            &text,
            r#"trigrasp_http_requests_total{route="/test/panic",method="GET",status="500"}"#
        ),
        Some(2.0)
    );
}

#[test]
fn slow_requests_time_out_with_json_errors() {
    let server = TestServer::start_with(|c| {
        c.request_timeout = Duration::from_millis(1);
        // The outer timeout, not the body rate, is what this test is about.
        c.connections.min_body_rate = 0;
    });
    // The model cannot answer within 1 ms: the handler gives up with 503.
    let answer = post_png(server.addr, "/v1/grasps", &frame_png());
    assert_eq!((answer.status, answer.error_code().as_str()), (503, "timeout"));
    assert!(answer.header("retry-after").is_some());
    // A client that stops sending its body gets 408 from the outer timeout.
    let mut stream = connect(server.addr);
    stream
        .write_all(
            head("POST", "/v1/grasps", &[("Content-Type", "image/png")], Some(1000)).as_bytes(),
        )
        .unwrap();
    stream.write_all(&[0x89, b'P']).unwrap();
    let start = Instant::now();
    let answer = read_answer(&mut stream);
    assert_eq!((answer.status, answer.error_code().as_str()), (408, "request_timeout"));
    assert!(start.elapsed() < Duration::from_secs(10));
}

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

/// Sends the head and the first half of a grasp request; the caller sends the rest.
fn start_slow_upload(addr: SocketAddr, png: &[u8]) -> TcpStream {
    let mut stream = connect(addr);
    stream
        .write_all(
            head(
                "POST",
                "/v1/grasps?min_confidence=0",
                &[("Content-Type", "image/png")],
                Some(png.len()),
            )
            .as_bytes(),
        )
        .unwrap();
    stream.write_all(&png[..png.len() / 2]).unwrap();
    stream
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

/// `POST /v1/grasps` with a multipart `depth` (16-bit PNG, mm) and `camera` (JSON) part: the
/// grasps come in metres; the cell's `--camera-config` stands in for a missing `camera` part;
/// bad parts are refused with their codes; `scales` gives multi-scale grasps with their scale.
#[test]
fn depth_parts_give_grasps_in_metres_and_bad_ones_their_codes() {
    let raw = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/cornell/raw");
    let (image, depth) = (
        std::fs::read(raw.join("pcd0100r.png")).unwrap(),
        std::fs::read(raw.join("pcd0100d.png")).unwrap(),
    );
    let camera = br#"{"intrinsics": {"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5}}"#;
    let server = TestServer::start(test_config());
    let send = |addr, query: &str, parts: &[(&str, &str, &str, &[u8])]| {
        let (content_type, body) = multipart(parts);
        post(addr, &format!("/v1/grasps?{query}"), &content_type, &body)
    };
    let full: [(&str, &str, &str, &[u8]); 3] = [
        ("image", "r.png", "image/png", &image),
        ("depth", "d.png", "image/png", &depth),
        ("camera", "camera.json", "application/json", camera),
    ];
    let answer = send(server.addr, "top_k=3&min_confidence=0", &full);
    assert_eq!(answer.status, 200, "{}", answer.text());
    for g in answer.json()["grasps"].as_array().unwrap() {
        let s = &g["spatial"];
        assert!((0.5..2.1).contains(&s["depth_m"].as_f64().unwrap()), "{s}");
        assert_eq!(s["camera"]["pose"]["rotation"].as_array().unwrap().len(), 3);
    }
    // The region chosen from depth: Cornell's table at the training scale, the crops' 321-pixel
    // window (tests/depth_roi.rs), about the default square's centre.
    let answer = send(server.addr, "roi=auto-depth&top_k=2&min_confidence=0", &full);
    assert_eq!(answer.status, 200, "{}", answer.text());
    let roi: Vec<u64> =
        answer.json()["roi"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    assert!((315..=330).contains(&roi[2]) && roi[2] == roi[3], "roi {roi:?}");
    assert!((155..=165).contains(&roi[0]) && (75..=85).contains(&roi[1]), "roi {roi:?}");
    // roi=auto-depth without a depth part: 422 missing_depth, saying what to send.
    let answer = post_png(server.addr, "/v1/grasps?roi=auto-depth", &image);
    assert_eq!(
        (answer.status, answer.json()["error"]["code"].as_str()),
        (422, Some("missing_depth"))
    );
    assert!(answer.text().contains("depth"), "{}", answer.text());
    // A depth image of another size than the picture: 422 invalid_depth.
    let small = {
        let mut png = Vec::new();
        image::DynamicImage::ImageLuma16(image::ImageBuffer::from_pixel(
            64,
            48,
            image::Luma([1000u16]),
        ))
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
        png
    };
    let misaligned: [(&str, &str, &str, &[u8]); 3] =
        [full[0], ("depth", "d.png", "image/png", &small), full[2]];
    let answer = send(server.addr, "roi=auto-depth", &misaligned);
    assert_eq!(
        (answer.status, answer.json()["error"]["code"].as_str()),
        (422, Some("invalid_depth"))
    );
    // Without the camera part, and no --camera-config: 400 missing_camera.
    let answer = send(server.addr, "", &full[..2]);
    assert_eq!(
        (answer.status, answer.json()["error"]["code"].as_str()),
        (400, Some("missing_camera"))
    );
    // A camera part that is not a camera, and an 8-bit "depth".
    let bad_camera: [(&str, &str, &str, &[u8]); 3] = [
        full[0],
        full[1],
        (
            "camera",
            "c.json",
            "application/json",
            br#"{"intrinsics": {"fx": 0, "fy": 1, "cx": 0, "cy": 0}}"#,
        ),
    ];
    let answer = send(server.addr, "", &bad_camera);
    assert_eq!(
        (answer.status, answer.json()["error"]["code"].as_str()),
        (422, Some("invalid_camera"))
    );
    let colour_as_depth: [(&str, &str, &str, &[u8]); 3] =
        [full[0], ("depth", "d.png", "image/png", &image), full[2]];
    let answer = send(server.addr, "", &colour_as_depth);
    assert_eq!(
        (answer.status, answer.json()["error"]["code"].as_str()),
        (422, Some("invalid_depth"))
    );
    // Multi-scale: every grasp says the scale it came from; one scale: no such field.
    let answer = post_png(server.addr, "/v1/grasps?scales=1,0.67&min_confidence=0", &image);
    assert_eq!(answer.status, 200, "{}", answer.text());
    let grasps = answer.json()["grasps"].as_array().unwrap().clone();
    assert!(grasps.iter().all(|g| [1.0, 0.67].contains(&(g["scale"].as_f64().unwrap() as f32))));
    let answer = post_png(server.addr, "/v1/grasps?scales=auto&min_confidence=0", &image);
    assert_eq!(answer.status, 200, "{}", answer.text());
    let grasps = answer.json()["grasps"].as_array().unwrap().clone();
    assert!(grasps.iter().all(|g| [1.0, 0.67].contains(&(g["scale"].as_f64().unwrap() as f32))));
    let answer = post_png(server.addr, "/v1/grasps?scales=9", &image);
    assert_eq!(
        (answer.status, answer.json()["error"]["code"].as_str()),
        (400, Some("invalid_query"))
    );
    drop(server);
    // The cell's camera from --camera-config.
    let server = TestServer::start_with(|c| {
        c.camera = Some(
            trigrasp::grasp::spatial::CameraSetup::from_json(std::str::from_utf8(camera).unwrap())
                .unwrap(),
        )
    });
    let answer = send(server.addr, "reject_infeasible=true", &full[..2]);
    assert_eq!(answer.status, 200, "{}", answer.text());
    assert!(answer.json()["grasps"]
        .as_array()
        .unwrap()
        .iter()
        .all(|g| g["spatial"]["feasible"] == true));
}

fn cornell_raw(name: &str) -> Vec<u8> {
    let raw = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/cornell/raw");
    std::fs::read(raw.join(name)).unwrap()
}

/// The grasps of a `/v1/grasps` answer as the library's type (the JSON's f32 values round-trip).
fn grasps_of(json: &Value) -> Vec<trigrasp::grasp::Grasp> {
    let f = |g: &Value, k: &str| g[k].as_f64().unwrap() as f32;
    json["grasps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| {
            let theta = f(g, "theta");
            trigrasp::grasp::Grasp::new(
                f(g, "x"),
                f(g, "y"),
                theta,
                f(g, "w"),
                f(g, "d"),
                f(g, "confidence"),
            )
        })
        .collect()
}

/// The checks of a `/v1/grasps` answer with depth, from each grasp's `spatial.flags`.
fn checks_of(json: &Value) -> Vec<trigrasp::grasp::spatial::Feasibility> {
    json["grasps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| {
            let flag = |k: &str| g["spatial"]["flags"][k].as_bool().unwrap();
            trigrasp::grasp::spatial::Feasibility {
                no_valid_depth: flag("no_valid_depth"),
                depth_unreliable: flag("depth_unreliable"),
                opening_out_of_range: flag("opening_out_of_range"),
                finger_collision: flag("finger_collision"),
            }
        })
        .collect()
}

/// The colour-only overlay is what it always was: the image with `draw_grasps` of the answer's
/// grasps (the unchanged drawing function, so the same bytes as before depth existed). With
/// depth, grasps failing a check are drawn dashed in the infeasible colour with the legend:
/// exactly `draw_checked` of the answer's grasps and flags, and not the plain drawing.
#[test]
fn the_overlay_is_unchanged_without_depth_and_shows_the_failed_checks_with_it() {
    use trigrasp::grasp::{decode_image, draw_checked, draw_grasps, ImageLimits, OverlayStyle};
    let server = TestServer::start(test_config());
    let image = cornell_raw("pcd0100r.png");
    let frame = decode_image(&image, &ImageLimits::default()).unwrap();
    let query = "top_k=4&min_confidence=0";
    let answer = post_png(server.addr, &format!("/v1/grasps?{query}"), &image);
    assert_eq!(answer.status, 200, "{}", answer.text());
    let grasps = grasps_of(&answer.json());
    assert_eq!(grasps.len(), 4);
    let drawn = post_png(server.addr, &format!("/v1/grasps/overlay?{query}"), &image);
    assert_eq!(drawn.status, 200);
    let mut expected = frame.clone();
    draw_grasps(&mut expected, &grasps, &OverlayStyle::default());
    let got = image::load_from_memory(&drawn.body).unwrap().to_rgb8();
    assert_eq!(got, expected, "the colour-only overlay changed");

    // With depth and a gripper that opens at most 2 cm: every grasp fails opening_out_of_range.
    let camera = br#"{"intrinsics": {"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5},
        "gripper": {"base_m": 0.04, "opening_min_m": 0.0, "opening_max_m": 0.02, "clearance_m": 0.01}}"#;
    let depth = cornell_raw("pcd0100d.png");
    let parts: [(&str, &str, &str, &[u8]); 3] = [
        ("image", "r.png", "image/png", &image),
        ("depth", "d.png", "image/png", &depth),
        ("camera", "c.json", "application/json", camera),
    ];
    let (content_type, body) = multipart(&parts);
    let answer = post(server.addr, &format!("/v1/grasps?{query}"), &content_type, &body);
    assert_eq!(answer.status, 200, "{}", answer.text());
    let json = answer.json();
    let (grasps, checks) = (grasps_of(&json), checks_of(&json));
    assert!(checks.iter().all(|c| c.opening_out_of_range), "{json}");
    let drawn = post(server.addr, &format!("/v1/grasps/overlay?{query}"), &content_type, &body);
    assert_eq!(drawn.status, 200, "{}", drawn.text());
    let got = image::load_from_memory(&drawn.body).unwrap().to_rgb8();
    let mut expected = frame.clone();
    draw_checked(&mut expected, &grasps, Some(&checks), &OverlayStyle::default());
    assert_eq!(got, expected);
    let mut plain = frame.clone();
    draw_grasps(&mut plain, &grasps, &OverlayStyle::default());
    assert_ne!(got, plain, "the failed checks are not shown");
    let red = got.pixels().filter(|p| **p == trigrasp::grasp::INFEASIBLE_COLOUR).count();
    assert!(red > 200, "{red} pixels in the infeasible colour");
}

/// Every bad depth or camera input through HTTP is a clear 4xx naming the problem; the camera
/// can come as the `camera` query parameter (URL-encoded JSON) instead of a part; a float TIFF
/// depth part, and raw f32 metres with `depth_size=WxH`, work like the 16-bit PNG.
#[test]
fn bad_depth_and_camera_inputs_are_4xx_and_the_camera_may_be_a_query_parameter() {
    let server = TestServer::start(test_config());
    let image = cornell_raw("pcd0100r.png");
    let depth = cornell_raw("pcd0100d.png");
    let kinect = r#"{"intrinsics": {"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5}}"#;
    let send = |query: &str, depth: (&str, &[u8]), camera: Option<&str>| {
        let mut parts: Vec<(&str, &str, &str, &[u8])> =
            vec![("image", "r.png", "image/png", &image), ("depth", "d", depth.0, depth.1)];
        if let Some(c) = camera {
            parts.push(("camera", "c.json", "application/json", c.as_bytes()));
        }
        let (content_type, body) = multipart(&parts);
        post(server.addr, &format!("/v1/grasps?top_k=2&{query}"), &content_type, &body)
    };
    let code =
        |a: &Answer| (a.status, a.json()["error"]["code"].as_str().unwrap_or("").to_string());
    let png16 = |w: u32, h: u32, v: u16| {
        let mut png = Vec::new();
        image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(w, h, image::Luma([v]))
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        png
    };
    let float_tiff = |values: &[f32]| {
        let mut bytes = std::io::Cursor::new(Vec::new());
        tiff::encoder::TiffEncoder::new(&mut bytes)
            .unwrap()
            .write_image::<tiff::encoder::colortype::Gray32Float>(640, 480, values)
            .unwrap();
        bytes.into_inner()
    };
    let mut grey8 = Vec::new();
    image::GrayImage::from_pixel(640, 480, image::Luma([100]))
        .write_to(&mut std::io::Cursor::new(&mut grey8), image::ImageFormat::Png)
        .unwrap();
    let (small, zeros, nan) =
        (png16(320, 240, 1000), png16(640, 480, 0), float_tiff(&vec![f32::NAN; 640 * 480]));
    for (what, depth, message) in [
        ("another size", ("image/png", &small[..]), "320x240"),
        ("all zero", ("image/png", &zeros[..]), "no valid reading"),
        ("all NaN", ("image/tiff", &nan[..]), "no valid reading"),
        ("8-bit", ("image/png", &grey8[..]), "16-bit"),
    ] {
        let a = send("", depth, Some(kinect));
        assert_eq!(code(&a), (422, "invalid_depth".into()), "{what}: {}", a.text());
        let m = a.json()["error"]["message"].as_str().unwrap().to_string();
        assert!(m.contains(message), "{what}: {m}");
    }
    let with = |extra: &str| kinect.replacen("}}", &format!("}}, {extra}}}"), 1);
    for (what, camera) in [
        ("no intrinsics", r#"{"depth_scale": 0.001}"#.to_string()),
        ("absurd fx", kinect.replace("\"fx\": 525", "\"fx\": 1e9")),
        ("negative fy", kinect.replace("\"fy\": 525", "\"fy\": -5")),
        ("zero depth scale", with(r#""depth_scale": 0"#)),
        (
            "non-rigid pose",
            with(r#""camera_pose": {"matrix": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#),
        ),
        (
            "empty opening range",
            with(
                r#""gripper": {"base_m": 0.04, "opening_min_m": 0.2, "opening_max_m": 0.1, "clearance_m": 0.01}"#,
            ),
        ),
        ("unknown field", with(r#""fov": 60"#)),
        ("not JSON", "fx=525".into()),
    ] {
        let a = send("", ("image/png", &depth), Some(&camera));
        assert_eq!(code(&a), (422, "invalid_camera".into()), "{what} ({camera}): {}", a.text());
        assert!(serde_json::from_str::<Value>(&camera).is_ok() || what == "not JSON", "{camera}");
    }
    // The camera as a query parameter: the same grasps as with the part.
    let encoded: String =
        kinect
            .bytes()
            .map(|b| {
                if b.is_ascii_alphanumeric() {
                    (b as char).to_string()
                } else {
                    format!("%{b:02X}")
                }
            })
            .collect();
    let by_part = send("min_confidence=0", ("image/png", &depth), Some(kinect));
    let by_query = send(&format!("min_confidence=0&camera={encoded}"), ("image/png", &depth), None);
    assert_eq!((by_part.status, by_query.status), (200, 200), "{}", by_query.text());
    assert_eq!(by_part.json()["grasps"], by_query.json()["grasps"]);
    assert!(by_query.json()["grasps"][0]["spatial"]["depth_m"].as_f64().is_some());
    let a = send(&format!("camera={encoded}"), ("image/png", &depth), Some(kinect));
    assert_eq!(code(&a), (422, "invalid_camera".into()), "given twice: {}", a.text());
    let a = send("camera=%7B%22fx%22%3A1%7D", ("image/png", &depth), None);
    assert_eq!(code(&a), (422, "invalid_camera".into()), "{}", a.text());
    let a = post_png(server.addr, &format!("/v1/grasps?camera={encoded}"), &image);
    assert_eq!(code(&a), (422, "missing_depth".into()), "camera without depth: {}", a.text());
    // The same depth as a float TIFF in metres: the same grasps in metres.
    let metres: Vec<f32> = image::load_from_memory(&depth)
        .unwrap()
        .into_luma16()
        .into_raw()
        .into_iter()
        .map(|mm| f32::from(mm) * 0.001)
        .collect();
    let by_tiff = send("min_confidence=0", ("image/tiff", &float_tiff(&metres)), Some(kinect));
    assert_eq!(by_tiff.status, 200, "{}", by_tiff.text());
    assert_eq!(by_part.json()["grasps"], by_tiff.json()["grasps"]);
    // And as raw little-endian f32 metres with depth_size; a wrong size or a bad one refused.
    let raw: Vec<u8> = metres.iter().flat_map(|z| z.to_le_bytes()).collect();
    let octets = "application/octet-stream";
    let by_raw = send("min_confidence=0&depth_size=640x480", (octets, &raw), Some(kinect));
    assert_eq!(by_raw.status, 200, "{}", by_raw.text());
    assert_eq!(by_part.json()["grasps"], by_raw.json()["grasps"]);
    let a = send("depth_size=640x479", (octets, &raw), Some(kinect));
    assert_eq!(code(&a), (422, "invalid_depth".into()), "{}", a.text());
    for bad in ["640", "0x480", "axb", "640x480x3", "+640x480", "0640x480", "1234567x1"] {
        let a = send(&format!("depth_size={bad}"), (octets, &raw), Some(kinect));
        assert_eq!(code(&a), (400, "invalid_query".into()), "{bad}: {}", a.text());
    }
    let a = post_png(server.addr, "/v1/grasps?depth_size=640x480", &image);
    assert_eq!(code(&a), (422, "missing_depth".into()), "depth_size without depth: {}", a.text());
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
