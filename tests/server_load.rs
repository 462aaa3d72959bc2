//! The service under concurrent load: many clients at once get their own answers, dynamic
//! batching (`--max-batch`) gives each request the grasps it gets alone (a bad image in a batch
//! failing alone), a full queue answers 503 `queue_full` with Retry-After, and past
//! `--max-in-flight` 503 `overloaded`, while a slow upload holds no slot.

mod server_common;

use std::io::Write;
use std::net::SocketAddr;
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use image::RgbImage;
use serde_json::Value;
use server_common::*;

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
