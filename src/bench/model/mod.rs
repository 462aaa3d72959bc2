//! `trigrasp bench model`: the whole GNAC forward pass of a weights file at one input size
//! (batch 1) on each requested backend: median and spread over timed runs after warm-up, the
//! convolution layers' achieved GFLOP/s, and on the native backend the share of the machine's
//! GEMM peak (one large sgemm through the `gemm` crate, timed in the same command). Every
//! backend also times the detector's inference; where it profiles its nodes (native: wall
//! clock; wgpu: GPU timestamp queries) the stage and node tables say where the time goes, and
//! a wgpu backend reports what one forward dispatches and moves ([`TrafficReport`]).
//!
//! One concept per file: `report.rs` (the configuration, the errors and the report's types;
//! it uses none of its siblings), `peaks.rs` (the GEMM and AMX peaks), `layers.rs` (each
//! convolution timed alone), `stages.rs` (the detector's inference by stage and node),
//! `display.rs` (the table) and `driver.rs` ([`bench_model`], which uses the others).

mod display;
mod driver;
mod layers;
mod peaks;
mod report;
mod stages;

pub use driver::bench_model;
pub use peaks::{amx_gemm_peak, gemm_peak};
pub use report::{
    BackendReport, BatchTiming, ConvLayers, GemmPeak, LayerGroup, LayerTiming, ModelBenchConfig,
    ModelBenchError, ModelBenchReport, StageTime, TrafficReport, PEAKS_TIMED,
};
