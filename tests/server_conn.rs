//! The connection layer under hostile or broken clients (SPEC section 4): header and idle
//! timeouts, the connection cap, slow and oversized bodies, refusals that keep the protocol
//! clean, protocol-level errors as the error JSON, API keys and CORS. Each test ends by
//! checking the server still answers. The heavier attacks (thousands of connections, fuzzing,
//! drain under load) are in tests/attack (run by .ci/run).

mod server_common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use server_common::*;

/// An answer on a keep-alive connection (the request asks for nothing about the connection).
fn keep_alive_request(
    stream: &mut TcpStream,
    method: &str,
    path: &str,
    extra: &[(&str, &str)],
    body: &[u8],
) -> Answer {
    let mut text = format!("{method} {path} HTTP/1.1\r\nHost: localhost\r\n");
    for (n, v) in extra {
        text.push_str(&format!("{n}: {v}\r\n"));
    }
    if method != "GET" {
        text.push_str(&format!("Content-Length: {}\r\n", body.len()));
    }
    text.push_str("\r\n");
    stream.write_all(text.as_bytes()).unwrap();
    let _ = stream.write_all(body);
    read_answer(stream)
}

/// Whether the server closed `stream` (reads EOF or a reset within `within`).
fn closed_within(stream: &mut TcpStream, within: Duration) -> bool {
    stream.set_read_timeout(Some(within)).unwrap();
    let mut buf = [0u8; 4096];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e)
                if e.kind() == std::io::ErrorKind::WouldBlock
                    || e.kind() == std::io::ErrorKind::TimedOut =>
            {
                return false
            }
            Err(_) => return true,
        }
    }
}

fn assert_alive(addr: SocketAddr) {
    let live = get(addr, "/health/live");
    assert_eq!(live.status, 200, "the server must still answer: {}", live.text());
}

#[test]
fn headers_that_do_not_arrive_in_time_get_408_json_and_the_connection_closes() {
    let server =
        TestServer::start_with(|c| c.connections.header_timeout = Duration::from_millis(400));
    let mut slow = connect(server.addr);
    slow.write_all(b"GET /health/live HTTP/1.1\r\nHost: x\r\n").unwrap();
    let started = Instant::now();
    let answer = read_answer(&mut slow);
    assert!(started.elapsed() < Duration::from_secs(5), "closed after {:?}", started.elapsed());
    assert_eq!((answer.status, answer.error_code().as_str()), (408, "header_timeout"));
    assert_eq!(answer.header("connection"), Some("close"));
    assert!(closed_within(&mut slow, Duration::from_secs(2)));
    let text = get(server.addr, "/metrics").text();
    assert_eq!(metric(&text, r#"trigrasp_connections_total{outcome="header_timeout"}"#), Some(1.0));
    assert_alive(server.addr);
}

#[test]
fn an_idle_keep_alive_connection_is_closed_after_the_keep_alive_timeout() {
    let server =
        TestServer::start_with(|c| c.connections.keep_alive_timeout = Duration::from_millis(500));
    let mut stream = connect(server.addr);
    assert_eq!(keep_alive_request(&mut stream, "GET", "/health/live", &[], &[]).status, 200);
    // Reused at once: still open.
    assert_eq!(keep_alive_request(&mut stream, "GET", "/health/live", &[], &[]).status, 200);
    let started = Instant::now();
    assert!(closed_within(&mut stream, Duration::from_secs(5)), "an idle connection stays open");
    assert!(
        started.elapsed() >= Duration::from_millis(400),
        "closed too early: {:?}",
        started.elapsed()
    );
    assert_alive(server.addr);
}

#[test]
fn at_the_connection_cap_stalled_connections_make_room_and_busy_ones_refuse_new_ones() {
    let server = TestServer::start_with(|c| c.connections.max_connections = 8);
    let addr = server.addr;
    // Eight connections stalled inside their headers fill the cap...
    let mut stalled: Vec<TcpStream> = (0..8)
        .map(|_| {
            let mut s = connect(addr);
            s.write_all(b"GET /health/live HTTP/1.1\r\nHost: x\r\nX-Slow: ").unwrap();
            s
        })
        .collect();
    wait_until("8 open connections", WAIT, || server.state.metrics().open_connections() == 8);
    // ...and four more stalled ones each close the oldest stalled one...
    for _ in 0..4 {
        let mut s = connect(addr);
        s.write_all(b"GET /health/live HTTP/1.1\r\nHost: x\r\nX-Slow: ").unwrap();
        stalled.push(s);
    }
    for oldest in &mut stalled[..4] {
        assert!(closed_within(oldest, Duration::from_secs(5)), "an oldest stalled one stays open");
    }
    // ...yet probes and grasp requests are served.
    for _ in 0..3 {
        assert_eq!(get(addr, "/health/live").status, 200);
    }
    assert_eq!(post_png(addr, "/v1/grasps", &frame_png()).status, 200);
    let text = get(addr, "/metrics").text();
    assert!(metric(&text, r#"trigrasp_connections_total{outcome="evicted"}"#).unwrap() >= 5.0);
    drop(stalled);

    // Eight slow uploads (requests in progress) are not evicted: a ninth connection gets 503.
    let png = frame_png();
    let busy: Vec<TcpStream> = (0..8)
        .map(|_| {
            let mut s = connect(addr);
            s.write_all(
                head("POST", "/v1/grasps", &[("Content-Type", "image/png")], Some(png.len()))
                    .as_bytes(),
            )
            .unwrap();
            s.write_all(&png[..1000]).unwrap();
            s
        })
        .collect();
    wait_until("8 uploads in progress", WAIT, || server.state.metrics().in_flight() == 8);
    let refused = get(addr, "/health/live");
    assert_eq!((refused.status, refused.error_code().as_str()), (503, "overloaded"));
    assert_eq!(refused.header("retry-after"), Some("1"));
    drop(busy);
    wait_until("the uploads to go", WAIT, || get(addr, "/health/live").status == 200);
}

#[test]
fn a_body_slower_than_the_minimum_rate_gets_408_and_frees_its_bytes() {
    let server = TestServer::start_with(|c| c.connections.min_body_rate = 64 << 10);
    let png = frame_png();
    let mut slow = connect(server.addr);
    slow.write_all(
        head("POST", "/v1/grasps", &[("Content-Type", "image/png")], Some(png.len())).as_bytes(),
    )
    .unwrap();
    slow.write_all(&png[..2048]).unwrap();
    // Nothing more: after the grace second the average is far below 64 KiB/s.
    let started = Instant::now();
    let answer = read_answer(&mut slow);
    assert_eq!(
        (answer.status, answer.error_code().as_str()),
        (408, "body_too_slow"),
        "{}",
        answer.text()
    );
    assert!(started.elapsed() < Duration::from_secs(5), "after {:?}", started.elapsed());
    assert_eq!(answer.header("connection"), Some("close"));
    wait_until("the slow body's bytes to be given back", WAIT, || {
        server.state.buffered_bytes() == 0
    });
    assert_eq!(post_png(server.addr, "/v1/grasps", &png).status, 200);
}

#[test]
fn bodies_past_the_memory_bound_get_503_and_the_bound_frees_after() {
    let png = frame_png();
    let server = TestServer::start_with(|c| {
        c.max_body_bytes = png.len() + 1024;
        c.connections.max_buffered_bytes = png.len() + 4096;
    });
    let addr = server.addr;
    // One upload holding most of the bound...
    let mut first = connect(addr);
    first
        .write_all(
            head("POST", "/v1/grasps", &[("Content-Type", "image/png")], Some(png.len()))
                .as_bytes(),
        )
        .unwrap();
    first.write_all(&png[..png.len() - 10]).unwrap();
    wait_until("the first body to be held", WAIT, || {
        server.state.buffered_bytes() >= png.len() - 1024
    });
    // ...so a second whole body does not fit.
    let second = post_png(addr, "/v1/grasps", &png);
    assert_eq!(
        (second.status, second.error_code().as_str()),
        (503, "overloaded"),
        "{}",
        second.text()
    );
    assert_eq!(second.header("connection"), Some("close"));
    first.write_all(&png[png.len() - 10..]).unwrap();
    assert_eq!(read_answer(&mut first).status, 200);
    wait_until("the bound to free", WAIT, || server.state.buffered_bytes() == 0);
    assert_eq!(post_png(addr, "/v1/grasps", &png).status, 200);
}

#[test]
fn a_refused_request_has_its_body_drained_and_the_connection_stays_usable() {
    let server = TestServer::start_with(|_| {});
    let mut stream = connect(server.addr);
    let png = frame_png();
    // Refused before its body is read (a bad query), on a keep-alive connection...
    let bad = keep_alive_request(
        &mut stream,
        "POST",
        "/v1/grasps?top_k=0",
        &[("Content-Type", "image/png")],
        &png,
    );
    assert_eq!((bad.status, bad.error_code().as_str()), (400, "invalid_query"));
    assert_ne!(bad.header("connection"), Some("close"));
    // ...and the same connection serves the next request.
    let good = keep_alive_request(
        &mut stream,
        "POST",
        "/v1/grasps",
        &[("Content-Type", "image/png")],
        &png,
    );
    assert_eq!(good.status, 200, "{}", good.text());
    // A declared body over the limit is not drained: the answer closes the connection.
    let mut big = connect(server.addr);
    let head = format!("POST /v1/grasps HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: {}\r\n\r\n", 1u64 << 40);
    big.write_all(head.as_bytes()).unwrap();
    let answer = read_answer(&mut big);
    assert_eq!((answer.status, answer.error_code().as_str()), (413, "body_too_large"));
    assert_eq!(answer.header("connection"), Some("close"));
    assert_alive(server.addr);
}

#[test]
fn protocol_level_errors_answer_the_error_json() {
    let server = TestServer::start_with(|_| {});
    let addr = server.addr;
    let raw = |bytes: &[u8]| {
        let mut s = connect(addr);
        s.write_all(bytes).unwrap();
        read_answer(&mut s)
    };
    let cases: Vec<(Vec<u8>, u16, &str)> = vec![
        (b"GET /a<\"b\"> HTTP/1.1\r\nHost: x\r\n\r\n".to_vec(), 400, "malformed_request"),
        (b"POST /v1/grasps HTTP/1.1\r\nHost: x\r\nContent-Length: 5\r\nContent-Length: 6\r\n\r\nhello".to_vec(), 400, "malformed_request"),
        (b"POST /v1/grasps HTTP/1.1\r\nHost: x\r\nContent-Length: abc\r\n\r\n".to_vec(), 400, "malformed_request"),
        ([b"GET /".as_slice(), &vec![b'a'; 100_000], b" HTTP/1.1\r\nHost: x\r\n\r\n"].concat(), 414, "uri_too_long"),
        ([b"GET /health/live HTTP/1.1\r\nHost: x\r\n".as_slice(), &b"X-A: b\r\n".repeat(200), b"\r\n"].concat(), 431, "headers_too_large"),
        ([b"GET /health/live HTTP/1.1\r\nHost: x\r\nX-Big: ".as_slice(), &vec![b'a'; 1 << 20], b"\r\n\r\n"].concat(), 431, "headers_too_large"),
        (b"POST /v1/grasps HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\nhello\r\n0\r\n\r\n".to_vec(), 400, "malformed_request"),
    ];
    for (bytes, status, code) in cases {
        let answer = raw(&bytes);
        let shown = String::from_utf8_lossy(&bytes[..bytes.len().min(60)]).into_owned();
        assert_eq!((answer.status, answer.error_code().as_str()), (status, code), "{shown}");
        assert_eq!(answer.header("content-type"), Some("application/json"), "{shown}");
        assert_eq!(answer.header("x-content-type-options"), Some("nosniff"), "{shown}");
    }
    assert_alive(addr);
}

#[test]
fn with_api_keys_only_the_probes_and_documents_are_open() {
    let dir = std::env::temp_dir().join(format!("trigrasp-keys-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("keys");
    std::fs::write(&file, "# the cell's key\nk3y-0f-the-cell-0123456789\n").unwrap();
    let keys = trigrasp::server::keys::ApiKeys::read(&file).unwrap();
    let server = TestServer::start_with(|c| c.access.api_keys = Some(keys));
    let addr = server.addr;
    for open in ["/health/live", "/health/ready", "/openapi.json", "/"] {
        assert_eq!(get(addr, open).status, 200, "{open}");
    }
    let png = frame_png();
    let refused = post_png(addr, "/v1/grasps", &png);
    assert_eq!((refused.status, refused.error_code().as_str()), (401, "unauthorized"));
    assert!(refused.header("www-authenticate").unwrap().starts_with("Bearer"));
    let wrong = request(
        addr,
        "GET",
        "/v1/model",
        &[("Authorization", "Bearer k3y-0f-the-cell-0123456788")],
        &[],
    );
    assert_eq!(wrong.status, 401);
    assert!(wrong.text().contains("not an accepted"));
    assert_eq!(get(addr, "/metrics").status, 401, "metrics are closed without --open-metrics");
    let auth =
        [("Authorization", "Bearer k3y-0f-the-cell-0123456789"), ("Content-Type", "image/png")];
    assert_eq!(request(addr, "POST", "/v1/grasps", &auth, &png).status, 200);
    assert_eq!(request(addr, "GET", "/metrics", &auth[..1], &[]).status, 200);
    assert_eq!(
        request(
            addr,
            "GET",
            "/v1/model",
            &[("authorization", "bearer k3y-0f-the-cell-0123456789")],
            &[]
        )
        .status,
        200
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn cors_preflights_are_answered_for_allowed_origins_only() {
    let server =
        TestServer::start_with(|c| c.access.cors_origins = vec!["https://cell.example".into()]);
    let preflight = |origin: &str| {
        request(
            server.addr,
            "OPTIONS",
            "/v1/grasps",
            &[
                ("Origin", origin),
                ("Access-Control-Request-Method", "POST"),
                ("Access-Control-Request-Headers", "authorization,content-type"),
            ],
            &[],
        )
    };
    let allowed = preflight("https://cell.example");
    assert!(allowed.status < 300, "{}", allowed.status);
    assert_eq!(allowed.header("access-control-allow-origin"), Some("https://cell.example"));
    let other = preflight("https://evil.example");
    assert_eq!(other.header("access-control-allow-origin"), None);
    let answer =
        request(server.addr, "GET", "/health/live", &[("Origin", "https://cell.example")], &[]);
    assert_eq!(answer.header("access-control-allow-origin"), Some("https://cell.example"));
    // Without an allow-list a preflight is an unknown method, with the error JSON.
    let closed = TestServer::start_with(|_| {});
    let answer = request(
        closed.addr,
        "OPTIONS",
        "/v1/grasps",
        &[("Origin", "https://cell.example"), ("Access-Control-Request-Method", "POST")],
        &[],
    );
    assert_eq!((answer.status, answer.header("access-control-allow-origin")), (405, None));
    assert_eq!(answer.error_code(), "method_not_allowed");
}

#[test]
fn a_flood_of_refusals_is_counted_and_its_log_is_rate_limited() {
    let server = TestServer::start_with(|_| {});
    let flood = 1000;
    let mut stream = connect(server.addr);
    for _ in 0..flood {
        let answer = keep_alive_request(&mut stream, "GET", "/no/such/path", &[], &[]);
        assert_eq!(answer.status, 404);
    }
    let text = get(server.addr, "/metrics").text();
    assert_eq!(metric(&text, r#"trigrasp_errors_total{code="not_found"}"#), Some(flood as f64));
    // At most the burst plus the rate's refill over the flood's few seconds were written.
    let (left_out, by_kind) = server.state.request_log().take_left_out().expect("lines left out");
    assert!(left_out >= 400, "only {left_out} of {flood} lines left out");
    assert!(by_kind.contains("404 not_found"), "{by_kind}");
}
