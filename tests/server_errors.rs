//! What the service answers when a request goes wrong: every bad input (bodies, images, content
//! types, query parameters, multipart parts, paths, methods) gets its status and a JSON error
//! with its code, a panicking handler gets 500 `internal` with the server serving on, and slow
//! requests time out with JSON errors (503 `timeout`, 408 `request_timeout`).

mod server_common;

use std::io::Write;
use std::time::{Duration, Instant};

use axum::routing::get as get_route;
use axum::Router;
use image::RgbImage;
use server_common::*;
use trigrasp::server::AppState;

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
