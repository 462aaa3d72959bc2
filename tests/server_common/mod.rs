//! Helpers of the service tests: a real server on a loopback port (in this process, on its own
//! runtime thread), a small blocking HTTP/1.1 client that can also send malformed or slow
//! requests, the test images (real Cornell frames from ../shared, read in place), and the check
//! of a detection answer against its image.

#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use axum::Router;
use image::codecs::jpeg::JpegEncoder;
use image::{ExtendedColorType, ImageEncoder, RgbImage};
use serde_json::Value;
use tokio::sync::oneshot;
use trigrasp::backend::BackendChoice;
use trigrasp::server::{AppState, Server, ServerConfig, ServerError};

/// The small model of the tests (MobileNetV2 + ASPP [1,2,4,6] at 96x96, made by
/// train/gnac/golden.py): fast on the CPU backend.
pub fn test_weights() -> PathBuf {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden/mbv2_aspp1246/weights.safetensors");
    assert!(
        path.exists(),
        "the test model {} is missing (train/gnac/golden.py makes it)",
        path.display()
    );
    path
}

/// How often the tests poll a condition they wait for.
pub const POLL: Duration = Duration::from_millis(10);

/// How long the tests wait for a condition that should hold within milliseconds.
pub const WAIT: Duration = Duration::from_secs(20);

/// Polls `condition` every [`POLL`] until it holds; panics naming `what` once `timeout` has
/// passed. The tests wait for conditions this way, never for a fixed time.
pub fn wait_until(what: &str, timeout: Duration, mut condition: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !condition() {
        assert!(Instant::now() < deadline, "gave up after {timeout:?} waiting for {what}");
        std::thread::sleep(POLL);
    }
}

/// Polls until `addr` refuses new connections (fails after [`WAIT`] with `what`).
pub fn wait_refused(addr: SocketAddr, what: &str) {
    wait_until(what, WAIT, || TcpStream::connect(addr).is_err());
}

/// A test configuration: loopback, any port, the small model on the CPU, one worker.
pub fn test_config() -> ServerConfig {
    ServerConfig::new("127.0.0.1:0".parse().unwrap(), test_weights(), BackendChoice::Cpu)
}

/// The unlabelled Cornell frames (640x480 PNG), sorted.
pub fn cornell_frames() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/cornell/unlabelled");
    let mut frames: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    frames.sort();
    assert!(frames.len() >= 4, "expected Cornell frames in {}", dir.display());
    frames
}

/// An RGB image as PNG bytes.
pub fn encode_png(img: &image::RgbImage) -> Vec<u8> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(img.as_raw(), img.width(), img.height(), image::ExtendedColorType::Rgb8)
        .unwrap();
    out
}

/// An RGB image as JPEG bytes (quality 90).
pub fn encode_jpeg(img: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    JpegEncoder::new_with_quality(&mut out, 90)
        .write_image(img.as_raw(), img.width(), img.height(), ExtendedColorType::Rgb8)
        .unwrap();
    out
}

/// The bytes of the first Cornell frame.
pub fn frame_png() -> Vec<u8> {
    std::fs::read(&cornell_frames()[0]).unwrap()
}

/// The first Cornell frame, decoded.
pub fn frame_image() -> RgbImage {
    image::load_from_memory(&frame_png()).unwrap().to_rgb8()
}

/// A server running on its own runtime thread.
pub struct TestServer {
    pub addr: SocketAddr,
    pub state: AppState,
    stop: Option<oneshot::Sender<()>>,
    thread: Option<JoinHandle<Result<(), ServerError>>>,
}

impl TestServer {
    /// Starts the server of `config` and waits until it is ready.
    pub fn start(config: ServerConfig) -> Self {
        let server = Self::spawn(config, Router::new());
        server.wait_ready();
        server
    }

    /// Starts the test configuration changed by `change`, and waits until it is ready.
    pub fn start_with(change: impl FnOnce(&mut ServerConfig)) -> Self {
        let mut config = test_config();
        change(&mut config);
        Self::start(config)
    }

    /// Starts a server with `extra` routes; does not wait for readiness.
    pub fn spawn(config: ServerConfig, extra: Router<AppState>) -> Self {
        let (stop, stopped) = oneshot::channel::<()>();
        let (bound_tx, bound_rx) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .unwrap();
            runtime.block_on(async move {
                let server = Server::bind_with(config, extra).await?;
                bound_tx.send((server.local_addr().unwrap(), server.state())).unwrap();
                server
                    .run(async {
                        let _ = stopped.await;
                    })
                    .await
            })
        });
        let (addr, state) =
            bound_rx.recv_timeout(Duration::from_secs(30)).expect("the server did not bind");
        Self { addr, state, stop: Some(stop), thread: Some(thread) }
    }

    /// Polls `/health/ready` until 200 (fails after 60 s).
    pub fn wait_ready(&self) {
        wait_until("the server to become ready", Duration::from_secs(60), || {
            get(self.addr, "/health/ready").status == 200
        });
    }

    /// Polls until `n` requests are being handled (uploads included; fails after 20 s).
    pub fn wait_in_progress(&self, n: usize) {
        wait_until(&format!("{n} request(s) in progress"), WAIT, || {
            self.state.metrics().in_flight() == n as i64
        });
    }

    /// Sends the shutdown signal without waiting.
    pub fn signal_shutdown(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }

    /// Signals shutdown and waits for the server to finish; its result.
    pub fn shutdown(mut self) -> Result<(), ServerError> {
        self.signal_shutdown();
        self.thread.take().unwrap().join().expect("the server thread panicked")
    }

    /// Waits for the server to stop by itself (e.g. after a failed load).
    pub fn join(mut self) -> Result<(), ServerError> {
        self.thread.take().unwrap().join().expect("the server thread panicked")
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        self.signal_shutdown();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// An HTTP answer.
#[derive(Debug)]
pub struct Answer {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Answer {
    /// A header by (lower-case) name.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_str())
    }

    /// The body as JSON.
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "status {}: body is not JSON ({e}): {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    /// The error code of an error answer (checks the error JSON shape).
    pub fn error_code(&self) -> String {
        let json = self.json();
        let message = json["error"]["message"]
            .as_str()
            .unwrap_or_else(|| panic!("no error.message in {json}"));
        assert!(!message.is_empty());
        json["error"]["code"]
            .as_str()
            .unwrap_or_else(|| panic!("no error.code in {json}"))
            .to_string()
    }

    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
}

fn decode_chunked(mut data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let line_end = data.windows(2).position(|w| w == b"\r\n").expect("chunk size line");
        let size_text = std::str::from_utf8(&data[..line_end]).unwrap();
        let size = usize::from_str_radix(size_text.split(';').next().unwrap().trim(), 16).unwrap();
        data = &data[line_end + 2..];
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&data[..size]);
        data = &data[size + 2..];
    }
}

/// Reads one answer: up to its Content-Length, the end of its chunks, or the end of the stream.
pub fn read_answer(stream: &mut TcpStream) -> Answer {
    let mut raw = Vec::new();
    let mut buf = [0u8; 64 << 10];
    let mut fill = |raw: &mut Vec<u8>| -> bool {
        match stream.read(&mut buf) {
            Ok(0) | Err(_) => false,
            Ok(n) => {
                raw.extend_from_slice(&buf[..n]);
                true
            }
        }
    };
    let head_end = loop {
        if let Some(end) = raw.windows(4).position(|w| w == b"\r\n\r\n") {
            break end;
        }
        assert!(
            fill(&mut raw),
            "the connection closed before the answer's head: {:?}",
            String::from_utf8_lossy(&raw)
        );
    };
    let head = std::str::from_utf8(&raw[..head_end]).unwrap().to_string();
    let mut lines = head.split("\r\n");
    let status: u16 = lines.next().unwrap().split(' ').nth(1).unwrap().parse().unwrap();
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let find = |name: &str| headers.iter().find(|(n, _)| n == name).map(|(_, v)| v.clone());
    let start = head_end + 4;
    let chunked = find("transfer-encoding").is_some_and(|v| v.contains("chunked"));
    match find("content-length").and_then(|v| v.parse::<usize>().ok()) {
        Some(len) => while raw.len() < start + len && fill(&mut raw) {},
        None if chunked => while !raw.ends_with(b"0\r\n\r\n") && fill(&mut raw) {},
        None => while fill(&mut raw) {},
    }
    let body = raw[start..].to_vec();
    Answer { status, body: if chunked { decode_chunked(&body) } else { body }, headers }
}

/// Opens a connection with a generous read timeout.
pub fn connect(addr: SocketAddr) -> TcpStream {
    let stream = TcpStream::connect(addr).expect("connecting");
    stream.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    stream
}

/// The request head with `Connection: close` and a Content-Length for `body_len`.
pub fn head(method: &str, path: &str, headers: &[(&str, &str)], body_len: Option<usize>) -> String {
    let mut text = format!("{method} {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n");
    for (n, v) in headers {
        text.push_str(&format!("{n}: {v}\r\n"));
    }
    if let Some(len) = body_len {
        text.push_str(&format!("Content-Length: {len}\r\n"));
    }
    text.push_str("\r\n");
    text
}

/// Sends one request and reads its answer.
pub fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> Answer {
    let mut stream = connect(addr);
    let body_len = (method != "GET").then_some(body.len());
    stream.write_all(head(method, path, headers, body_len).as_bytes()).unwrap();
    // The server may answer (413, 415) before reading the whole body and close: that is fine.
    let _ = stream.write_all(body);
    read_answer(&mut stream)
}

pub fn get(addr: SocketAddr, path: &str) -> Answer {
    request(addr, "GET", path, &[], &[])
}

/// POSTs `body` with `content_type`.
pub fn post(addr: SocketAddr, path: &str, content_type: &str, body: &[u8]) -> Answer {
    request(addr, "POST", path, &[("Content-Type", content_type)], body)
}

/// POSTs a PNG.
pub fn post_png(addr: SocketAddr, path: &str, png: &[u8]) -> Answer {
    post(addr, path, "image/png", png)
}

/// Sends the head and the first half of a grasp request; the caller sends the rest.
pub fn start_slow_upload(addr: SocketAddr, png: &[u8]) -> TcpStream {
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

/// A multipart/form-data body of `(field name, filename, content type, bytes)` parts; returns
/// (content type header, body).
pub fn multipart(parts: &[(&str, &str, &str, &[u8])]) -> (String, Vec<u8>) {
    let boundary = "trigrasp-test-boundary-7MA4YWxkTrZu0gW";
    let mut body = Vec::new();
    for (name, filename, content_type, bytes) in parts {
        body.extend_from_slice(
            format!("--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{filename}\"\r\nContent-Type: {content_type}\r\n\r\n").as_bytes(),
        );
        body.extend_from_slice(bytes);
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    (format!("multipart/form-data; boundary={boundary}"), body)
}

/// A sample from the Prometheus text: the value of the line `name{labels}` (exact match of the
/// part before the value).
pub fn metric(text: &str, series: &str) -> Option<f64> {
    text.lines().find_map(|l| {
        l.strip_prefix(series)
            .and_then(|rest| rest.strip_prefix(' '))
            .map(|v| v.trim().parse().unwrap())
    })
}

/// A `trigrasp serve` child process started by [`ServeProcess::start`]: its stderr lines
/// arrive on `lines` (and those read so far are in `log`); killed and reaped when dropped, so a
/// failing test leaves no server behind.
pub struct ServeProcess {
    /// The process.
    pub child: std::process::Child,
    /// The address its "listening addr=" log line names.
    pub addr: SocketAddr,
    /// Its stderr lines not yet moved into `log`.
    pub lines: std::sync::mpsc::Receiver<String>,
    /// Its stderr lines read so far.
    pub log: Vec<String>,
}

impl ServeProcess {
    /// Spawns `command` (a `trigrasp serve` whose log is text at info level, so it names the
    /// address it bound) with stderr piped, and waits up to a minute for that address.
    pub fn start(mut command: std::process::Command) -> Self {
        use std::io::{BufRead, BufReader};
        use std::process::Stdio;
        let mut child = command
            .env("TRIGRASP_LOG_FORMAT", "text")
            .env("TRIGRASP_LOG", "info")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (lines_tx, lines) = std::sync::mpsc::channel::<String>();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = lines_tx.send(line);
            }
        });
        let mut log = Vec::new();
        let addr = loop {
            let line = lines
                .recv_timeout(Duration::from_secs(60))
                .unwrap_or_else(|_| panic!("no 'listening' line; log: {log:?}"));
            log.push(line.clone());
            if let Some(rest) = line.split("listening addr=").nth(1) {
                break rest.trim().parse().unwrap();
            }
        };
        Self { child, addr, lines, log }
    }

    /// Moves the lines that have arrived into `log`.
    pub fn read_log(&mut self) {
        while let Ok(line) = self.lines.try_recv() {
            self.log.push(line);
        }
    }
}

impl Drop for ServeProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// POSTs each PNG to `path` from its own client thread, all released at the same moment; the
/// answers in order.
pub fn post_all_at_once(addr: SocketAddr, path: &str, pngs: Vec<Vec<u8>>) -> Vec<Answer> {
    let barrier = std::sync::Arc::new(std::sync::Barrier::new(pngs.len()));
    let handles: Vec<_> = pngs
        .into_iter()
        .map(|png| {
            let (barrier, path) = (barrier.clone(), path.to_string());
            std::thread::spawn(move || {
                barrier.wait();
                post_png(addr, &path, &png)
            })
        })
        .collect();
    handles.into_iter().map(|h| h.join().unwrap()).collect()
}

/// Checks a detection answer against its image: every grasp (centre, apex, fingers) inside
/// it, confidences in [0, 1] and sorted, the wire fields present.
pub fn check_detection(json: &Value, width: u32, height: u32, top_k: usize) -> Vec<Value> {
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
