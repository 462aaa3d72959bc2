//! Helpers shared by the integration tests: a deterministic random source, the one GPU
//! context of the test process, and tolerant comparison.

#![allow(dead_code)]

use std::sync::{Arc, OnceLock};

use trigrasp::backend::reference::conv2d::conv2d_cpu_into;
use trigrasp::backend::wgpu::{AdapterPreference, GpuContext, GpuOptions};
use trigrasp::model::graph::{ConvLayer, LayerId, LayerSource};
use trigrasp::model::{Model, ModelConfig, ModelError, Network};
use trigrasp::ops::conv2d::{Conv2dSpec, Conv2dWeights};
use trigrasp::ops::{Activation, ChannelOffset};
use trigrasp::tensor::{Shape, Tensor};

/// xorshift64*: a small deterministic generator, so failures reproduce.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    /// Uniform in [-1, 1).
    pub fn next_f32(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let bits = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40;
        bits as f32 / (1u64 << 23) as f32 - 1.0
    }

    pub fn vec(&mut self, len: usize) -> Vec<f32> {
        (0..len).map(|_| self.next_f32()).collect()
    }

    pub fn tensor(&mut self, shape: Shape) -> Tensor {
        Tensor::from_vec(shape, self.vec(shape.len())).unwrap()
    }
}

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

/// A GNAC of `config` with scaled random weights drawn from `seed`.
pub fn random_model(config: ModelConfig, seed: u64) -> Model {
    let mut source = RandomLayers { rng: Rng::new(seed), network: Network::default() };
    let size = config.input_size;
    trigrasp::model::gnac::build(&config, Shape::new(1, 3, size, size), &mut source).unwrap();
    Model::from_network(config, "random".into(), source.network).unwrap()
}

/// The adapter preference for tests: `TRIGRASP_TEST_ADAPTER` (auto, hardware, software).
fn preference() -> AdapterPreference {
    std::env::var("TRIGRASP_TEST_ADAPTER")
        .ok()
        .map_or(AdapterPreference::Auto, |v| v.parse().expect("TRIGRASP_TEST_ADAPTER"))
}

/// The process's GPU context. Fails the test (never skips) when no adapter can be created.
/// Where `TRIGRASP_REQUIRE_ADAPTER` is set, the adapter's name must contain it (CI: llvmpipe).
pub fn gpu() -> &'static GpuContext {
    gpu_shared()
}

/// The same context, as a shared handle (engines own one).
pub fn gpu_shared() -> &'static Arc<GpuContext> {
    static CONTEXT: OnceLock<Arc<GpuContext>> = OnceLock::new();
    CONTEXT.get_or_init(|| {
        let ctx = GpuContext::new(GpuOptions { adapter: preference(), ..Default::default() })
            .unwrap_or_else(|e| panic!("GPU tests need an adapter: {e}"));
        eprintln!("GPU tests run on adapter: {}", ctx.adapter);
        if let Ok(required) = std::env::var("TRIGRASP_REQUIRE_ADAPTER") {
            assert!(
                ctx.adapter.name.to_lowercase().contains(&required.to_lowercase()),
                "adapter {} is not the required {required}",
                ctx.adapter
            );
        }
        Arc::new(ctx)
    })
}

/// Largest absolute difference between two tensors of one shape.
pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.shape(), b.shape(), "shapes differ");
    a.data().iter().zip(b.data()).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Asserts `actual` matches `expected` within `tolerance * max(1, max |expected|)`.
pub fn assert_close(what: &str, actual: &Tensor, expected: &Tensor, tolerance: f32) {
    assert!(actual.data().iter().all(|v| v.is_finite()), "{what}: non-finite output");
    let scale = expected.data().iter().fold(1.0f32, |m, v| m.max(v.abs()));
    let diff = max_abs_diff(actual, expected);
    assert!(diff <= tolerance * scale, "{what}: max |diff| {diff} > {tolerance} * {scale}");
}

/// One convolution case: the result is written at `offset` into an output with channels
/// beyond it, with an optional residual. Shared by the GPU and the native kernel tests.
pub struct ConvCase {
    pub spec: Conv2dSpec,
    pub input: Shape,
    pub residual: bool,
    pub offset: usize,
}

fn conv(spec: Conv2dSpec, input: Shape) -> ConvCase {
    ConvCase { spec, input, residual: false, offset: 0 }
}

/// Odd and prime sizes, 1x1 spatial inputs, channel counts not a multiple of 4.
pub fn dense_cases() -> Vec<ConvCase> {
    vec![
        conv(
            Conv2dSpec::new(3, 5, 3).padding(1).activation(Activation::Relu),
            Shape::new(2, 3, 17, 13),
        ),
        conv(Conv2dSpec::new(7, 9, 3).padding(1), Shape::new(1, 7, 11, 7)),
        conv(Conv2dSpec::new(5, 3, 1), Shape::new(1, 5, 1, 1)),
        conv(Conv2dSpec::new(6, 10, 3).padding(1), Shape::new(1, 6, 1, 1)),
        conv(Conv2dSpec::new(4, 4, 1).activation(Activation::Relu6), Shape::new(1, 4, 5, 3)),
        conv(Conv2dSpec::new(1, 1, 3), Shape::new(1, 1, 3, 3)),
    ]
}

/// Atrous rates 1..18 with padding equal to, smaller and larger than the dilation.
pub fn atrous_cases() -> Vec<ConvCase> {
    let mut cases = Vec::new();
    for rate in [1usize, 2, 4, 6, 12, 18] {
        for pad in [rate, rate / 2, rate + 3] {
            let spec =
                Conv2dSpec::new(6, 5, 3).dilation(rate).padding(pad).activation(Activation::Relu);
            let input = Shape::new(1, 6, 2 * rate + 7, rate + 11);
            if spec.output_shape(input).is_ok() {
                cases.push(conv(spec, input));
            }
        }
    }
    cases
}

/// Stride 2, including the ResNet stem.
pub fn strided_cases() -> Vec<ConvCase> {
    vec![
        conv(Conv2dSpec::new(3, 8, 3).stride(2).padding(1), Shape::new(1, 3, 31, 29)),
        conv(
            Conv2dSpec::new(3, 16, 7).stride(2).padding(3).activation(Activation::Relu),
            Shape::new(1, 3, 37, 41),
        ),
        conv(Conv2dSpec::new(8, 12, 1).stride(2), Shape::new(1, 8, 9, 10)),
        conv(Conv2dSpec::new(5, 6, 3).stride(2).dilation(2).padding(2), Shape::new(1, 5, 19, 14)),
        // The GNAC stem's shape on rows of 40 and 11 outputs, a stride of 3, and a dilated
        // stride-1 layer with few inputs.
        conv(
            Conv2dSpec::new(3, 32, 3).stride(2).padding(1).activation(Activation::Relu6),
            Shape::new(2, 3, 23, 80),
        ),
        conv(Conv2dSpec::new(3, 32, 3).stride(2).padding(1), Shape::new(1, 3, 9, 21)),
        conv(Conv2dSpec::new(3, 7, 3).stride(3).padding(1), Shape::new(1, 3, 17, 50)),
        conv(Conv2dSpec::new(2, 5, 3).dilation(2).padding(2), Shape::new(1, 2, 12, 19)),
    ]
}

/// Depthwise and grouped layers.
pub fn grouped_cases() -> Vec<ConvCase> {
    vec![
        conv(
            Conv2dSpec::new(13, 13, 3).groups(13).padding(1).activation(Activation::Relu6),
            Shape::new(1, 13, 15, 9),
        ),
        conv(Conv2dSpec::new(13, 13, 3).groups(13).padding(1).stride(2), Shape::new(2, 13, 15, 9)),
        // Stride 2 without padding (its columns split into pairs from the first).
        conv(Conv2dSpec::new(6, 6, 3).groups(6).stride(2), Shape::new(1, 6, 9, 42)),
        conv(Conv2dSpec::new(8, 8, 3).groups(8).padding(2).dilation(2), Shape::new(1, 8, 7, 23)),
        conv(Conv2dSpec::new(8, 8, 3).groups(8).padding(12).dilation(12), Shape::new(1, 8, 30, 5)),
        conv(Conv2dSpec::new(12, 18, 3).groups(3).padding(1), Shape::new(1, 12, 9, 11)),
        conv(Conv2dSpec::new(6, 6, 1).groups(2), Shape::new(1, 6, 5, 5)),
        conv(Conv2dSpec::new(4, 8, 3).groups(4).padding(1), Shape::new(1, 4, 6, 6)),
    ]
}

/// Fused residual and writes at a channel offset.
pub fn fused_cases() -> Vec<ConvCase> {
    vec![
        ConvCase {
            spec: Conv2dSpec::new(16, 24, 1),
            input: Shape::new(1, 16, 9, 9),
            residual: true,
            offset: 0,
        },
        ConvCase {
            spec: Conv2dSpec::new(7, 6, 3).padding(1).activation(Activation::Relu),
            input: Shape::new(2, 7, 5, 6),
            residual: true,
            offset: 5,
        },
        ConvCase {
            spec: Conv2dSpec::new(9, 9, 3).groups(9).padding(1),
            input: Shape::new(1, 9, 8, 8),
            residual: true,
            offset: 3,
        },
    ]
}

/// Wide maps with small padding, several hundred pixels: the native backend's per-tap GEMM path
/// (padded grid at most 15% wider than the output) over several pixel chunks.
pub fn wide_cases() -> Vec<ConvCase> {
    vec![
        conv(
            Conv2dSpec::new(7, 9, 3).padding(1).activation(Activation::Relu),
            Shape::new(2, 7, 23, 41),
        ),
        conv(Conv2dSpec::new(5, 6, 3).dilation(2).padding(2), Shape::new(1, 5, 13, 45)),
        conv(Conv2dSpec::new(4, 3, 3), Shape::new(1, 4, 9, 40)),
        conv(Conv2dSpec::new(12, 18, 3).groups(3).padding(1), Shape::new(1, 12, 7, 50)),
        ConvCase {
            spec: Conv2dSpec::new(6, 4, 3).padding(1),
            input: Shape::new(1, 6, 6, 30),
            residual: true,
            offset: 2,
        },
    ]
}

/// Layers the native backend's f32 Winograd path takes (3x3, stride 1, at least 32 inputs, 16
/// outputs, 16x16 outputs): odd and even sides, partial tile blocks, residual, activations,
/// channel offsets, no padding.
pub fn winograd_cases() -> Vec<ConvCase> {
    vec![
        conv(
            Conv2dSpec::new(35, 19, 3).padding(1).activation(Activation::Relu),
            Shape::new(2, 35, 17, 22),
        ),
        ConvCase {
            spec: Conv2dSpec::new(32, 16, 3).padding(1).activation(Activation::Relu6),
            input: Shape::new(1, 32, 16, 33),
            residual: true,
            offset: 3,
        },
        conv(Conv2dSpec::new(40, 24, 3), Shape::new(1, 40, 21, 18)),
        ConvCase {
            spec: Conv2dSpec::new(64, 32, 3).padding(1),
            input: Shape::new(1, 64, 40, 40),
            residual: false,
            offset: 1,
        },
    ]
}

/// Layers the bf16 path takes (16 or more output channels, one group) through each of its
/// three routes, with edge sizes: rows not a multiple of 32, odd K, pixels not a multiple of 32.
pub fn bf16_cases() -> Vec<ConvCase> {
    vec![
        ConvCase {
            spec: Conv2dSpec::new(17, 36, 1).activation(Activation::Relu6),
            input: Shape::new(1, 17, 13, 21),
            residual: true,
            offset: 1,
        },
        conv(Conv2dSpec::new(40, 64, 1), Shape::new(1, 40, 30, 30)),
        conv(
            Conv2dSpec::new(19, 32, 3).padding(1).activation(Activation::Relu),
            Shape::new(2, 19, 9, 45),
        ),
        ConvCase {
            spec: Conv2dSpec::new(8, 20, 3).dilation(2).padding(2),
            input: Shape::new(1, 8, 11, 50),
            residual: false,
            offset: 3,
        },
        conv(Conv2dSpec::new(33, 48, 3).dilation(6).padding(6), Shape::new(1, 33, 10, 10)),
        conv(
            Conv2dSpec::new(3, 16, 3).stride(2).padding(1).activation(Activation::Relu6),
            Shape::new(1, 3, 33, 31),
        ),
    ]
}

/// Random data of a case: input, weights, residual, and a prefilled output (so that writes
/// outside the slot would show) with the CPU twin's expected result.
pub struct ConvData {
    pub input: Tensor,
    pub weights: Conv2dWeights,
    pub residual: Option<Tensor>,
    pub prefill: Tensor,
    pub expected: Tensor,
}

impl ConvCase {
    pub fn data(&self, seed: u64) -> ConvData {
        let mut rng = Rng::new(seed);
        let spec = self.spec;
        let input = rng.tensor(self.input);
        let weights =
            Conv2dWeights { weight: rng.vec(spec.weight_len()), bias: rng.vec(spec.out_channels) };
        let result = spec.output_shape(self.input).unwrap();
        let residual = self.residual.then(|| rng.tensor(result));
        let prefill =
            rng.tensor(Shape::new(result.n, result.c + self.offset + 1, result.h, result.w));
        let mut expected = prefill.clone();
        conv2d_cpu_into(
            &input,
            &weights,
            &spec,
            residual.as_ref(),
            &mut expected,
            ChannelOffset(self.offset),
        )
        .unwrap();
        ConvData { input, weights, residual, prefill, expected }
    }
}

/// Every conv case with its seed.
pub fn all_conv_cases() -> Vec<(u64, ConvCase)> {
    [dense_cases(), atrous_cases(), strided_cases(), grouped_cases(), fused_cases(), wide_cases()]
        .into_iter()
        .flatten()
        .enumerate()
        .map(|(i, c)| (i as u64, c))
        .collect()
}
