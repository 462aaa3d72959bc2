//! Benchmarks behind `trigrasp bench`: [`kernels`] times each kernel family on GNAC layer
//! shapes; [`model`] times the whole forward pass of a weights file on each backend, its
//! convolution layers' throughput and the machine's GEMM peak; [`scales`] times the whole
//! detector at several sets of scales (the cost of multi-scale detection). `bench/run` drives
//! the last two, the model next to PyTorch and ONNX Runtime.

pub mod kernels;
pub mod model;
pub mod scales;

use std::time::Instant;

use serde::Serialize;

use crate::tensor::{Shape, Tensor};

pub use kernels::{bench_kernels, BenchConfig, BenchRow};
pub use model::{
    bench_model, gemm_peak, BackendReport, GemmPeak, ModelBenchConfig, ModelBenchError,
    ModelBenchReport,
};
pub use scales::{bench_scales, ScalesBenchConfig, ScalesBenchError, ScalesBenchReport};

/// The distribution of one measurement over its timed runs, in milliseconds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    /// Middle run (the upper one of the two middles for an even count).
    pub median_ms: f64,
    /// Fastest run.
    pub min_ms: f64,
    /// Slowest run.
    pub max_ms: f64,
    /// 90th percentile, nearest rank.
    pub p90_ms: f64,
    /// Timed runs.
    pub runs: usize,
}

impl Spread {
    /// The spread of `times` (milliseconds, any order); `None` when there are none.
    pub fn from_ms(mut times: Vec<f64>) -> Option<Self> {
        if times.is_empty() {
            return None;
        }
        times.sort_by(f64::total_cmp);
        let n = times.len();
        let p90 = times[(n * 9).div_ceil(10).max(1) - 1];
        Some(Self {
            median_ms: times[n / 2],
            min_ms: times[0],
            max_ms: times[n - 1],
            p90_ms: p90,
            runs: n,
        })
    }

    /// Times `runs` calls of `run` (at least one).
    pub fn measure<E>(runs: usize, mut run: impl FnMut() -> Result<(), E>) -> Result<Self, E> {
        let mut times = Vec::with_capacity(runs.max(1));
        for _ in 0..runs.max(1) {
            let start = Instant::now();
            run()?;
            times.push(start.elapsed().as_secs_f64() * 1e3);
        }
        Ok(Self::from_ms(times).expect("at least one run"))
    }
}

/// GFLOP/s of `flops` floating-point operations in `ms` milliseconds.
pub fn gflops(flops: u64, ms: f64) -> f64 {
    flops as f64 / (ms * 1e6)
}

/// A deterministic, non-trivial fill in [-1, 1).
fn filled(shape: Shape) -> Tensor {
    Tensor::pattern(shape)
}

#[cfg(test)]
mod tests {
    use super::Spread;

    #[test]
    fn spread_of_ten_runs() {
        let s = Spread::from_ms((1..=10).rev().map(f64::from).collect()).unwrap();
        assert_eq!((s.median_ms, s.min_ms, s.max_ms, s.p90_ms, s.runs), (6.0, 1.0, 10.0, 9.0, 10));
        let one = Spread::from_ms(vec![2.5]).unwrap();
        assert_eq!((one.median_ms, one.p90_ms, one.runs), (2.5, 2.5, 1));
        assert!(Spread::from_ms(Vec::new()).is_none());
    }
}
