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
use trigrasp::model::{Backend, Engine, Model, WeightsFile};
use trigrasp::tensor::{Shape, Tensor};

const TOLERANCE: f32 = 1e-3;

fn golden_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Reads one f32 tensor of a safetensors file as NCHW.
fn read_tensor(path: &Path, name: &str) -> Tensor {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let view = file.tensor(name).unwrap_or_else(|e| panic!("{} has no {name}: {e}", path.display()));
    assert_eq!(view.dtype(), safetensors::Dtype::F32, "{name} must be f32");
    let s = view.shape();
    assert_eq!(s.len(), 4, "{name} must be NCHW");
    let values = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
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
    let names: Vec<String> = cases().iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert!(names.len() >= 3, "expected at least 3 golden cases, found {names:?}");
    let configs: Vec<_> = cases().iter().map(|p| WeightsFile::open(&p.join("weights.safetensors")).unwrap().config).collect();
    assert!(configs.iter().any(|c| c.aspp_rates == [1, 2, 4, 6]), "a [1,2,4,6] case");
    assert!(configs.iter().any(|c| c.aspp_rates.is_empty()), "a no-ASPP case");
    assert!(
        configs.iter().any(|c| c.aspp_rates == [1, 6, 12, 18] && c.backbone != trigrasp::model::Backbone::MobilenetV2),
        "a [1,6,12,18] case with another backbone"
    );
}

fn check_case(dir: &Path, backend: Backend) {
    let model = Arc::new(Model::load(&dir.join("weights.safetensors")).unwrap());
    let input = read_tensor(&dir.join("input.safetensors"), "input");
    let outputs = dir.join("outputs.safetensors");
    let mut engine = Engine::new(model, backend.clone()).unwrap();
    let maps = engine.run(&input).unwrap();
    let what = |map: &str| format!("{} {map} on {}", dir.display(), backend.describe());
    assert_close(&what("confidence"), &maps.confidence, &read_tensor(&outputs, "confidence"), TOLERANCE);
    assert_close(&what("angle"), &maps.angle, &read_tensor(&outputs, "angle"), TOLERANCE);
    assert_close(&what("width"), &maps.width, &read_tensor(&outputs, "width"), TOLERANCE);
}

#[test]
fn cpu_twins_match_pytorch() {
    for dir in cases() {
        check_case(&dir, Backend::CpuReference);
    }
}

#[test]
fn native_cpu_matches_pytorch() {
    for dir in cases() {
        check_case(&dir, Backend::Native(trigrasp::native::NativeOptions::default()));
    }
}

#[test]
fn wgpu_matches_pytorch() {
    for dir in cases() {
        check_case(&dir, Backend::Wgpu(gpu_shared().clone()));
    }
}
