//! The arithmetic a user asks for (`--precision`, `TRIGRASP_PRECISION`) and what each backend
//! makes of it: bf16 is the native CPU kernels' (AMX), f16 the GPU path's (`SHADER_F16`), f32
//! runs everywhere, and `auto` takes the fast one the backend has. A precision a backend cannot
//! run is a [`PrecisionError`], never a silent fallback.

use super::native::Precision;
use super::wgpu::{GpuContext, GpuPrecision};

/// The precision as a user picks it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PrecisionChoice {
    /// The backend's fast precision where the machine has it: bf16 on AMX CPUs (cpu backend),
    /// f16 on adapters with `SHADER_F16` (gpu, software), f32 elsewhere.
    Auto,
    /// f32 on every backend.
    #[default]
    F32,
    /// bf16 convolutions of the native CPU kernels (AMX CPUs only).
    Bf16,
    /// f16 storage of the GPU path, f32 accumulation (adapters with `SHADER_F16` only).
    F16,
}

impl PrecisionChoice {
    /// Every choice with its name, as the command line spells it.
    pub const NAMES: [(Self, &'static str); 4] =
        [(Self::Auto, "auto"), (Self::F32, "f32"), (Self::Bf16, "bf16"), (Self::F16, "f16")];

    /// The name of the choice, as the command line spells it.
    pub fn name(self) -> &'static str {
        Self::NAMES.iter().find(|(c, _)| *c == self).map_or("f32", |(_, n)| n)
    }

    /// What the native CPU kernels run for this choice on this host.
    pub fn native(self) -> Result<Precision, PrecisionError> {
        match self {
            Self::Auto => Ok(Precision::fastest()),
            Self::F32 => Ok(Precision::F32),
            Self::Bf16 if Precision::Bf16.runs_here() => Ok(Precision::Bf16),
            Self::Bf16 => Err(PrecisionError::NoAmx),
            Self::F16 => Err(PrecisionError::NotOnBackend {
                precision: "f16",
                backend: "cpu",
                runs: "f32 or bf16; f16 is the GPU path's (--backend gpu or software)",
            }),
        }
    }

    /// What the GPU path runs for this choice on `ctx`'s device.
    pub fn gpu(self, ctx: &GpuContext) -> Result<GpuPrecision, PrecisionError> {
        let f16 = ctx.supports(GpuPrecision::F16);
        match self {
            Self::Auto if f16 => Ok(GpuPrecision::F16),
            Self::Auto | Self::F32 => Ok(GpuPrecision::F32),
            Self::F16 if f16 => Ok(GpuPrecision::F16),
            Self::F16 => Err(PrecisionError::NoShaderF16 { adapter: ctx.adapter.to_string() }),
            Self::Bf16 => Err(PrecisionError::NotOnBackend {
                precision: "bf16",
                backend: "wgpu",
                runs: "f32 or f16; bf16 is the cpu backend's (AMX CPUs)",
            }),
        }
    }

    /// Checks the choice for the reference backend, which runs f32 only.
    pub fn reference(self) -> Result<(), PrecisionError> {
        match self {
            Self::Auto | Self::F32 => Ok(()),
            other => Err(PrecisionError::NotOnBackend {
                precision: other.name(),
                backend: "cpu-reference",
                runs: "f32 only (it is the oracle of the others)",
            }),
        }
    }
}

impl std::str::FromStr for PrecisionChoice {
    type Err = PrecisionError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "fp32" => Ok(Self::F32),
            "fp16" | "half" => Ok(Self::F16),
            name => Self::NAMES
                .iter()
                .find(|(_, n)| *n == name)
                .map(|(c, _)| *c)
                .ok_or_else(|| PrecisionError::Unknown(s.to_string())),
        }
    }
}

/// Why a precision cannot be used.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum PrecisionError {
    /// bf16 asked for on a CPU (or kernel) without AMX.
    #[error("bf16 precision needs a CPU with AMX (amx-tile, amx-bf16) and a kernel that grants it; use f32 here")]
    NoAmx,
    /// f16 asked for on an adapter without `SHADER_F16`.
    #[error("f16 precision needs an adapter with the SHADER_F16 feature, which {adapter} lacks (`trigrasp devices` lists its features); use f32 here")]
    NoShaderF16 {
        /// The adapter, as `trigrasp devices` names it.
        adapter: String,
    },
    /// A precision of another backend.
    #[error("the {backend} backend does not run {precision}: it runs {runs}")]
    NotOnBackend {
        /// The precision asked for.
        precision: &'static str,
        /// The backend.
        backend: &'static str,
        /// What it runs instead.
        runs: &'static str,
    },
    /// Not a precision name.
    #[error("unknown precision {0:?}: use auto, f32, bf16 or f16")]
    Unknown(String),
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::native::kernels::amx;

    #[test]
    fn names_parse_and_unknown_ones_are_refused() {
        for (choice, name) in PrecisionChoice::NAMES {
            assert_eq!(name.parse::<PrecisionChoice>(), Ok(choice));
            assert_eq!(name.to_uppercase().parse::<PrecisionChoice>(), Ok(choice));
            assert_eq!(choice.name(), name);
        }
        assert_eq!("fp16".parse::<PrecisionChoice>(), Ok(PrecisionChoice::F16));
        assert_eq!("FP32".parse::<PrecisionChoice>(), Ok(PrecisionChoice::F32));
        let err = "f8".parse::<PrecisionChoice>().unwrap_err();
        assert_eq!(err, PrecisionError::Unknown("f8".into()));
        assert!(err.to_string().contains("auto, f32, bf16 or f16"), "{err}");
        assert_eq!(PrecisionChoice::default(), PrecisionChoice::F32);
    }

    #[test]
    fn the_native_kernels_run_f32_bf16_with_amx_and_never_f16() {
        assert_eq!(PrecisionChoice::F32.native(), Ok(Precision::F32));
        assert_eq!(PrecisionChoice::Auto.native(), Ok(Precision::fastest()));
        let bf16 = PrecisionChoice::Bf16.native();
        if amx::available() {
            assert_eq!(bf16, Ok(Precision::Bf16));
        } else {
            assert_eq!(bf16, Err(PrecisionError::NoAmx));
        }
        let f16 = PrecisionChoice::F16.native().unwrap_err();
        assert!(matches!(
            f16,
            PrecisionError::NotOnBackend { precision: "f16", backend: "cpu", .. }
        ));
        assert!(f16.to_string().contains("--backend gpu or software"), "{f16}");
    }

    #[test]
    fn the_reference_runs_f32_only() {
        assert_eq!(PrecisionChoice::F32.reference(), Ok(()));
        assert_eq!(PrecisionChoice::Auto.reference(), Ok(()));
        for choice in [PrecisionChoice::Bf16, PrecisionChoice::F16] {
            let err = choice.reference().unwrap_err();
            assert!(err.to_string().contains("cpu-reference"), "{err}");
            assert!(err.to_string().contains(choice.name()), "{err}");
        }
    }
}
