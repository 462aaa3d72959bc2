//! The backend-generic suite: every GNAC variant builds and runs on every backend, and each
//! backend agrees with the reference backend (the CPU twins) on the whole maps (again on
//! another input), on a second run
//! of the same plan, and on the heads read at chosen pixels through `Features`. One module of
//! tests per backend (`backend_suite!`), each tolerance stated once. Weights are random here
//! (tests/golden.rs checks against PyTorch; tests/kernels.rs and tests/native.rs check each
//! kernel against its twin).
//!
//! Tolerance: `max |backend - reference| <= tol * max(1, max |reference|)` per output map.

mod common;

use std::sync::Arc;

use common::{assert_close, gpu_shared, random_model, Rng};
use trigrasp::backend::native::{NativeBackend, NativeOptions, Precision};
use trigrasp::backend::reference::ReferenceBackend;
use trigrasp::backend::wgpu::{ConvMode, GpuPrecision, WgpuBackend, WgpuOptions};
use trigrasp::backend::{
    Backend, BackendChoice, BackendError, Engine, HardwarePath, PrecisionChoice, PrecisionError,
};
use trigrasp::model::{Backbone, ModelConfig};
use trigrasp::tensor::{Shape, Tensor};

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
    // Another input on the same prepared plan: nothing the first runs computed is reused (the
    // native plan keeps the heads' shared transformed input within a run only).
    let other = Rng::new(seed + 2).tensor(Shape::new(1, 3, size, size));
    let (want, got) = (reference.run(&other).unwrap(), engine.run(&other).unwrap());
    assert_close(&what("confidence, another input"), &got.confidence, &want.confidence, tolerance);
    assert_close(&what("angle, another input"), &got.angle, &want.angle, tolerance);
    assert_close(&what("width, another input"), &got.width, &want.width, tolerance);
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

/// The same checks on every backend: `backend_suite! { name => backend, tolerance; }` makes
/// one module of tests per backend, each variant against the reference. `backend` is a
/// `Result<Arc<dyn Backend>, Unavailable>`: a backend this host cannot run (bf16 without AMX,
/// f16 without SHADER_F16) checks that it is refused for that reason and says so plainly, or
/// fails where `TRIGRASP_REQUIRE` names the path; any other error is a failure.
macro_rules! backend_suite {
    ($($name:ident => $backend:expr, $tolerance:expr;)*) => {$(
        mod $name {
            use super::*;

            fn check(config: ModelConfig, seed: u64) {
                let backend: Result<Arc<dyn Backend>, Unavailable> = $backend;
                match backend {
                    Ok(backend) => check_against_reference(&backend, $tolerance, config, seed),
                    Err(Unavailable(path, why)) => path.not_run(stringify!($name), why),
                }
            }

            #[test]
            fn mobilenet_v2_with_aspp_1_2_4_6() {
                check(small(Backbone::MobilenetV2, 16, vec![1, 2, 4, 6], 48), 1);
            }

            /// Heads on a 16x16 map with 40 decoder channels: the native backend runs their
            /// first layers by Winograd, sharing one transformed input within a run.
            #[test]
            fn mobilenet_v2_at_64_with_heads_by_winograd() {
                check(small(Backbone::MobilenetV2, 16, vec![1, 2], 64), 5);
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

/// Why a backend of the suite cannot run here: the hardware path it lacks, and the refusal.
struct Unavailable(HardwarePath, PrecisionError);

/// The native backend in bf16, where this CPU has AMX; the refusal must be `NoAmx`.
fn native_bf16() -> Result<Arc<dyn Backend>, Unavailable> {
    match PrecisionChoice::Bf16.native() {
        Ok(p) => Ok(native(2, p)),
        Err(e @ PrecisionError::NoAmx) => Err(Unavailable(HardwarePath::Amx, e)),
        Err(e) => panic!("bf16 refused for a reason other than AMX: {e}"),
    }
}

/// The wgpu backend on the tests' adapter in `precision`, its dense convolutions on the
/// kernels `conv` says. Only f16 on an adapter without SHADER_F16 may be refused; any other
/// error (the backend failing to build) fails the test.
fn wgpu(precision: GpuPrecision, conv: ConvMode) -> Result<Arc<dyn Backend>, Unavailable> {
    let ctx = gpu_shared().clone();
    match WgpuBackend::with_options(ctx, WgpuOptions { precision, conv }) {
        Ok(backend) => Ok(Arc::new(backend)),
        Err(e @ PrecisionError::NoShaderF16 { .. }) if precision == GpuPrecision::F16 => {
            Err(Unavailable(HardwarePath::F16, e))
        }
        Err(e) => panic!("the wgpu backend ({precision:?}, {conv:?}) failed to build: {e}"),
    }
}

// Tolerances against the reference, relative to each map's largest value, stated once here:
// f32 backends differ only in summation order (1e-3); bf16 rounds every input and weight of the
// big layers to 8 mantissa bits through some 60 layers, which moves the worst pixel of these
// random networks by up to 9% of the maps' scale (tests/golden.rs gives the measurement); f16
// storage rounds every stored value (activations, weights, biases) to 11 significant bits
// (2^-11 relative) and sums in f32: WGPU_F16_TOLERANCE.
backend_suite! {
    native_f32 => Ok(native(2, Precision::F32)), 1e-3;
    native_f32_one_thread => Ok(native(1, Precision::F32)), 1e-3;
    native_bf16 => native_bf16(), 0.1;
    wgpu => Ok(WgpuBackend::arc(gpu_shared().clone())), 1e-3;
    wgpu_f16 => wgpu(GpuPrecision::F16, ConvMode::Auto), WGPU_F16_TOLERANCE;
    // Every dense layer forced onto one kernel (the stem and the narrow heads included).
    wgpu_direct => wgpu(GpuPrecision::F32, ConvMode::Direct), 1e-3;
    wgpu_gemm => wgpu(GpuPrecision::F32, ConvMode::Gemm), 1e-3;
    wgpu_gemm_f16 => wgpu(GpuPrecision::F16, ConvMode::Gemm), WGPU_F16_TOLERANCE;
}

/// f16 storage against the f32 reference: the worst pixel of the four variants here moves by
/// 6.4e-4 of the maps' scale (measured on llvmpipe; the 2^-11 rounding of every stored value
/// through up to 104 layers, 1e-7 in f32), bounded with an 8x margin; a wiring or layout error
/// moves values by the whole scale.
const WGPU_F16_TOLERANCE: f32 = 5e-3;

/// `--precision` on each backend: the precision it runs, or a typed error naming why not.
#[test]
fn each_backend_runs_the_precisions_it_has_and_refuses_the_others() {
    let precision_error =
        |choice: BackendChoice, precision: PrecisionChoice| match choice.open_with(precision) {
            Err(BackendError::Precision(e)) => e,
            Err(e) => panic!("{choice:?} {precision:?}: expected a precision error, got {e}"),
            Ok(b) => {
                panic!("{choice:?} {precision:?}: expected a precision error, got {}", b.describe())
            }
        };
    let runs = |choice: BackendChoice, precision: PrecisionChoice| {
        let backend = choice.open_with(precision).unwrap();
        assert!(backend.describe().contains(backend.precision()), "{}", backend.describe());
        backend.precision()
    };
    // The cpu backends: never f16; the reference f32 only.
    assert!(matches!(
        precision_error(BackendChoice::Cpu, PrecisionChoice::F16),
        PrecisionError::NotOnBackend { precision: "f16", backend: "cpu", .. }
    ));
    assert!(matches!(
        precision_error(BackendChoice::CpuReference, PrecisionChoice::Bf16),
        PrecisionError::NotOnBackend { backend: "cpu-reference", .. }
    ));
    assert_eq!(runs(BackendChoice::Cpu, PrecisionChoice::F32), "f32");
    assert_eq!(runs(BackendChoice::CpuReference, PrecisionChoice::Auto), "f32");
    // The software adapter: f32 always, f16 exactly where it has SHADER_F16, never bf16.
    let f16 = gpu_shared().supports(GpuPrecision::F16);
    assert_eq!(runs(BackendChoice::Software, PrecisionChoice::F32), "f32");
    assert_eq!(
        runs(BackendChoice::Software, PrecisionChoice::Auto),
        if f16 { "f16" } else { "f32" }
    );
    if f16 {
        assert_eq!(runs(BackendChoice::Software, PrecisionChoice::F16), "f16");
    } else {
        let e = precision_error(BackendChoice::Software, PrecisionChoice::F16);
        assert!(matches!(e, PrecisionError::NoShaderF16 { .. }), "{e}");
    }
    let e = precision_error(BackendChoice::Software, PrecisionChoice::Bf16);
    assert!(matches!(e, PrecisionError::NotOnBackend { precision: "bf16", backend: "wgpu", .. }));
    assert_eq!(PrecisionChoice::Auto.gpu(gpu_shared()).unwrap() == GpuPrecision::F16, f16);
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
