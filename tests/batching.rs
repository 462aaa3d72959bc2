//! Dynamic batching in the detector: on every backend here (the reference twins, the native CPU
//! kernels in f32, in bf16 where the CPU has AMX, and the WGSL kernels on the software adapter),
//! a batch of requests with different options ([`Detector::run_batch`]) gives each request
//! exactly the grasps it gets alone ([`Detector::run`] with batching off), and runs in
//! power-of-two batches only.
//!
//! Tolerance: none. A backend's batch items are computed by the same kernels in the same order
//! as a batch of one (per item loops, per pixel sums), and each request keeps the peaks of the
//! batch's loosest search that its own settings select, which is exact (see
//! `Detector::run_batch`). The comparison is of every grasp's fields, bit for bit. The native
//! bf16 path runs a batch item by item on its batch-1 plan (its channels-last layout serves
//! batches of one; the planar bf16 kernels a larger batch would take round differently and
//! moved a peak by 3 pixels): exact, and no faster than the requests one by one.

mod common;

use std::sync::Arc;

use common::{gpu_shared, random_model};
use image::{Rgb, RgbImage};
use trigrasp::backend::native::kernels::amx;
use trigrasp::backend::wgpu::WgpuBackend;
use trigrasp::backend::{Backend, BackendChoice, Engine, HardwarePath, PrecisionChoice};
use trigrasp::grasp::{
    DetectError, DetectOptions, DetectRequest, Detection, Detector, ImageLimits, Roi,
};
use trigrasp::model::{Backbone, Model, ModelConfig};

/// A small GNAC (random weights), quick on every backend.
fn small_model() -> Arc<Model> {
    let config = ModelConfig {
        backbone: Backbone::Plain { channels: [8, 16, 24, 32] },
        output_stride: 8,
        aspp_rates: vec![1, 2],
        aspp_channels: 16,
        low_level_channels: 8,
        head_channels: vec![12, 8],
        angle_bins: 6,
        input_size: 48,
        ..ModelConfig::default()
    };
    Arc::new(random_model(config, 7))
}

fn shipped_model() -> Arc<Model> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    Arc::new(Model::load(&root.join(trigrasp::args::SHIPPED_WEIGHTS)).unwrap())
}

/// Images of several sizes and contents: Cornell crops when `cornell`, else patterns.
fn images(cornell: bool) -> Vec<RgbImage> {
    if cornell {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let data =
            trigrasp::eval::data_root(Some(&root.join(trigrasp::eval::dataset::DEFAULT_DATA_DIR)))
                .expect("the Cornell copy");
        return ["pcd0100_1", "pcd0101_2", "pcd1003_2", "pcd0250_1", "pcd0500_1"]
            .iter()
            .map(|name| {
                let path = data.join(format!("crops224/images/{name}.png"));
                image::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_rgb8()
            })
            .collect();
    }
    let pattern = |w: u32, h: u32, seed: u32| {
        RgbImage::from_fn(w, h, |x, y| {
            let v = |k: u32| {
                ((x * (3 + k + seed) + y * (5 + 2 * k) + (x * y) % (7 + seed)) % 256) as u8
            };
            Rgb([v(0), v(1), v(2)])
        })
    };
    vec![
        pattern(64, 48, 1),
        pattern(80, 80, 2),
        pattern(50, 90, 3),
        pattern(48, 48, 4),
        pattern(120, 70, 5),
    ]
}

/// Five requests whose options differ in every way a request may: top_k, threshold, region,
/// base, and scales (one multi-scale request, so a request spans several batch items).
fn requests(images: &[RgbImage]) -> Vec<(RgbImage, DetectOptions)> {
    let options = [
        DetectOptions { top_k: 1, min_confidence: 0.0, ..DetectOptions::default() },
        DetectOptions { top_k: 20, min_confidence: 0.05, ..DetectOptions::default() },
        DetectOptions {
            top_k: 5,
            min_confidence: 0.3,
            base: Some(17.5),
            ..DetectOptions::default()
        },
        DetectOptions {
            top_k: 10,
            min_confidence: 0.1,
            scales: vec![1.0, 0.67],
            ..DetectOptions::default()
        },
        DetectOptions {
            top_k: 3,
            min_confidence: 0.0,
            roi: Some(Roi { x: 2, y: 3, w: 40, h: 40 }),
            ..DetectOptions::default()
        },
    ];
    images.iter().cloned().zip(options).collect()
}

fn detector(model: &Arc<Model>, backend: &Arc<dyn Backend>, max_batch: usize) -> Detector {
    let engine = Engine::new(Arc::clone(model), Arc::clone(backend)).unwrap();
    let mut detector = Detector::new(engine, ImageLimits::default());
    detector.set_max_batch(max_batch);
    detector
}

/// Asserts the batched detection equals the one alone, every grasp bit for bit.
fn assert_same(what: &str, batched: &Detection, alone: &Detection) {
    assert_eq!(batched.grasps.len(), alone.grasps.len(), "{what}: grasp count");
    for (i, (b, a)) in batched.grasps.iter().zip(&alone.grasps).enumerate() {
        let fields = |g: &trigrasp::grasp::Grasp| {
            [g.x, g.y, g.theta, g.width, g.base, g.confidence].map(f32::to_bits)
        };
        assert_eq!(fields(b), fields(a), "{what}: grasp {i}: batched {b:?} alone {a:?}");
    }
    assert_eq!(batched.scales, alone.scales, "{what}: scales");
    assert_eq!(
        (batched.roi, batched.width, batched.height),
        (alone.roi, alone.width, alone.height)
    );
}

/// The batch of [`requests`] on `backend` against each request alone, with batches of at most
/// `max_batch`; returns the grasps found (so a caller can check the test saw some).
fn check(
    what: &str,
    model: &Arc<Model>,
    backend: Arc<dyn Backend>,
    cornell: bool,
    max_batch: usize,
) -> usize {
    let requests = requests(&images(cornell));
    let requests: Vec<DetectRequest> = requests
        .iter()
        .map(|(image, options)| DetectRequest::decoded(image).with_options(options.clone()))
        .collect();
    let mut alone = detector(model, &backend, 1);
    let singles: Vec<Detection> = requests.iter().map(|r| alone.run(r).unwrap()).collect();
    assert!(singles.iter().all(|d| d.batch_size == 1), "{what}: alone is batch 1");
    assert!(
        alone.engine().planned_shapes().iter().all(|s| s.n == 1),
        "{what}: batching off runs batches of 1"
    );

    let mut batching = detector(model, &backend, max_batch);
    let passes: usize = requests.iter().map(|r| r.options.scales.len()).sum();
    assert_eq!(passes, 6, "five requests, one of two scales");
    let batched = batching.run_batch(&requests);
    assert_eq!(batched.len(), requests.len());
    for (i, (b, a)) in batched.iter().zip(&singles).enumerate() {
        let b = b.as_ref().unwrap_or_else(|e| panic!("{what}: request {i}: {e}"));
        assert_same(&format!("{what}, request {i}"), b, a);
        assert!(
            b.batch_size > 1 && b.batch_size <= max_batch,
            "{what}: request {i} batch {}",
            b.batch_size
        );
    }
    // 6 passes at most max_batch: runs of powers of two, one plan per size.
    let mut sizes: Vec<usize> = batching.engine().planned_shapes().iter().map(|s| s.n).collect();
    sizes.sort_unstable();
    let mut expected = trigrasp::grasp::run_sizes(passes, max_batch);
    expected.sort_unstable();
    expected.dedup();
    assert_eq!(sizes, expected, "{what}: the plans are the run sizes");

    // A batch of one is the same as alone too, and reports 1.
    let one = batching.run_batch(&requests[..1]).pop().unwrap().unwrap();
    assert_same(&format!("{what}, a batch of one"), &one, &singles[0]);
    assert_eq!(one.batch_size, 1);
    // The first request of the batch kept only its own top 1 although the batch searched 20.
    assert!(batched[0].as_ref().unwrap().grasps.len() <= 1);
    singles.iter().map(|d| d.grasps.len()).sum()
}

#[test]
fn a_batch_on_the_reference_backend_equals_each_request_alone() {
    let found =
        check("reference", &small_model(), BackendChoice::CpuReference.open().unwrap(), false, 8);
    assert!(found > 0, "the small model finds grasps");
}

#[test]
fn a_batch_on_the_native_backend_in_f32_equals_each_request_alone() {
    let backend = BackendChoice::Cpu.open().unwrap();
    assert!(check("native f32, small", &small_model(), backend.clone(), false, 8) > 0);
    assert!(check("native f32, shipped", &shipped_model(), backend.clone(), true, 4) >= 5);
    assert!(check("native f32, shipped, pairs", &shipped_model(), backend, true, 2) >= 5);
}

#[test]
fn a_batch_on_the_native_backend_in_bf16_equals_each_request_alone() {
    let opened = BackendChoice::Cpu.open_with(PrecisionChoice::Bf16);
    if !amx::available() {
        // Without AMX bf16 cannot run: the backend refuses it (and there is nothing to batch).
        assert!(opened.is_err(), "bf16 opens only with AMX");
        return HardwarePath::Amx.not_run("the bf16 batch", "no AMX on this CPU");
    }
    let backend = opened.unwrap();
    assert_eq!(backend.precision(), "bf16");
    assert!(check("native bf16, shipped", &shipped_model(), backend, true, 8) >= 5);
}

#[test]
fn a_batch_on_the_software_adapter_equals_each_request_alone() {
    let backend: Arc<dyn Backend> = WgpuBackend::arc(gpu_shared().clone());
    assert!(check("software, small", &small_model(), backend.clone(), false, 8) > 0);
    assert!(check("software, shipped", &shipped_model(), backend, true, 8) >= 5);
}

#[test]
fn a_request_that_fails_in_a_batch_gets_its_own_error() {
    let images = images(false);
    let bad = DetectOptions { top_k: 0, ..DetectOptions::default() };
    let requests = [
        DetectRequest::decoded(&images[0]),
        DetectRequest::decoded(&images[1]).with_options(bad),
        DetectRequest::encoded(b"not an image"),
        DetectRequest::decoded(&images[2]).with_scales(vec![1.0, 0.67]),
    ];
    let backend = BackendChoice::CpuReference.open().unwrap();
    let mut batching = detector(&small_model(), &backend, 8);
    let batched = batching.run_batch(&requests);
    assert_eq!(batched.len(), requests.len());
    assert!(matches!(batched[1], Err(DetectError::Options(_))), "{:?}", batched[1]);
    assert!(matches!(batched[2], Err(DetectError::Image(_))), "{:?}", batched[2]);
    let mut alone = detector(&small_model(), &backend, 1);
    for i in [0, 3] {
        let b = batched[i].as_ref().unwrap();
        assert_same(&format!("request {i}"), b, &alone.run(&requests[i]).unwrap());
        assert_eq!(b.batch_size, 2, "the good requests' three passes ran in runs of 2 and 1");
    }
    assert!(batching.run_batch(&[]).is_empty());
}

#[test]
fn plan_capacity_bounds_the_plans_kept() {
    let model = small_model();
    let mut engine = Engine::new(Arc::clone(&model), BackendChoice::Cpu.open().unwrap()).unwrap();
    engine.set_plan_capacity(2);
    for n in [1, 2, 4] {
        let input = trigrasp::tensor::Tensor::pattern(trigrasp::tensor::Shape::new(n, 3, 48, 48));
        engine.run(&input).unwrap();
    }
    let kept: Vec<usize> = engine.planned_shapes().iter().map(|s| s.n).collect();
    assert_eq!(kept, vec![2, 4], "the oldest plan is evicted");
    engine.set_plan_capacity(1);
    assert_eq!(engine.planned_shapes().len(), 1);
    // A detector batching up to 8 keeps a plan per run size (1, 2, 4, 8).
    let mut detector = Detector::new(engine, ImageLimits::default());
    detector.set_max_batch(8);
    assert_eq!(detector.engine().plan_capacity(), 4);
}
