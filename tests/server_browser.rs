//! The demo page in a real browser: headless Chromium driven through chromedriver's WebDriver
//! HTTP API. The page loads, a Cornell frame is picked in its file input, and the triangles
//! are drawn on the canvas (the page's grasp counter, and canvas pixels that differ from the
//! bare image). With a depth frame picked first, the grasps come in metres and the page's 3D
//! table shows them. Needs the Debian packages `chromium` and `chromium-driver` (.ci/run installs
//! them); a screenshot is left in `CARGO_TARGET_TMPDIR/server-browser.png`.

mod server_common;

use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use server_common::*;

const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
const CHROMIUM: &str = "/usr/bin/chromium";
/// The element key of the W3C WebDriver protocol.
const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A chromedriver process and one browser session; both end on drop.
struct Browser {
    driver: Child,
    addr: SocketAddr,
    session: String,
    profile: PathBuf,
}

impl Browser {
    fn start() -> Self {
        for tool in [CHROMEDRIVER, CHROMIUM] {
            assert!(
                Path::new(tool).exists(),
                "{tool} is missing: apt-get install -y chromium chromium-driver"
            );
        }
        let port = free_port();
        let driver = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("starting chromedriver");
        let addr: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
        let deadline = Instant::now() + Duration::from_secs(30);
        while std::net::TcpStream::connect(addr).is_err()
            || get(addr, "/status").json()["value"]["ready"] != true
        {
            assert!(Instant::now() < deadline, "chromedriver did not start");
            std::thread::sleep(Duration::from_millis(50));
        }
        let profile =
            std::env::temp_dir().join(format!("trigrasp-chromium-{}-{port}", std::process::id()));
        std::fs::create_dir_all(&profile).unwrap();
        let args = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-quic",
            "--no-first-run",
            "--window-size=1280,1000",
        ]
        .iter()
        .map(|a| a.to_string())
        .chain([format!("--user-data-dir={}", profile.display())])
        .collect::<Vec<_>>();
        let capabilities = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": CHROMIUM, "args": args},
        }}});
        let mut browser = Self { driver, addr, session: String::new(), profile };
        let created = browser.call("POST", "/session", Some(capabilities));
        browser.session = created["sessionId"]
            .as_str()
            .unwrap_or_else(|| panic!("no session: {created}"))
            .to_string();
        browser
    }

    /// One WebDriver command; its `value`.
    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let body = body.map(|b| b.to_string()).unwrap_or_default();
        let answer = request(
            self.addr,
            method,
            path,
            &[("Content-Type", "application/json")],
            body.as_bytes(),
        );
        let json = answer.json();
        assert_eq!(answer.status, 200, "WebDriver {method} {path}: {json}");
        json["value"].clone()
    }

    fn session_call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        self.call(method, &format!("/session/{}{path}", self.session), body)
    }

    fn script(&self, script: &str) -> Value {
        self.session_call("POST", "/execute/sync", Some(json!({"script": script, "args": []})))
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let _ = request(self.addr, "DELETE", &format!("/session/{}", self.session), &[], &[]);
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
        let _ = std::fs::remove_dir_all(&self.profile);
    }
}

fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let digits: Vec<u8> = text
        .bytes()
        .filter(|c| c.is_ascii_alphanumeric() || *c == b'+' || *c == b'/')
        .map(value)
        .collect();
    digits
        .chunks(4)
        .flat_map(|q| {
            let n =
                q.iter().enumerate().fold(0u32, |n, (i, d)| n | (u32::from(*d) << (18 - 6 * i)));
            let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
            bytes.into_iter().take(q.len() - 1)
        })
        .collect()
}

/// What the page shows after an upload: its counter, the triangles it drew, the grasps it got,
/// and the canvas pixels that differ from the bare image.
const INSPECT: &str = r##"
const t = window.trigrasp;
const canvas = document.getElementById("view");
const bare = document.createElement("canvas");
bare.width = canvas.width; bare.height = canvas.height;
const bctx = bare.getContext("2d");
bctx.drawImage(t.bitmap, 0, 0);
const a = canvas.getContext("2d").getImageData(0, 0, canvas.width, canvas.height).data;
const b = bctx.getImageData(0, 0, canvas.width, canvas.height).data;
let changed = 0;
for (let i = 0; i < a.length; i += 4) {
  if (a[i] !== b[i] || a[i + 1] !== b[i + 1] || a[i + 2] !== b[i + 2]) changed++;
}
return {
  counter: document.getElementById("grasp-count").textContent,
  drawn: t.drawn,
  grasps: t.result.grasps.length,
  width: canvas.width,
  height: canvas.height,
  changed: changed,
  rows: document.querySelectorAll("#grasps tbody tr").length,
  status: document.getElementById("status").textContent,
  model: document.getElementById("model").textContent,
};
"##;

#[test]
fn the_demo_page_draws_the_triangles_of_a_picked_image() {
    let server = TestServer::start(test_config());
    let browser = Browser::start();
    browser.session_call("POST", "/url", Some(json!({"url": format!("http://{}/", server.addr)})));
    assert_eq!(browser.session_call("GET", "/title", None), "trigrasp: three-finger grasps");
    assert_eq!(browser.script("return document.body.dataset.state"), "idle");

    let input = browser.session_call(
        "POST",
        "/element",
        Some(json!({"using": "css selector", "value": "#file"})),
    );
    let input = input[ELEMENT].as_str().expect("the file input").to_string();
    let frame = cornell_frames()[0].canonicalize().unwrap();
    browser.session_call(
        "POST",
        &format!("/element/{input}/value"),
        Some(json!({"text": frame.display().to_string()})),
    );

    let deadline = Instant::now() + Duration::from_secs(60);
    let state = loop {
        let state = browser.script("return document.body.dataset.state");
        if state == "done" || state == "error" {
            break state;
        }
        assert!(Instant::now() < deadline, "the page did not finish: {state}");
        std::thread::sleep(Duration::from_millis(100));
    };
    let shown = browser.script(INSPECT);
    assert_eq!(state, "done", "the page reported an error: {shown}");
    let drawn = shown["drawn"].as_u64().unwrap();
    assert!(drawn >= 1, "no triangle drawn: {shown}");
    assert_eq!(shown["counter"], drawn.to_string());
    assert_eq!(shown["grasps"], drawn);
    assert_eq!(shown["rows"], drawn);
    assert_eq!((shown["width"].as_u64(), shown["height"].as_u64()), (Some(640), Some(480)));
    assert!(
        shown["changed"].as_u64().unwrap() > 200,
        "the canvas shows too little drawing: {shown}"
    );
    assert!(shown["model"].as_str().unwrap().contains("golden-mbv2_aspp1246"), "{shown}");
    // The request went through the service.
    let metrics = get(server.addr, "/metrics").text();
    assert_eq!(
        metric(
            &metrics,
            r#"trigrasp_http_requests_total{route="/v1/grasps",method="POST",status="200"}"#
        ),
        Some(1.0)
    );

    let png = base64_decode(browser.session_call("GET", "/screenshot", None).as_str().unwrap());
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("server-browser.png");
    std::fs::write(&out, &png).unwrap();
    assert!(image::load_from_memory(&png).is_ok(), "the screenshot is not an image");
    println!("page: {shown}; screenshot {}", out.display());
}

/// What the page's 3D table shows: whether it is visible, its rows' cells, and the first grasp's
/// figures in metres as the page got them.
const INSPECT_3D: &str = r##"
const table = document.getElementById("grasps3d");
const rows = Array.from(table.querySelectorAll("tbody tr")).map((r) =>
  Array.from(r.cells).map((c) => c.textContent));
const g = window.trigrasp.result.grasps[0];
return { hidden: table.hidden, rows: rows, spatial: g.spatial, grasps: window.trigrasp.result.grasps.length,
  status: document.getElementById("status").textContent };
"##;

#[test]
fn the_demo_page_sends_a_depth_frame_and_shows_the_grasps_in_metres() {
    let server = TestServer::start(test_config());
    let browser = Browser::start();
    browser.session_call("POST", "/url", Some(json!({"url": format!("http://{}/", server.addr)})));
    let pick = |selector: &str, path: &Path| {
        let input = browser.session_call(
            "POST",
            "/element",
            Some(json!({"using": "css selector", "value": selector})),
        );
        let input = input[ELEMENT].as_str().expect("the file input").to_string();
        browser.session_call(
            "POST",
            &format!("/element/{input}/value"),
            Some(json!({"text": path.canonicalize().unwrap().display().to_string()})),
        );
    };
    // The camera text area comes filled with the Cornell Kinect's nominal intrinsics.
    let camera = browser.script("return JSON.parse(document.getElementById('camera').value)");
    assert_eq!(camera["intrinsics"], json!({"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5}));
    let raw = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/cornell/raw");
    pick("#depth", &raw.join("pcd0100d.png"));
    assert_eq!(browser.script("return document.body.dataset.state"), "idle", "no image yet");
    pick("#file", &raw.join("pcd0100r.png"));
    let deadline = Instant::now() + Duration::from_secs(60);
    let state = loop {
        let state = browser.script("return document.body.dataset.state");
        if state == "done" || state == "error" {
            break state;
        }
        assert!(Instant::now() < deadline, "the page did not finish: {state}");
        std::thread::sleep(Duration::from_millis(100));
    };
    let shown = browser.script(INSPECT_3D);
    assert_eq!(state, "done", "the page reported an error: {shown}");
    assert_eq!(shown["hidden"], false, "{shown}");
    let rows = shown["rows"].as_array().unwrap();
    assert_eq!(rows.len() as u64, shown["grasps"].as_u64().unwrap());
    assert!(!rows.is_empty(), "{shown}");
    // The first row: rank, the point in metres (three numbers, z the depth of a Cornell table),
    // opening, base 0.040 m, depth, spread, approach, checks.
    let first: Vec<&str> =
        rows[0].as_array().unwrap().iter().map(|c| c.as_str().unwrap()).collect();
    assert_eq!(first.len(), 8, "{first:?}");
    let point: Vec<f64> = first[1].split(", ").map(|v| v.parse().unwrap()).collect();
    assert_eq!(point.len(), 3, "{first:?}");
    assert!((0.5..2.1).contains(&point[2]), "{first:?}");
    let spatial = &shown["spatial"];
    assert_eq!(first[2], format!("{:.3}", spatial["opening_m"].as_f64().unwrap()));
    assert_eq!(first[3], "0.040");
    assert_eq!(first[4], format!("{:.3}", spatial["depth_m"].as_f64().unwrap()));
    let feasible = spatial["feasible"].as_bool().unwrap();
    assert_eq!(first[7] == "ok", feasible, "{first:?} {spatial}");
    // One request, multipart, through the service.
    let metrics = get(server.addr, "/metrics").text();
    assert_eq!(
        metric(
            &metrics,
            r#"trigrasp_http_requests_total{route="/v1/grasps",method="POST",status="200"}"#
        ),
        Some(1.0)
    );
    let png = base64_decode(browser.session_call("GET", "/screenshot", None).as_str().unwrap());
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("server-browser-depth.png");
    std::fs::write(&out, &png).unwrap();
    // No depth again: the same image, the 3D table hidden.
    browser.script("document.getElementById('clear-depth').click(); return null");
    let deadline = Instant::now() + Duration::from_secs(60);
    let served = || {
        let text = get(server.addr, "/metrics").text();
        metric(
            &text,
            r#"trigrasp_http_requests_total{route="/v1/grasps",method="POST",status="200"}"#,
        )
    };
    while served() != Some(2.0) || browser.script("return document.body.dataset.state") != "done" {
        assert!(Instant::now() < deadline, "the page did not detect again without depth");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(browser.script("return document.getElementById('grasps3d').hidden"), true);
    assert!(browser.script("return window.trigrasp.result.grasps[0].spatial").is_null());
}
