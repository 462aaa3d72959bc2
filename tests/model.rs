//! The backend-generic suite: every GNAC variant builds and runs on every backend, and each
//! backend agrees with the reference backend (the CPU twins) on the whole maps, on a second run
//! of the same plan, and on the heads read at chosen pixels through `Features`. One module of
//! tests per backend (`backend_suite!`), each tolerance stated once. Weights are random here
//! (tests/golden.rs checks against PyTorch; tests/kernels.rs and tests/native.rs check each
//! kernel against its twin).
//!
//! Tolerance: `max |backend - reference| <= tol * max(1, max |reference|)` per output map.

mod common;

use std::sync::Arc;

use common::{assert_close, gpu_shared, Rng};
use trigrasp::backend::native::{NativeBackend, NativeOptions, Precision};
use trigrasp::backend::reference::ReferenceBackend;
use trigrasp::backend::wgpu::WgpuBackend;
use trigrasp::backend::{Backend, Engine};
use trigrasp::model::graph::{ConvLayer, LayerId, LayerSource};
use trigrasp::model::{Backbone, Model, ModelConfig, ModelError, Network};
use trigrasp::ops::conv2d::{Conv2dSpec, Conv2dWeights};
use trigrasp::tensor::{Shape, Tensor};

/// Creates every layer the builder asks for with scaled random weights.
struct RandomLayers {
    rng: Rng,
    network: Network,
}

impl LayerSource for RandomLayers {
    fn layer(&mut self, name: &str, spec: Conv2dSpec) -> Result<LayerId, ModelError> {
        if let Some(id) = self.network.find(name) {
            return Ok(id);
        }
        let fan_in = (spec.in_per_group() * spec.kernel.0 * spec.kernel.1) as f32;
        let scale = (3.0 / fan_in).sqrt();
        let weight = self.rng.vec(spec.weight_len()).into_iter().map(|v| v * scale).collect();
        let bias = self.rng.vec(spec.out_channels).into_iter().map(|v| v * 0.1).collect();
        self.network.push(ConvLayer {
            name: name.into(),
            spec,
            weights: Conv2dWeights { weight, bias },
        })
    }
}

fn random_model(config: ModelConfig, seed: u64) -> Model {
    let mut source = RandomLayers { rng: Rng::new(seed), network: Network::default() };
    let size = config.input_size;
    trigrasp::model::gnac::build(&config, Shape::new(1, 3, size, size), &mut source).unwrap();
    Model::from_network(config, "random".into(), source.network).unwrap()
}

fn small(
    backbone: Backbone,
    output_stride: usize,
    rates: Vec<usize>,
    input_size: usize,
) -> ModelConfig {
    ModelConfig {
        backbone,
        output_stride,
        aspp_rates: rates,
        aspp_channels: 32,
        low_level_channels: 8,
        head_channels: vec![16, 8],
        angle_bins: 12,
        input_size,
        ..ModelConfig::default()
    }
}

/// One run of `model` on `backend` and on the reference, compared map by map; a second run on
/// the same prepared plan gives the same values; the heads read through `Features` at a few
/// pixels equal the reference maps there.
fn check_against_reference(
    backend: &Arc<dyn Backend>,
    tolerance: f32,
    config: ModelConfig,
    seed: u64,
) {
    let size = config.input_size;
    let k = config.angle_bins;
    let model = Arc::new(random_model(config, seed));
    let input = Rng::new(seed + 1).tensor(Shape::new(1, 3, size, size));
    let mut reference = Engine::new(model.clone(), Arc::new(ReferenceBackend)).unwrap();
    let expected = reference.run(&input).unwrap();
    assert_eq!(expected.confidence.shape(), Shape::new(1, 2, size, size));
    assert_eq!(expected.angle.shape(), Shape::new(1, k, size, size));
    assert_eq!(expected.width.shape(), Shape::new(1, 1, size, size));
    let mut engine = Engine::new(model, backend.clone()).unwrap();
    let actual = engine.run(&input).unwrap();
    let what = |map: &str| format!("{map} on {}", backend.describe());
    assert_close(&what("confidence"), &actual.confidence, &expected.confidence, tolerance);
    assert_close(&what("angle"), &actual.angle, &expected.angle, tolerance);
    assert_close(&what("width"), &actual.width, &expected.width, tolerance);
    let again = engine.run(&input).unwrap();
    assert_eq!(again.confidence.data(), actual.confidence.data(), "{}", what("a second run"));
    // The decoding path: the confidence, then the heads at chosen pixels (corners included).
    let points = [(0, 0), (size - 1, size - 1), (size / 2, 3), (5, size / 3)];
    let mut features = engine.confidence(&input).unwrap();
    assert_close(&what("features"), &features.confidence, &expected.confidence, tolerance);
    let samples = features.heads_at(0, &points).unwrap();
    assert!(features.heads_at(0, &[(size, 0)]).is_err(), "{}", what("a column past the map"));
    assert!(features.heads_at(1, &[(0, 0)]).is_err(), "{}", what("an item past the batch"));
    let scale = |t: &Tensor| t.data().iter().fold(1f32, |m, v| m.max(v.abs()));
    let (angle_scale, width_scale) = (scale(&expected.angle), scale(&expected.width));
    for (&(x, y), s) in points.iter().zip(&samples) {
        assert_eq!(s.angle.len(), k);
        for (c, &v) in s.angle.iter().enumerate() {
            let d = (v - expected.angle.at(0, c, y, x)).abs();
            assert!(d <= tolerance * angle_scale, "{}: bin {c} at ({x}, {y}): {d}", what("heads"));
        }
        let d = (s.width - expected.width.at(0, 0, y, x)).abs();
        assert!(d <= tolerance * width_scale, "{}: width at ({x}, {y}): {d}", what("heads"));
    }
}

/// The same checks on every backend: `backend_suite! { name => backend (or None), tolerance; }`
/// makes one module of tests per backend, each variant against the reference. A backend this
/// host cannot run (bf16 without AMX) says so plainly and checks nothing.
macro_rules! backend_suite {
    ($($name:ident => $backend:expr, $tolerance:expr;)*) => {$(
        mod $name {
            use super::*;

            fn check(config: ModelConfig, seed: u64) {
                let backend: Option<Arc<dyn Backend>> = $backend;
                match backend {
                    Some(backend) => check_against_reference(&backend, $tolerance, config, seed),
                    None => eprintln!("not run: {} is not available here", stringify!($name)),
                }
            }

            #[test]
            fn mobilenet_v2_with_aspp_1_2_4_6() {
                check(small(Backbone::MobilenetV2, 16, vec![1, 2, 4, 6], 48), 1);
            }

            #[test]
            fn mobilenet_v2_without_aspp_at_output_stride_8() {
                check(small(Backbone::MobilenetV2, 8, vec![], 32), 2);
            }

            #[test]
            fn plain_backbone_with_aspp_1_6_12_18_and_odd_input() {
                let plain = Backbone::Plain { channels: [8, 16, 24, 32] };
                check(small(plain, 8, vec![1, 6, 12, 18], 40), 3);
            }

            #[test]
            fn resnet_101() {
                let resnet = Backbone::Resnet { layers: [3, 4, 23, 3] };
                check(small(resnet, 16, vec![1, 3, 6, 9], 32), 4);
            }
        }
    )*};
}

/// Native options with `threads` threads in `precision`.
fn native(threads: usize, precision: Precision) -> Arc<dyn Backend> {
    NativeBackend::arc(NativeOptions { threads, precision })
}

// Tolerances against the reference, relative to each map's largest value, stated once here:
// f32 backends differ only in summation order (1e-3); bf16 rounds every input and weight of the
// big layers to 8 mantissa bits through some 60 layers, which moves the worst pixel of these
// random networks by up to 9% of the maps' scale (tests/golden.rs gives the measurement).
backend_suite! {
    native_f32 => Some(native(2, Precision::F32)), 1e-3;
    native_f32_one_thread => Some(native(1, Precision::F32)), 1e-3;
    native_bf16 => Precision::Bf16.check_supported().ok().map(|p| native(2, p)), 0.1;
    wgpu => Some(WgpuBackend::arc(gpu_shared().clone())), 1e-3;
}

#[test]
fn resnet_101_builds_and_runs() {
    let config = small(Backbone::Resnet { layers: [3, 4, 23, 3] }, 16, vec![1, 3, 6, 9], 32);
    let model = random_model(config.clone(), 4);
    // ResNet-101's convolutions: stem + 33 bottlenecks x 3 + 4 downsamples = 104, plus ASPP
    // (4 branches, pool, project), decoder and 3 heads x 3.
    let backbone =
        model.network().layers.iter().filter(|l| l.name.starts_with("backbone.")).count();
    assert_eq!(backbone, 104);
}

#[test]
fn paper_variants_all_build_at_full_size() {
    for rates in [vec![], vec![1, 2, 4, 6], vec![1, 3, 6, 9], vec![1, 6, 12, 18]] {
        let config =
            ModelConfig { aspp_rates: rates.clone(), input_size: 320, ..ModelConfig::default() };
        let model = random_model(config, 5);
        let plan = model.plan(Shape::new(1, 3, 320, 320)).unwrap();
        // The decoder map is 80x80 with 256 + 48 = 304 channels at 320x320.
        assert!(plan.values.contains(&Shape::new(1, 304, 80, 80)), "rates {rates:?}");
        assert!(plan.macs(model.network()) > 1_000_000_000);
    }
}
