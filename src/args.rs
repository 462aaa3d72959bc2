//! The arguments every command that runs the model shares (`predict`, `eval`, `serve`): which
//! weights, backend, head evaluation and precision, each a flag and an environment variable.
//! The edge parses the user's words into the inner layers' types here, and finds the shipped
//! weights.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use thiserror::Error;

use crate::backend::PrecisionChoice;
use crate::backend::{
    AutoChoice, AutoOptions, BackendChoice, BackendError, Engine, HeadEvaluation, OpenedBackend,
};
use crate::model::{Model, ModelError};

/// The shipped weights, relative to the repository root (or an installation's root).
pub const SHIPPED_WEIGHTS: &str = "weights/gnac-mbv2.safetensors";

/// Which weights and backend run the model.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct ModelArgs {
    /// Weights file (safetensors); default: the shipped weights (`weights/gnac-mbv2.safetensors`
    /// under the working directory, else beside or above the executable).
    #[arg(long, env = "TRIGRASP_WEIGHTS")]
    pub weights: Option<PathBuf>,
    /// Backend: auto (a hardware GPU and the CPU each timed on a detection, the faster serving;
    /// the CPU without a hardware GPU), cpu, gpu, software (wgpu on lavapipe), cpu-reference
    /// (the kernel twins).
    #[arg(long, env = "TRIGRASP_BACKEND", default_value = "auto", value_parser = parse_backend)]
    pub backend: BackendChoice,
    /// Angle and width heads: peaks (only at the confidence peaks, on the cpu, gpu and software
    /// backends; cpu-reference computes whole maps; the same grasps for less work) or dense
    /// (whole maps).
    #[arg(long, env = "TRIGRASP_HEADS", default_value = "peaks", value_parser = parse_heads)]
    pub heads: HeadEvaluation,
    /// Arithmetic: f32, f16 (storage of the GPU backends, adapters with SHADER_F16), bf16 (the
    /// cpu backend's convolutions, AMX CPUs) or auto (bf16 on AMX CPUs, f16 on GPUs with
    /// SHADER_F16, else f32); a precision the backend cannot run is an error.
    #[arg(long, env = "TRIGRASP_PRECISION", default_value = "f32")]
    #[arg(value_name = "f32|f16|bf16|auto", value_parser = parse_precision)]
    pub precision: PrecisionChoice,
}

/// Why the model could not be made ready.
#[derive(Debug, Error)]
pub enum LoadError {
    /// The weights file could not be read or parsed, or does not match its configuration.
    #[error("loading weights {path}: {source}")]
    Weights {
        /// The weights file tried, as given or found.
        path: String,
        /// Why loading it failed.
        source: ModelError,
    },
    /// The chosen backend could not be opened or could not take the model.
    #[error(transparent)]
    Backend(#[from] BackendError),
}

impl ModelArgs {
    /// The weights file: the one given, else the shipped weights ([`default_weights_path`]).
    pub fn weights_path(&self) -> PathBuf {
        self.weights.clone().unwrap_or_else(default_weights_path)
    }

    /// Loads the weights and binds them to the chosen backend.
    pub fn engine(&self) -> Result<Engine, LoadError> {
        Ok(self.open()?.0)
    }

    /// Loads the weights and binds them to the chosen backend; with `auto`, also how it chose
    /// (a hardware GPU and the CPU timed against each other when both are usable).
    pub fn open(&self) -> Result<(Engine, Option<AutoChoice>), LoadError> {
        let path = self.weights_path();
        let model = Model::load(&path)
            .map_err(|source| LoadError::Weights { path: path.display().to_string(), source })?;
        let model = Arc::new(model);
        let options = AutoOptions { heads: self.heads, ..Default::default() };
        let OpenedBackend { backend, auto } =
            self.backend.open_for(&model, self.precision, &options)?;
        Ok((Engine::new(model, backend)?.with_head_evaluation(self.heads), auto))
    }
}

/// `--backend`: auto, cpu (native), cpu-reference, gpu (wgpu) or software (lavapipe).
pub fn parse_backend(s: &str) -> Result<BackendChoice, String> {
    let choice = match s.to_ascii_lowercase().as_str() {
        "native" => Some(BackendChoice::Cpu),
        "reference" => Some(BackendChoice::CpuReference),
        "wgpu" => Some(BackendChoice::Gpu),
        "wgpu-software" | "lavapipe" => Some(BackendChoice::Software),
        name => BackendChoice::NAMES.iter().find(|(_, n)| *n == name).map(|(c, _)| *c),
    };
    choice.ok_or_else(|| {
        format!("unknown backend {s:?}: use auto, cpu, gpu, software or cpu-reference")
    })
}

/// `--heads`: peaks or dense.
pub fn parse_heads(s: &str) -> Result<HeadEvaluation, String> {
    match s.to_ascii_lowercase().as_str() {
        "peaks" | "at-peaks" => Ok(HeadEvaluation::AtPeaks),
        "dense" => Ok(HeadEvaluation::Dense),
        _ => Err(format!("unknown head evaluation {s:?}: use peaks or dense")),
    }
}

/// `--precision`: auto, f32, bf16 or f16.
pub fn parse_precision(s: &str) -> Result<PrecisionChoice, String> {
    s.parse().map_err(|e: crate::backend::PrecisionError| e.to_string())
}

/// Where the shipped weights are: under the working directory, else under the folder of the
/// executable or one of its parents (a checkout's `target/release/trigrasp`, an installation's
/// `bin/`). Never a path fixed at build time: a copied binary finds the weights beside it or
/// says plainly that it did not.
pub fn default_weights_path() -> PathBuf {
    let local = PathBuf::from(SHIPPED_WEIGHTS);
    if local.exists() {
        return local;
    }
    let exe = std::env::current_exe().ok();
    exe.as_deref()
        .and_then(Path::parent)
        .into_iter()
        .flat_map(Path::ancestors)
        .map(|dir| dir.join(SHIPPED_WEIGHTS))
        .find(|p| p.exists())
        .unwrap_or(local)
}
