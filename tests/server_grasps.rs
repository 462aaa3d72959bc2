//! `POST /v1/grasps` and `POST /v1/grasps/overlay` on real Cornell frames, with the small test
//! model on the CPU backend: every grasp inside the image, PNG, JPEG and multipart uploads, the
//! query's options (`top_k`, `min_confidence`, `roi`, `base`), and the overlay as the image with
//! the triangles drawn.

mod server_common;

use server_common::*;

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
