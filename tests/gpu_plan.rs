//! The wgpu plan beyond its numbers (tests/model.rs checks those): per-node GPU times from
//! timestamp queries at each level of support (inside the one pass, a pass per node, none),
//! what one forward dispatches and moves, and `--backend auto` timing a GPU candidate (the
//! software adapter standing in for a hardware GPU) against the CPU kernels.

mod common;

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use trigrasp::backend::wgpu::{
    AdapterPreference, GpuContext, GpuOptions, TimestampSupport, WgpuBackend,
};
use trigrasp::backend::PrecisionChoice;
use trigrasp::backend::{AutoOptions, Backend, BackendChoice, Engine, HeadEvaluation};
use trigrasp::model::Model;
use trigrasp::ops::peaks::PeakSearch;
use trigrasp::tensor::{Shape, Tensor};

fn model() -> Arc<Model> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden/mbv2_aspp1246/weights.safetensors");
    Arc::new(Model::load(&path).expect("the golden test model"))
}

/// The test adapter (`TRIGRASP_TEST_ADAPTER`), its device opened with at most `timestamps`.
fn backend_with(timestamps: TimestampSupport) -> Arc<dyn Backend> {
    let adapter = std::env::var("TRIGRASP_TEST_ADAPTER")
        .ok()
        .map_or(AdapterPreference::Auto, |v| v.parse().expect("TRIGRASP_TEST_ADAPTER"));
    let ctx = GpuContext::new(GpuOptions { adapter, timestamps, ..Default::default() })
        .unwrap_or_else(|e| panic!("GPU tests need an adapter: {e}"));
    assert_eq!(
        ctx.timestamps, timestamps,
        "the test adapter {} offers less than {timestamps}, so this level is not exercised",
        ctx.adapter
    );
    WgpuBackend::arc(Arc::new(ctx))
}

fn input(model: &Model) -> Tensor {
    let s = model.config.input_size;
    Tensor::pattern(Shape::new(1, 3, s, s))
}

/// Profiling at `level` times every node of the detector's inference: one value per plan node,
/// finite, most of them positive, summing to no more than the wall time of the runs; and the
/// profiled runs compute exactly the maps an unprofiled run does.
fn profile_times_every_node(level: TimestampSupport, clock_says: &str) {
    let model = model();
    let x = input(&model);
    let nodes = model.plan(x.shape()).unwrap().nodes.len();
    let mut engine = Engine::new(model, backend_with(level))
        .unwrap()
        .with_head_evaluation(HeadEvaluation::AtPeaks);
    let before = engine.run(&x).unwrap();
    let prepared = engine.prepared(x.shape()).unwrap();
    let clock = prepared.profile_clock().expect("timestamps are there");
    assert!(clock.contains(clock_says), "{clock}");
    assert!(prepared.enable_profile());
    assert_eq!(prepared.profile().unwrap(), vec![0.0; nodes].as_slice(), "nothing timed yet");

    let runs = 3;
    let started = Instant::now();
    for _ in 0..runs {
        engine.confidence(&x).unwrap().heads_at(0, &[(1, 2), (5, 7)]).unwrap();
    }
    let after = engine.run(&x).unwrap(); // profiled too
    let wall = started.elapsed().as_secs_f64();
    let profile = engine.prepared(x.shape()).unwrap().profile().unwrap().to_vec();
    assert_eq!(profile.len(), nodes);
    assert!(profile.iter().all(|s| s.is_finite() && *s >= 0.0), "{profile:?}");
    let timed = profile.iter().filter(|s| **s > 0.0).count();
    assert!(2 * timed > nodes, "only {timed} of {nodes} nodes took any time: {profile:?}");
    let total: f64 = profile.iter().sum();
    assert!(total > 0.0 && total <= wall, "{total} s of GPU time in {wall} s of runs");
    assert_eq!(before.confidence, after.confidence, "profiling changed the confidence map");
    assert_eq!(before.angle, after.angle);
    assert_eq!(before.width, after.width);
}

#[test]
fn timestamps_between_the_dispatches_of_one_pass() {
    profile_times_every_node(TimestampSupport::InsidePasses, "between the dispatches");
}

#[test]
fn timestamps_around_a_pass_per_node_without_inside_pass_queries() {
    profile_times_every_node(TimestampSupport::PerPass, "a compute pass per node");
}

#[test]
fn without_timestamps_there_is_no_profile_and_the_plan_says_why() {
    let model = model();
    let x = input(&model);
    let mut engine = Engine::new(model, backend_with(TimestampSupport::None)).unwrap();
    engine.run(&x).unwrap();
    let prepared = engine.prepared(x.shape()).unwrap();
    let why = prepared.profile_clock().expect_err("no timestamps");
    assert!(why.contains("without timestamp queries"), "{why}");
    assert!(!prepared.enable_profile());
    assert!(prepared.profile().is_none());
    engine.run(&x).unwrap();
}

#[test]
fn traffic_counts_a_dispatch_per_node_and_the_detector_reads_back_far_less() {
    let model = model();
    let x = input(&model);
    let s = model.config.input_size as u64;
    let k = model.config.angle_bins as u64;
    let plan = model.plan(x.shape()).unwrap();
    let mut engine = Engine::new(model, backend_with(TimestampSupport::default())).unwrap();
    let traffic = engine.prepared(x.shape()).unwrap().traffic().expect("a wgpu plan");
    assert_eq!((traffic.nodes, traffic.dispatches), (plan.nodes.len(), plan.nodes.len()));
    let plane = s * s * 4;
    assert_eq!(traffic.upload_bytes, 3 * plane);
    assert_eq!(traffic.dense_readback_bytes, (2 + k + 1) * plane);
    assert_eq!(traffic.peak_record_bytes, (3 + k + 1) * 4);
    assert_eq!(traffic.detector_dispatches, None, "no detection yet");
    let detector = traffic.detector_readback_bytes(5);
    assert!(1000 * detector < traffic.dense_readback_bytes, "{detector} vs {traffic:?}");
    // After a detection: the bytes it read back are the traffic's, and it skipped the dense
    // angle and width heads.
    let search = PeakSearch { top_k: 5, min_confidence: 0.0, min_distance: 1.0, sigma: 1.0 };
    engine.grasp_points(&x, &search).unwrap();
    let prepared = engine.prepared(x.shape()).unwrap();
    assert_eq!(prepared.read_back_bytes(), Some(detector));
    let after = prepared.traffic().unwrap();
    let dispatches = after.detector_dispatches.expect("a detection ran");
    assert!(dispatches > 0 && dispatches != plan.nodes.len(), "{dispatches}");
    assert_eq!(traffic.bound_bytes_per_node.len(), plan.nodes.len());
    assert!(traffic.bound_bytes_per_node.iter().all(|&b| b > 0));
    // Every byte uploaded and read back is bound by some dispatch, and more besides (weights,
    // inner values).
    assert!(traffic.bound_bytes() > traffic.upload_bytes + traffic.dense_readback_bytes);

    let native = BackendChoice::Cpu.open().unwrap();
    let mut cpu = Engine::new(engine.model().clone(), native).unwrap();
    assert!(cpu.prepared(x.shape()).unwrap().traffic().is_none(), "no device, no traffic");
}

#[test]
fn auto_times_a_gpu_candidate_against_the_cpu_and_serves_on_the_faster() {
    let model = model();
    let options = AutoOptions { gpu_adapter: AdapterPreference::Software, ..Default::default() };
    let opened = BackendChoice::Auto.open_for(&model, PrecisionChoice::F32, &options).unwrap();
    let auto = opened.auto.expect("auto says how it chose");
    let names: Vec<_> = auto.timings.iter().map(|t| t.backend).collect();
    assert_eq!(names, ["software", "cpu"]);
    let ms: Vec<f64> = auto.timings.iter().map(|t| *t.ms.as_ref().unwrap()).collect();
    assert!(ms.iter().all(|&m| m > 0.0), "{ms:?}");
    let faster = if ms[0] <= ms[1] { "software" } else { "cpu" };
    assert_eq!(auto.chosen, faster, "{}", auto.reason);
    for m in &ms {
        assert!(auto.reason.contains(&format!("{m:.2} ms per detection")), "{}", auto.reason);
    }
    assert_eq!(opened.backend.adapter().is_some(), faster == "software");
}

#[test]
fn auto_for_a_user_times_only_a_hardware_gpu_and_never_serves_on_software() {
    let model = model();
    let opened = BackendChoice::Auto
        .open_for(&model, PrecisionChoice::F32, &AutoOptions::default())
        .unwrap();
    let auto = opened.auto.expect("auto says how it chose");
    assert!(opened.backend.adapter().is_none_or(|a| !a.is_software), "{}", auto.reason);
    let hardware =
        GpuContext::new(GpuOptions { adapter: AdapterPreference::Hardware, ..Default::default() });
    match hardware {
        Err(_) => {
            assert_eq!(auto.chosen, "cpu");
            assert!(auto.timings.is_empty(), "nothing to time against");
            assert!(
                auto.reason.starts_with("no gpu adapter to time against the CPU"),
                "{}",
                auto.reason
            );
            assert!(auto.reason.ends_with("untimed"), "{}", auto.reason);
        }
        Ok(_) => {
            let names: Vec<_> = auto.timings.iter().map(|t| t.backend).collect();
            assert_eq!(names, ["gpu", "cpu"], "{}", auto.reason);
        }
    }
    // A backend named is opened as named, with no decision.
    let named = BackendChoice::Cpu.open_for(&model, PrecisionChoice::F32, &AutoOptions::default());
    assert!(named.unwrap().auto.is_none());
}
