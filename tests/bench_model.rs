//! `trigrasp bench model` end to end on a small golden model: the JSON report has a spread per
//! backend, the GEMM peak, per-layer conv timings on the native backend only, and the input and
//! output dumps that bench/run hands to the Python peers; the text report's node table on ask.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;

use trigrasp::backend::reference::ReferenceBackend;
use trigrasp::backend::Engine;
use trigrasp::model::Model;
use trigrasp::tensor::{Shape, Tensor};

const WEIGHTS: &str = "tests/golden/mbv2_noaspp/weights.safetensors";

fn bench_model(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_trigrasp"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["bench", "model", "--weights", WEIGHTS])
        .args(args)
        .output()
        .expect("the binary runs")
}

#[test]
fn json_report_covers_each_backend_and_dumps_input_and_outputs() {
    let dir = std::env::temp_dir().join(format!("trigrasp-bench-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (input, outputs) = (dir.join("input.f32"), dir.join("outputs.f32"));
    let out = bench_model(&[
        "--backend",
        "cpu,cpu-reference",
        "--size",
        "32",
        "--runs",
        "3",
        "--warmup",
        "1",
        "--layer-runs",
        "1",
        "--gemm-size",
        "64",
        "--json",
        "--save-input",
        input.to_str().unwrap(),
        "--save-outputs",
        outputs.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert_eq!(report["input_shape"], serde_json::json!([1, 3, 32, 32]));
    assert!(report["macs"].as_u64().unwrap() > 0);
    // The kernel row the native kernels ran, named with the CPU.
    let cpu = report["cpu_kernels"].as_str().unwrap();
    assert!(cpu.contains(": kernels ") && cpu.contains(" ("), "{cpu}");
    let gemm = &report["gemm"];
    assert_eq!(gemm["size"], 64);
    assert!(gemm["gflops"].as_f64().unwrap() > 0.0);
    let backends = report["backends"].as_array().unwrap();
    assert_eq!(
        backends.iter().map(|b| b["backend"].as_str().unwrap()).collect::<Vec<_>>(),
        ["cpu", "cpu-reference"]
    );
    for b in backends {
        let ms = |k: &str| b[k].as_f64().unwrap();
        assert_eq!(b["runs"], 3);
        assert!(
            ms("min_ms") > 0.0
                && ms("min_ms") <= ms("median_ms")
                && ms("median_ms") <= ms("p90_ms")
                && ms("p90_ms") <= ms("max_ms"),
            "{b}"
        );
        assert!(ms("forward_gflops") > 0.0);
    }
    let layers = &backends[0]["conv_layers"];
    assert!(layers["share_of_gemm_peak"].as_f64().unwrap() > 0.0);
    let groups: Vec<&str> =
        layers["groups"].as_array().unwrap().iter().map(|g| g["name"].as_str().unwrap()).collect();
    assert_eq!(groups, ["backbone", "aspp", "decoder", "heads"]);
    let layer_macs: u64 =
        layers["layers"].as_array().unwrap().iter().map(|l| l["macs"].as_u64().unwrap()).sum();
    assert_eq!(
        layer_macs,
        report["macs"].as_u64().unwrap(),
        "every conv of the plan is timed once"
    );
    assert!(
        backends[1]["conv_layers"].is_null() && backends[1]["forward_share_of_gemm_peak"].is_null()
    );
    assert!(backends[0]["detector_nodes"].is_null(), "the node table only when asked (--nodes)");
    // The dumps are what bench/run hands to the Python peers: the input tensor as it ran, and
    // the first backend's confidence, angle and width maps of exactly that input. The maps must
    // be the model's on that input (the reference backend computes them again here).
    let read_f32 = |path: &Path| -> Vec<f32> {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(bytes.len() % 4, 0, "{}: whole f32 values", path.display());
        bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
    };
    let input_values = read_f32(&input);
    assert_eq!(input_values.len(), 3 * 32 * 32);
    assert!(input_values.iter().all(|v| v.is_finite()) && input_values.iter().any(|&v| v != 0.0));
    let model =
        Arc::new(Model::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join(WEIGHTS)).unwrap());
    let tensor = Tensor::from_vec(Shape::new(1, 3, 32, 32), input_values).unwrap();
    let maps = Engine::new(model, Arc::new(ReferenceBackend)).unwrap().run(&tensor).unwrap();
    let expected: Vec<f32> =
        [maps.confidence.data(), maps.angle.data(), maps.width.data()].concat();
    let dumped = read_f32(&outputs);
    assert_eq!(dumped.len(), expected.len(), "confidence, angle and width, in that order");
    let scale = expected.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    let worst = dumped.iter().zip(&expected).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1e-3 * scale, "the dumped maps differ from the model's by {worst}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn text_report_from_a_real_frame_and_a_bad_size() {
    let frame = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/cornell/unlabelled/pcd0251r.png");
    let out = bench_model(&[
        "--size",
        "48",
        "--runs",
        "1",
        "--warmup",
        "1",
        "--layer-runs",
        "0",
        "--gemm-size",
        "0",
        "--image",
        frame.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        stdout.contains("pcd0251r.png (centred square)")
            && stdout.contains("cpu (")
            && stdout.contains("\ncpu: ")
            && stdout.contains(": kernels "),
        "{stdout}"
    );
    assert!(
        !stdout.contains("gemm peak")
            && !stdout.contains("conv layers alone")
            && !stdout.contains("node by node"),
        "{stdout}"
    );
    let nodes = bench_model(&[
        "--size",
        "48",
        "--runs",
        "1",
        "--warmup",
        "1",
        "--layer-runs",
        "0",
        "--gemm-size",
        "0",
        "--nodes",
    ]);
    let stdout = String::from_utf8_lossy(&nodes.stdout);
    assert!(nodes.status.success() && stdout.contains("node by node:"), "{stdout}");
    assert!(
        stdout.contains("backbone.")
            && stdout.contains("heads.confidence.out on [1, ")
            && stdout.contains("resize [1, "),
        "{stdout}"
    );
    let bad = bench_model(&["--size", "30", "--runs", "1"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("multiple of 16"));
}

/// On the software adapter (the wgpu backend on lavapipe): the detector's inference, its nodes
/// timed by GPU timestamps with the bytes each binds, and one forward's dispatches and bytes;
/// the detector reads back far less than a forward.
#[test]
fn wgpu_report_times_nodes_by_timestamps_and_counts_traffic() {
    let args = ["--backend", "software,cpu", "--size", "32", "--runs", "2", "--warmup", "1"];
    let rest = ["--layer-runs", "0", "--gemm-size", "0", "--nodes"];
    let out = bench_model(&[&args[..], &rest[..], &["--json"]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let (gpu, cpu) = (&report["backends"][0], &report["backends"][1]);
    assert!(gpu["description"].as_str().unwrap().starts_with("wgpu"), "{gpu}");
    assert_eq!(gpu["heads_at_peaks"]["runs"], 2, "the detector's inference is timed");
    assert!(gpu["profile_clock"].as_str().unwrap().contains("GPU timestamps"), "{gpu}");
    assert!(gpu["no_profile"].is_null());
    let nodes = gpu["detector_nodes"].as_array().unwrap();
    let traffic = &gpu["traffic"];
    let dispatches = traffic["dispatches"].as_u64().unwrap();
    assert_eq!(traffic["nodes"].as_u64(), Some(dispatches));
    // A detection skips the dense angle and width heads and adds the peak search.
    let detector = traffic["detector_dispatches"].as_u64().expect("a detection ran");
    assert!(detector > 0 && detector != dispatches, "{traffic}");
    // Every node that took time is a row, then the heads at the peaks (no bytes: host side).
    assert!(nodes.len() > 1 && nodes.len() as u64 <= dispatches + 1, "{} rows", nodes.len());
    let (last, node_rows) = nodes.split_last().unwrap();
    assert!(last["stage"].as_str().unwrap().starts_with("angle + width heads at 5 peaks"));
    assert!(last.get("bound_bytes").is_none());
    assert!(node_rows.iter().all(|n| n["bound_bytes"].as_u64().unwrap() > 0), "{nodes:?}");
    let bytes = |k: &str| traffic[k].as_u64().unwrap();
    assert_eq!(bytes("upload_bytes"), 3 * 32 * 32 * 4);
    assert!(4 * bytes("detector_readback_bytes") < bytes("dense_readback_bytes"), "{traffic}");
    assert!(bytes("bound_bytes") > bytes("dense_readback_bytes"));
    assert!(traffic["bound_gb_per_s"].as_f64().unwrap() > 0.0);
    assert!(cpu["traffic"].is_null(), "the native backend moves nothing to a device");
    assert!(cpu["profile_clock"].as_str().unwrap().contains("wall clock"));

    let text = bench_model(&[&args[..], &rest[..]].concat());
    let stdout = String::from_utf8_lossy(&text.stdout);
    assert!(text.status.success(), "{stdout}{}", String::from_utf8_lossy(&text.stderr));
    assert!(stdout.contains("one forward on wgpu"), "{stdout}");
    assert!(stdout.contains(&format!("{dispatches} dispatches")), "{stdout}");
    assert!(stdout.contains("MB bound") && stdout.contains("GPU timestamps"), "{stdout}");
}

fn bench_scales(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_trigrasp"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["bench", "scales", "--weights", WEIGHTS])
        .args(args)
        .output()
        .expect("the binary runs")
}

/// `trigrasp bench scales`: one row per heads and scale set, the one-scale row the baseline
/// (ratio 1, no per-scale cost), the others their cost per extra scale from the same medians;
/// a first set other than 1 and bad scales are refused with the reason.
#[test]
fn scales_report_costs_each_extra_scale_against_one_scale() {
    let frame = "../shared/data/cornell/raw/pcd0100r.png";
    let out = bench_scales(&["--image", frame, "--runs", "2", "--warmup", "1", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert_eq!(report["image_size"], serde_json::json!([640, 480]));
    let rows = report["rows"].as_array().unwrap();
    let keys: Vec<(String, usize)> = rows
        .iter()
        .map(|r| (r["heads"].as_str().unwrap().to_string(), r["scales"].as_array().unwrap().len()))
        .collect();
    let want = [("peaks", 1), ("peaks", 2), ("peaks", 3), ("dense", 1), ("dense", 2), ("dense", 3)];
    assert_eq!(keys, want.map(|(h, n)| (h.to_string(), n)));
    for heads in rows.chunks(3) {
        let base = heads[0]["median_ms"].as_f64().unwrap();
        assert_eq!(heads[0]["ratio_to_one_scale"].as_f64(), Some(1.0));
        assert!(heads[0]["ms_per_extra_scale"].is_null());
        for r in &heads[1..] {
            let (median, extra) =
                (r["median_ms"].as_f64().unwrap(), r["scales"].as_array().unwrap().len() - 1);
            let per = r["ms_per_extra_scale"].as_f64().unwrap();
            assert!((per - (median - base) / extra as f64).abs() < 1e-9, "{r}");
            assert!((r["ratio_to_one_scale"].as_f64().unwrap() - median / base).abs() < 1e-9);
            assert_eq!(r["runs"], 2);
        }
    }
    let text =
        bench_scales(&["--image", frame, "--runs", "1", "--warmup", "0", "--sets", "1;auto"]);
    assert!(text.status.success(), "{}", String::from_utf8_lossy(&text.stderr));
    assert!(String::from_utf8_lossy(&text.stdout).contains("ms/extra scale"));
    let bad = bench_scales(&["--image", frame, "--sets", "1,0.67;1"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("first scale set must be 1"));
    let bad = bench_scales(&["--image", frame, "--sets", "1;0.1"]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("[0.25, 4]"));
}

/// `--batches` times the same input as larger batches (forward and detector, images/s), with
/// `--amx-gemm-size` the AMX peak where the CPU has AMX; bad values are refused.
#[test]
fn batches_and_the_amx_peak_are_reported() {
    let out = bench_model(&[
        "--backend",
        "cpu",
        "--size",
        "32",
        "--runs",
        "2",
        "--warmup",
        "1",
        "--layer-runs",
        "0",
        "--gemm-size",
        "0",
        "--amx-gemm-size",
        "64",
        "--batches",
        "2,3",
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let batches = report["backends"][0]["batches"].as_array().unwrap();
    assert_eq!(batches.iter().map(|b| b["batch"].as_u64().unwrap()).collect::<Vec<_>>(), [2, 3]);
    for b in batches {
        let n = b["batch"].as_f64().unwrap();
        for (spread, rate) in
            [("forward", "forward_images_per_s"), ("detector", "detector_images_per_s")]
        {
            let median = b[spread]["median_ms"].as_f64().unwrap();
            let images_per_s = b[rate].as_f64().unwrap();
            assert!(median > 0.0 && (images_per_s - n * 1e3 / median).abs() < 1e-6 * images_per_s);
        }
    }
    let amx = &report["amx_gemm"];
    if trigrasp::backend::native::kernels::amx::available() {
        assert_eq!(amx["size"], 64);
        assert!(amx["gflops"].as_f64().unwrap() > 0.0);
    } else {
        assert!(amx.is_null(), "no AMX here: no AMX peak, got {amx}");
        trigrasp::backend::HardwarePath::Amx.not_run("the AMX GEMM peak", "no AMX on this CPU");
        eprintln!("no AMX on this CPU: the AMX peak was NOT measured (asserted absent)");
    }
    for bad in [["--batches", "1"], ["--batches", "65"], ["--amx-gemm-size", "48"]] {
        let out = bench_model(&["--size", "32", bad[0], bad[1]]);
        assert!(!out.status.success(), "{bad:?} accepted");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(bad[0]),
            "{bad:?}: no word of the flag"
        );
    }
}
