//! Parity with the PyTorch twin: for every case under `tests/golden/` (made by
//! `train/gnac/golden.py`), the Rust graph on the CPU twins and on wgpu reproduces the three
//! output maps PyTorch computed from the same weights and input.
//!
//! Tolerance: `max |rust - torch| <= 1e-3 * max(1, max |torch|)` per map (about 1e-3 absolute
//! on logits of order one).

mod common;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use common::{assert_close, gpu_shared};
use trigrasp::backend::native::NativeBackend;
use trigrasp::backend::reference::ReferenceBackend;
use trigrasp::backend::wgpu::WgpuBackend;
use trigrasp::backend::{Backend, Engine, HardwarePath};
use trigrasp::model::{Model, WeightsFile};
use trigrasp::tensor::{Shape, Tensor};

const TOLERANCE: f32 = 1e-3;

fn golden_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Reads one f32 tensor of a safetensors file as NCHW.
fn read_tensor(path: &Path, name: &str) -> Tensor {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let view =
        file.tensor(name).unwrap_or_else(|e| panic!("{} has no {name}: {e}", path.display()));
    assert_eq!(view.dtype(), safetensors::Dtype::F32, "{name} must be f32");
    let s = view.shape();
    assert_eq!(s.len(), 4, "{name} must be NCHW");
    let values =
        view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    Tensor::from_vec(Shape::new(s[0], s[1], s[2], s[3]), values).unwrap()
}

fn cases() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(golden_root())
        .expect("tests/golden exists")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("weights.safetensors").exists())
        .collect();
    dirs.sort();
    dirs
}

#[test]
fn golden_cases_cover_the_required_variants() {
    let names: Vec<String> =
        cases().iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert!(names.len() >= 3, "expected at least 3 golden cases, found {names:?}");
    let configs: Vec<_> = cases()
        .iter()
        .map(|p| WeightsFile::open(&p.join("weights.safetensors")).unwrap().config)
        .collect();
    assert!(configs.iter().any(|c| c.aspp_rates == [1, 2, 4, 6]), "a [1,2,4,6] case");
    assert!(configs.iter().any(|c| c.aspp_rates.is_empty()), "a no-ASPP case");
    assert!(
        configs.iter().any(|c| c.aspp_rates == [1, 6, 12, 18]
            && c.backbone != trigrasp::model::Backbone::MobilenetV2),
        "a [1,6,12,18] case with another backbone"
    );
}

fn check_case(dir: &Path, backend: Arc<dyn Backend>) {
    check_case_within(dir, backend, TOLERANCE)
}

fn check_case_within(dir: &Path, backend: Arc<dyn Backend>, tolerance: f32) {
    let model = Arc::new(Model::load(&dir.join("weights.safetensors")).unwrap());
    let input = read_tensor(&dir.join("input.safetensors"), "input");
    let outputs = dir.join("outputs.safetensors");
    let mut engine = Engine::new(model, backend.clone()).unwrap();
    let maps = engine.run(&input).unwrap();
    let what = |map: &str| format!("{} {map} on {}", dir.display(), backend.describe());
    assert_close(
        &what("confidence"),
        &maps.confidence,
        &read_tensor(&outputs, "confidence"),
        tolerance,
    );
    assert_close(&what("angle"), &maps.angle, &read_tensor(&outputs, "angle"), tolerance);
    assert_close(&what("width"), &maps.width, &read_tensor(&outputs, "width"), tolerance);
}

#[test]
fn cpu_twins_match_pytorch() {
    for dir in cases() {
        check_case(&dir, Arc::new(ReferenceBackend));
    }
}

#[test]
fn native_cpu_matches_pytorch() {
    for dir in cases() {
        check_case(&dir, NativeBackend::arc(trigrasp::backend::native::NativeOptions::default()));
    }
}

/// bf16 rounds every input and weight of the big layers to 8 mantissa bits (relative error
/// 2^-9 each) through some 60 layers: on these random-weight networks the worst pixel moves by
/// up to 9% of the maps' scale (measured: 0.05-0.15 on scales 1-15). The per-layer test in
/// tests/native.rs checks the bf16 arithmetic itself at 1e-4; this one catches wiring and
/// layout errors, which move values by the whole scale. Accuracy: docs/accuracy.md.
const BF16_TOLERANCE: f32 = 0.1;

#[test]
fn native_cpu_bf16_stays_near_pytorch() {
    use trigrasp::backend::native::NativeOptions;
    use trigrasp::backend::{PrecisionChoice, PrecisionError};
    match PrecisionChoice::Bf16.native() {
        Ok(precision) => {
            for dir in cases() {
                check_case_within(
                    &dir,
                    NativeBackend::arc(NativeOptions { precision, ..NativeOptions::default() }),
                    BF16_TOLERANCE,
                );
            }
        }
        // Without AMX there is no bf16 path to check; the refusal is what such a host gets.
        Err(e) => {
            assert_eq!(e, PrecisionError::NoAmx);
            HardwarePath::Amx.not_run("native bf16 against PyTorch", e);
        }
    }
}

#[test]
fn wgpu_matches_pytorch() {
    for dir in cases() {
        check_case(&dir, WgpuBackend::arc(gpu_shared().clone()));
    }
}

/// f16 storage on the GPU path: every stored value (activations, weights, biases) rounded to
/// 11 significant bits, products summed in f32. On these networks the worst pixel moves by
/// 0.0013-0.0094 of the maps' scale (measured on llvmpipe; the no-ASPP case the most), bounded
/// with a 2x margin; wiring and layout errors move values by the whole scale. Accuracy of the
/// shipped weights in f16: docs/accuracy.md.
const F16_TOLERANCE: f32 = 0.02;

#[test]
fn wgpu_f16_stays_near_pytorch() {
    use trigrasp::backend::wgpu::{GpuPrecision, WgpuOptions};
    use trigrasp::backend::PrecisionError;
    let options = WgpuOptions { precision: GpuPrecision::F16, ..Default::default() };
    match WgpuBackend::with_options(gpu_shared().clone(), options) {
        Ok(backend) => {
            for dir in cases() {
                check_case_within(&dir, Arc::new(backend.clone()), F16_TOLERANCE);
            }
        }
        // Without SHADER_F16 there is no f16 path to check; the refusal is what it gets.
        Err(e) => {
            assert!(matches!(e, PrecisionError::NoShaderF16 { .. }), "{e}");
            HardwarePath::F16.not_run("wgpu f16 against PyTorch", e);
        }
    }
}

/// The environment variable naming a folder of golden cases made on demand (not committed:
/// a ResNet's fixed widths make even layers [1,1,1,1] about 20 MB of weights).
const EXTRA_GOLDEN_ENV: &str = "TRIGRASP_GOLDEN_EXTRA";

/// ResNet against PyTorch: `.ci/run` makes `resnet_tiny_aspp1369` with `train/gnac/golden.py
/// --case resnet_tiny_aspp1369 --out DIR` and runs this with `TRIGRASP_GOLDEN_EXTRA=DIR` (the
/// PyTorch ResNet is itself checked against torchvision's in `train/tests`). Run by hand:
/// `cd train && python -m gnac.golden --case resnet_tiny_aspp1369 --out /tmp/g`, then
/// `TRIGRASP_GOLDEN_EXTRA=/tmp/g cargo test --test golden -- --ignored`.
#[test]
#[ignore = "needs a ResNet golden made by PyTorch in TRIGRASP_GOLDEN_EXTRA (.ci/run makes one)"]
fn resnet_matches_pytorch_on_every_backend() {
    let root = std::env::var_os(EXTRA_GOLDEN_ENV)
        .unwrap_or_else(|| panic!("{EXTRA_GOLDEN_ENV} names no folder of golden cases"));
    let dir = Path::new(&root).join("resnet_tiny_aspp1369");
    let config = WeightsFile::open(&dir.join("weights.safetensors")).unwrap().config;
    assert!(
        matches!(config.backbone, trigrasp::model::Backbone::Resnet { .. }),
        "{}: not a ResNet case",
        dir.display()
    );
    check_case(&dir, Arc::new(ReferenceBackend));
    check_case(&dir, NativeBackend::arc(trigrasp::backend::native::NativeOptions::default()));
    check_case(&dir, WgpuBackend::arc(gpu_shared().clone()));
}
