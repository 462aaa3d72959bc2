//! Grasps in metres over HTTP: `depth` and `camera` multipart parts (or the `camera` query
//! parameter, or `--camera-config`) on a Cornell frame give each grasp its `spatial` fields,
//! `roi=auto-depth` sizes the region from the depth, `scales` gives multi-scale grasps, the
//! overlay shows the failed gripper checks (and is unchanged without depth), and every bad depth
//! or camera input is a 4xx naming the problem.

mod server_common;

use serde_json::Value;
use server_common::*;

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
