//! Every GNAC variant builds and runs on every backend, and the wgpu and native paths agree
//! with the CPU twins. Weights are random here (the golden test checks against PyTorch).
//!
//! Tolerance: `max |backend - twins| <= 1e-3 * max(1, max |twins|)` per output map.

mod common;

use std::sync::Arc;

use common::{assert_close, gpu_shared, Rng};
use trigrasp::backend::native::NativeBackend;
use trigrasp::backend::native::NativeOptions;
use trigrasp::backend::reference::ReferenceBackend;
use trigrasp::backend::wgpu::WgpuBackend;
use trigrasp::backend::Engine;
use trigrasp::model::graph::{ConvLayer, LayerId, LayerSource};
use trigrasp::model::{Backbone, Model, ModelConfig, ModelError, Network};
use trigrasp::ops::conv2d::{Conv2dSpec, Conv2dWeights};
use trigrasp::tensor::Shape;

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

fn check_variant(config: ModelConfig, seed: u64) {
    let size = config.input_size;
    let k = config.angle_bins;
    let model = Arc::new(random_model(config, seed));
    let input = Rng::new(seed + 1).tensor(Shape::new(1, 3, size, size));
    let model_for_native = model.clone();
    let mut cpu = Engine::new(model.clone(), Arc::new(ReferenceBackend)).unwrap();
    let mut wgpu = Engine::new(model, WgpuBackend::arc(gpu_shared().clone())).unwrap();
    let expected = cpu.run(&input).unwrap();
    let actual = wgpu.run(&input).unwrap();
    let native = Engine::new(
        model_for_native,
        NativeBackend::arc(NativeOptions { threads: 2, ..NativeOptions::default() }),
    )
    .unwrap()
    .run(&input)
    .unwrap();
    assert_close("native confidence", &native.confidence, &expected.confidence, 1e-3);
    assert_close("native angle", &native.angle, &expected.angle, 1e-3);
    assert_close("native width", &native.width, &expected.width, 1e-3);
    assert_eq!(expected.confidence.shape(), Shape::new(1, 2, size, size));
    assert_eq!(expected.angle.shape(), Shape::new(1, k, size, size));
    assert_eq!(expected.width.shape(), Shape::new(1, 1, size, size));
    assert_close("confidence", &actual.confidence, &expected.confidence, 1e-3);
    assert_close("angle", &actual.angle, &expected.angle, 1e-3);
    assert_close("width", &actual.width, &expected.width, 1e-3);
    // A second run reuses the prepared plan and gives the same answer.
    let again = wgpu.run(&input).unwrap();
    assert_eq!(again.confidence.data(), actual.confidence.data());
}

#[test]
fn mobilenet_v2_with_aspp_1_2_4_6() {
    check_variant(small(Backbone::MobilenetV2, 16, vec![1, 2, 4, 6], 48), 1);
}

#[test]
fn mobilenet_v2_without_aspp_at_output_stride_8() {
    check_variant(small(Backbone::MobilenetV2, 8, vec![], 32), 2);
}

#[test]
fn plain_backbone_with_aspp_1_6_12_18_and_odd_input() {
    check_variant(
        small(Backbone::Plain { channels: [8, 16, 24, 32] }, 8, vec![1, 6, 12, 18], 40),
        3,
    );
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
    check_variant(config, 4);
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
