//! The detector's path on the GPU (software adapter): the WGSL peak search against its CPU twin
//! (`reference::peaks::find_peaks`) on structured maps, the angle and width heads evaluated at
//! the peaks on the device against the dense maps, the shipped weights end to end (the
//! `Detector` on `software` against `cpu-reference`), and what the detector's path reads back.
//!
//! Peak tolerance: the same pixels in the same order, and the smoothed probability within
//! 1e-5: the device's `exp` and division are not the host's (a few ulps apart) and the device
//! may fuse the blur's multiply-adds, so the values differ in the last bits. The structured maps
//! have no two candidates that close other than exact ties (equal logits give equal values on
//! each side). A network's maps do (the upsampled corners hold logits an ulp apart, which the
//! device may round to one probability and the host to two), so on those the engine's peaks are
//! checked against the device search of the same map, and its heads against the dense maps.

mod common;

use std::sync::Arc;

use common::{gpu, gpu_shared, random_model, Rng};
use trigrasp::backend::reference::peaks::find_peaks;
use trigrasp::backend::reference::ReferenceBackend;
use trigrasp::backend::wgpu::ops::peaks::find_peaks_gpu;
use trigrasp::backend::wgpu::{WgpuBackend, MAX_DEVICE_TOP_K};
use trigrasp::backend::{Backend, Engine, GraspPoints, HeadEvaluation};
use trigrasp::model::{Backbone, ModelConfig};
use trigrasp::ops::peaks::{Peak, PeakSearch};
use trigrasp::tensor::{Shape, Tensor};

/// Confidence logits `[n, 2, h, w]` whose graspable logit minus the other is `f(item, y, x)`.
fn logits(n: usize, h: usize, w: usize, f: impl Fn(usize, usize, usize) -> f32) -> Tensor {
    let shape = Shape::new(n, 2, h, w);
    let mut t = Tensor::zeros(shape);
    for item in 0..n {
        for y in 0..h {
            for x in 0..w {
                let v = f(item, y, x);
                // Split between the two logits, so the softmax really reads both.
                let i0 = shape.index(item, 0, y, x);
                let i1 = shape.index(item, 1, y, x);
                t.data_mut()[i0] = -0.25 * v;
                t.data_mut()[i1] = 0.75 * v;
            }
        }
    }
    t
}

/// Gaussian bumps `(y, x, height, spread)` on a background of -4.
fn bumps(spots: &[(f32, f32, f32, f32)]) -> impl Fn(usize, usize, usize) -> f32 + '_ {
    move |_, y, x| {
        spots.iter().fold(-4.0f32, |v, &(cy, cx, height, spread)| {
            let d2 = (y as f32 - cy).powi(2) + (x as f32 - cx).powi(2);
            v.max(-4.0 + height * (-d2 / (2.0 * spread * spread)).exp())
        })
    }
}

fn search(top_k: usize, min_confidence: f32, min_distance: f32, sigma: f32) -> PeakSearch {
    PeakSearch { top_k, min_confidence, min_distance, sigma }
}

/// The device's peaks of every item of `map` equal the twin's; returns the twin's.
fn check(what: &str, map: &Tensor, s: &PeakSearch) -> Vec<Vec<Peak>> {
    let device = find_peaks_gpu(gpu(), map, s).unwrap();
    assert_eq!(device.len(), map.shape().n, "{what}: one list per item");
    (0..map.shape().n)
        .map(|item| {
            let host = find_peaks(map, item, s).unwrap();
            assert_same_peaks(&format!("{what}, item {item}"), &device[item], &host);
            host
        })
        .collect()
}

fn assert_same_peaks(what: &str, device: &[Peak], host: &[Peak]) {
    let pixels = |p: &[Peak]| p.iter().map(|p| (p.x, p.y)).collect::<Vec<_>>();
    assert_eq!(pixels(device), pixels(host), "{what}: peak pixels");
    for (d, h) in device.iter().zip(host) {
        assert!(
            (d.confidence - h.confidence).abs() <= 1e-5,
            "{what}: confidence at ({}, {}): {} vs {}",
            h.x,
            h.y,
            d.confidence,
            h.confidence
        );
    }
}

const SPOTS: [(f32, f32, f32, f32); 6] = [
    (10.0, 12.0, 9.0, 2.0),
    (0.0, 0.0, 8.0, 1.5),   // a corner
    (36.0, 52.0, 7.5, 2.5), // the opposite corner
    (20.0, 0.0, 8.5, 1.0),  // the left border
    (25.0, 30.0, 6.0, 3.0),
    (27.0, 35.0, 7.0, 1.2), // close to the previous one: suppressed at larger distances
];

#[test]
fn bumps_with_peaks_at_borders_and_corners() {
    let map = logits(1, 37, 53, bumps(&SPOTS));
    for sigma in [0.0, 1.0, 2.0] {
        for min_distance in [0.0, 3.0, 10.0] {
            let s = search(10, 0.3, min_distance, sigma);
            let found = check(&format!("sigma {sigma}, distance {min_distance}"), &map, &s);
            assert!(found[0].len() >= 4, "sigma {sigma}: the bumps are found: {:?}", found[0]);
        }
    }
    // Found exactly at the corners with no smoothing.
    let found = check("corners", &map, &search(10, 0.3, 3.0, 0.0));
    assert!(found[0].iter().any(|p| (p.x, p.y) == (0, 0)));
    assert!(found[0].iter().any(|p| (p.x, p.y) == (52, 36)));
}

#[test]
fn plateaus_tie_in_raster_order() {
    // Two equal plateaus (wider than the smoothing) and a smaller equal one: every pixel inside
    // ties, so raster order decides.
    let plateau = |_: usize, y: usize, x: usize| {
        let inside = |y0: usize, x0: usize, side: usize| {
            (y0..y0 + side).contains(&y) && (x0..x0 + side).contains(&x)
        };
        if inside(2, 3, 9) || inside(13, 14, 9) || inside(20, 2, 3) {
            3.0
        } else {
            -3.0
        }
    };
    let map = logits(1, 24, 26, plateau);
    for (sigma, min_distance, top_k) in
        [(0.0, 0.0, 40), (0.0, 4.0, 40), (1.0, 0.0, 30), (1.0, 2.5, 30), (0.0, 1.0, 200)]
    {
        let found = check(
            &format!("sigma {sigma}, distance {min_distance}"),
            &map,
            &search(top_k, 0.5, min_distance, sigma),
        );
        assert!(found[0].len() >= 3, "plateau peaks found: {}", found[0].len());
    }
    // A constant map: every pixel is a candidate (the candidate list must hold them all).
    let flat = logits(1, 16, 20, |_, _, _| 1.0);
    let found = check("constant, all", &flat, &search(400, 0.5, 0.0, 1.5));
    assert_eq!(found[0].len(), 320, "every pixel of a constant map is a peak");
    assert_eq!((found[0][1].x, found[0][1].y), (1, 0), "ties in raster order");
    let found = check("constant, spaced", &flat, &search(7, 0.5, 3.0, 1.5));
    assert_eq!(found[0].len(), 7);
}

#[test]
fn thresholds_top_k_and_distances() {
    let map = logits(1, 37, 53, bumps(&SPOTS));
    assert!(check("all below", &map, &search(10, 0.9999, 0.0, 2.0))[0].is_empty());
    assert!(check("top_k 0", &map, &search(0, 0.0, 0.0, 2.0))[0].is_empty());
    for far in [1000.0, f32::INFINITY] {
        let found = check("one peak left", &map, &search(10, 0.0, far, 1.0));
        assert_eq!(found[0].len(), 1, "a distance past the map keeps the best peak only");
    }
    // Noise: many more candidates than top_k.
    let mut rng = Rng::new(3);
    let noise: Vec<f32> = rng.vec(31 * 29).into_iter().map(|v| 3.0 * v).collect();
    let map = logits(1, 31, 29, |_, y, x| noise[y * 29 + x]);
    let every = check("noise, all maxima", &map, &search(MAX_DEVICE_TOP_K, 0.0, 0.0, 0.0));
    assert!(every[0].len() > 60, "noise has many maxima: {}", every[0].len());
    for (top_k, min_distance, sigma) in
        [(5, 0.0, 0.0), (50, 0.0, 0.0), (12, 2.0, 0.7), (8, 6.0, 1.0)]
    {
        let found = check("noise", &map, &search(top_k, 0.05, min_distance, sigma));
        assert_eq!(found[0].len(), top_k, "top_k {top_k} of many candidates");
    }
    // Smoothing wider than the map: replicated edges on every tap.
    let small = logits(1, 9, 12, |_, y, x| noise[y * 29 + x]);
    assert!(!check("sigma past the map", &small, &search(5, 0.0, 1.0, 5.0))[0].is_empty());
}

#[test]
fn batch_items_are_searched_apart_on_non_square_maps() {
    let mut rng = Rng::new(9);
    let noise: Vec<f32> = rng.vec(19 * 33).into_iter().map(|v| 2.0 * v).collect();
    let spots = [(4.0, 30.0, 8.0, 1.5), (15.0, 3.0, 7.0, 2.0)];
    let bump = bumps(&spots);
    let map =
        logits(2, 19, 33, |item, y, x| if item == 0 { bump(0, y, x) } else { noise[y * 33 + x] });
    for s in [search(6, 0.2, 4.0, 1.0), search(20, 0.0, 0.0, 0.0)] {
        let found = check("batch 2", &map, &s);
        assert_ne!(found[0], found[1], "the items differ");
        assert!(!found[0].is_empty() && !found[1].is_empty());
    }
}

#[test]
fn bad_maps_and_settings_are_errors() {
    let ctx = gpu();
    assert!(find_peaks_gpu(ctx, &Tensor::zeros(Shape::new(1, 3, 4, 4)), &search(1, 0.0, 0.0, 0.0))
        .is_err());
    let map = logits(1, 4, 4, |_, _, _| 0.0);
    assert!(find_peaks_gpu(ctx, &map, &search(1, f32::NAN, 0.0, 0.0)).is_err());
    assert!(find_peaks_gpu(ctx, &map, &search(1, 0.0, -1.0, 0.0)).is_err());
    assert!(find_peaks_gpu(ctx, &map, &search(1, 0.0, 0.0, 101.0)).is_err());
}

// ----- heads at the peaks, through the engine -------------------------------------------------

fn model_config(backbone: Backbone, head_channels: Vec<usize>, input_size: usize) -> ModelConfig {
    ModelConfig {
        backbone,
        output_stride: 8,
        aspp_rates: vec![1, 2],
        aspp_channels: 16,
        low_level_channels: 8,
        head_channels,
        angle_bins: 6,
        input_size,
        ..ModelConfig::default()
    }
}

fn wgpu_engine(config: &ModelConfig, seed: u64, heads: HeadEvaluation) -> Engine {
    let model = Arc::new(random_model(config.clone(), seed));
    Engine::new(model, WgpuBackend::arc(gpu_shared().clone())).unwrap().with_head_evaluation(heads)
}

/// The GPU's grasp points of `input` under both head evaluations against the dense maps: of the
/// GPU's own run (tight: the same sums in another order) and of the reference backend (the
/// backend suite's 1e-3 of the map's scale); the peaks against the device search of the GPU's
/// own confidence map.
fn check_heads(config: ModelConfig, seed: u64, batch: usize) {
    let size = config.input_size;
    let input = Rng::new(seed + 1).tensor(Shape::new(batch, 3, size, size));
    let s = search(12, 0.0, 2.0, 1.0);
    let mut sparse = wgpu_engine(&config, seed, HeadEvaluation::AtPeaks);
    let points = sparse.grasp_points(&input, &s).unwrap();
    let maps = sparse.run(&input).unwrap();
    let model = Arc::clone(sparse.model());
    let reference = Engine::new(model, Arc::new(ReferenceBackend)).unwrap().run(&input).unwrap();
    let dense = wgpu_engine(&config, seed, HeadEvaluation::Dense).grasp_points(&input, &s).unwrap();
    assert_eq!(points.items.len(), batch);
    let scale = |t: &Tensor| t.data().iter().fold(1f32, |m, v| m.max(v.abs()));
    let (angle_scale, width_scale) = (scale(&reference.angle), scale(&reference.width));
    let what = format!("{:?} heads {:?} batch {batch}", config.backbone, config.head_channels);
    let device = find_peaks_gpu(gpu(), &maps.confidence, &s).unwrap();
    assert_eq!(device.len(), batch);
    for (item, searched) in device.iter().enumerate() {
        let got = &points.items[item];
        let peaks: Vec<Peak> = got.iter().map(|p| p.peak).collect();
        assert_eq!(&peaks, searched, "{what}: item {item}: the device search of the map");
        assert!(got.len() >= 2, "{what}: peaks found with no threshold: {}", got.len());
        assert_eq!(dense.items[item].len(), got.len(), "{what}: dense finds the same peaks");
        for (p, d) in got.iter().zip(&dense.items[item]) {
            let (x, y) = (p.peak.x, p.peak.y);
            assert_eq!(p.peak, d.peak, "{what}: the same peak either way");
            assert_eq!(p.heads.angle.len(), config.angle_bins);
            for (c, &v) in p.heads.angle.iter().enumerate() {
                let own = maps.angle.at(item, c, y, x);
                assert!(
                    (v - own).abs() <= 1e-4 * angle_scale,
                    "{what}: bin {c} at ({x}, {y}): {v} vs {own}"
                );
                assert_eq!(d.heads.angle[c], own, "{what}: dense heads read the map");
                let want = reference.angle.at(item, c, y, x);
                assert!((v - want).abs() <= 1e-3 * angle_scale, "{what}: bin {c} vs reference");
            }
            let own = maps.width.at(item, 0, y, x);
            assert!(
                (p.heads.width - own).abs() <= 1e-4 * width_scale,
                "{what}: width at ({x}, {y})"
            );
            assert_eq!(d.heads.width, own, "{what}: dense width");
            let want = reference.width.at(item, 0, y, x);
            assert!(
                (p.heads.width - want).abs() <= 1e-3 * width_scale,
                "{what}: width vs reference"
            );
        }
    }
}

#[test]
fn heads_at_peaks_with_two_layers_equal_the_dense_maps() {
    check_heads(model_config(Backbone::MobilenetV2, vec![16, 8], 40), 21, 1);
}

#[test]
fn heads_at_peaks_with_one_layer_and_corner_alignment() {
    let plain = Backbone::Plain { channels: [8, 16, 24, 32] };
    let config = ModelConfig { align_corners: true, ..model_config(plain, vec![12], 36) };
    check_heads(config, 22, 1);
}

#[test]
fn heads_at_peaks_with_three_layers_in_a_batch_of_two() {
    check_heads(model_config(Backbone::MobilenetV2, vec![8, 8, 4], 32), 23, 2);
}

#[test]
fn a_larger_top_k_grows_the_buffers_and_past_the_device_cap_searches_on_the_host() {
    let config = model_config(Backbone::MobilenetV2, vec![8], 32);
    let input = Rng::new(5).tensor(Shape::new(1, 3, 32, 32));
    let mut engine = wgpu_engine(&config, 24, HeadEvaluation::AtPeaks);
    let confidence = engine.run(&input).unwrap().confidence;
    let shape = input.shape();
    let points = |engine: &mut Engine, top_k| -> (GraspPoints, u64) {
        let p = engine.grasp_points(&input, &search(top_k, 0.0, 0.0, 0.0)).unwrap();
        (p, engine.prepared(shape).unwrap().read_back_bytes().unwrap())
    };
    for top_k in [3, 40, 5, MAX_DEVICE_TOP_K + 1] {
        let s = search(top_k, 0.0, 0.0, 0.0);
        let (p, bytes) = points(&mut engine, top_k);
        let peaks: Vec<Peak> = p.items[0].iter().map(|p| p.peak).collect();
        let map_bytes = confidence.shape().len() as u64 * 4;
        if top_k <= MAX_DEVICE_TOP_K {
            assert_eq!(peaks, find_peaks_gpu(gpu(), &confidence, &s).unwrap()[0], "top_k {top_k}");
            assert!(bytes < map_bytes, "top_k {top_k}: {bytes} bytes read back");
            assert_eq!(p.host_search_seconds, 0.0, "searched on the device");
        } else {
            assert_eq!(peaks, find_peaks(&confidence, 0, &s).unwrap(), "the host's search");
            assert!(bytes >= map_bytes, "past the cap the host reads the map: {bytes} bytes");
        }
        assert!(peaks.len() >= 3.min(top_k), "top_k {top_k}: {} peaks", peaks.len());
    }
}

// ----- the shipped weights, end to end ---------------------------------------------------------

#[test]
fn the_detector_on_the_software_adapter_finds_the_reference_grasps_reading_back_little() {
    use trigrasp::backend::BackendChoice;
    use trigrasp::grasp::{DetectOptions, DetectRequest, Detector, ImageLimits};
    use trigrasp::model::Model;

    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = Arc::new(Model::load(&root.join(trigrasp::args::SHIPPED_WEIGHTS)).unwrap());
    let data =
        trigrasp::eval::data_root(Some(&root.join(trigrasp::eval::dataset::DEFAULT_DATA_DIR)))
            .expect("the Cornell copy");
    let options = DetectOptions { top_k: 10, min_confidence: 0.05, ..DetectOptions::default() };
    let detect = |backend: Arc<dyn Backend>| {
        let engine = Engine::new(Arc::clone(&model), backend).unwrap();
        let mut detector = Detector::new(engine, ImageLimits::default());
        ["pcd0100_1", "pcd0101_2", "pcd1003_2"]
            .iter()
            .flat_map(|name| {
                let path = data.join(format!("crops224/images/{name}.png"));
                let image = image::open(path).unwrap().to_rgb8();
                let request = DetectRequest::decoded(&image).with_options(options.clone());
                detector.run(&request).unwrap().grasps
            })
            .collect::<Vec<_>>()
    };
    let software = BackendChoice::Software.open().unwrap();
    let gpu = detect(software.clone());
    let cpu = detect(BackendChoice::CpuReference.open().unwrap());
    assert!(cpu.len() >= 4, "the shipped weights find grasps: {cpu:?}");
    assert_eq!(gpu.len(), cpu.len(), "{gpu:?} vs {cpu:?}");
    for (g, c) in gpu.iter().zip(&cpu) {
        let turn = (g.theta - c.theta).rem_euclid(std::f32::consts::TAU);
        assert!(
            (g.x - c.x).abs() < 1e-3
                && (g.y - c.y).abs() < 1e-3
                && (g.confidence - c.confidence).abs() < 1e-3
                && turn.min(std::f32::consts::TAU - turn) < 1e-2
                && (g.width - c.width).abs() < 0.05,
            "{g:?} vs {c:?}"
        );
    }

    // What each path reads back: the detector's a few records, `run` the three maps.
    let size = model.config.input_size;
    let input = Rng::new(2).tensor(Shape::new(1, 3, size, size));
    let mut engine = Engine::new(Arc::clone(&model), software).unwrap();
    let s = search(5, 0.0, 10.0, 2.0);
    engine.grasp_points(&input, &s).unwrap();
    let small = engine.prepared(input.shape()).unwrap().read_back_bytes().unwrap();
    engine.run(&input).unwrap();
    let maps = engine.prepared(input.shape()).unwrap().read_back_bytes().unwrap();
    assert!(small < 1024, "the detector's path reads back {small} bytes");
    assert!(maps > 1 << 20, "the dense run reads back {maps} bytes");
}
