//! Helpers shared by the integration tests: a deterministic random source, the one GPU
//! context of the test process, and tolerant comparison.

#![allow(dead_code)]

use std::sync::{Arc, OnceLock};

use trigrasp::gpu::{AdapterPreference, GpuContext, GpuOptions};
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

/// The adapter preference for tests: `TRIGRASP_TEST_ADAPTER` (auto, hardware, software).
fn preference() -> AdapterPreference {
    std::env::var("TRIGRASP_TEST_ADAPTER").ok().map_or(AdapterPreference::Auto, |v| v.parse().expect("TRIGRASP_TEST_ADAPTER"))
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
        let ctx = GpuContext::new(GpuOptions { adapter: preference(), apis: None })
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
