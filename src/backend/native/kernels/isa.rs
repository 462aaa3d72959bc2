//! The kernel table: which instruction-set row the native kernels run in this process, chosen
//! once from the CPU's features ([`CpuFeatures`], read by CPUID once) and narrowed by
//! [`SIMD_ENV`] (`TRIGRASP_SIMD`). Every hot loop asks it ([`kernel_table`]): the `wide_simd!`
//! copies (`super::simd::has_wide_simd`, `has_avx2`), the AMX products (`super::amx::available`)
//! and the `gemm` crate's kernels (`super::sgemm::SgemmKernels::current`). A new instruction set
//! is a [`KernelRow`], its condition in [`KernelRow::supported`] and its kernels' files.

use std::sync::OnceLock;

/// The environment variable that narrows the kernel table: `TRIGRASP_SIMD=avx2` (or `narrow`)
/// runs the native kernels as on an AVX2-only CPU, `portable` as on an x86-64 baseline one,
/// `avx512` keeps AVX-512 but not AMX; `amx` (or unset) takes the best row the CPU has.
pub const SIMD_ENV: &str = "TRIGRASP_SIMD";

/// One row of the kernel table, lowest first: each row's kernels need the features of the rows
/// below it too.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum KernelRow {
    /// The x86-64 baseline (SSE2, 4 f32 lanes): the plain loops as built.
    Portable,
    /// AVX2 + FMA, 8 f32 lanes: the `wide_simd!` loops' AVX2 twins.
    Avx2,
    /// AVX-512 F/BW/VL + FMA, 16 f32 lanes: the `wide_simd!` loops' AVX-512 twins and the
    /// `gemm` crate's AVX-512 kernels.
    Avx512,
    /// AMX-BF16 tiles (with AVX512-BF16 for the conversions, and the tile state granted by the
    /// kernel): the bf16 products and the channels-last layout.
    Amx,
}

impl KernelRow {
    /// Every row, lowest first.
    pub const ALL: [KernelRow; 4] = [Self::Portable, Self::Avx2, Self::Avx512, Self::Amx];

    /// The row's name, as [`SIMD_ENV`] spells it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Portable => "portable",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
            Self::Amx => "amx",
        }
    }

    /// Whether a CPU with `features` runs this row's kernels.
    pub fn supported(self, features: &CpuFeatures) -> bool {
        match self {
            Self::Portable => true,
            Self::Avx2 => features.avx2_fma,
            Self::Avx512 => features.avx2_fma && features.avx512,
            Self::Amx => {
                features.avx2_fma && features.avx512 && features.avx512_bf16 && features.amx_granted
            }
        }
    }

    /// The row [`SIMD_ENV`]'s value names (`narrow` is `avx2`).
    fn parse(value: &str) -> Option<Self> {
        match value.trim().to_ascii_lowercase().as_str() {
            "narrow" => Some(Self::Avx2),
            name => Self::ALL.into_iter().find(|row| row.name() == name),
        }
    }
}

/// What the CPU offers the native kernels, read once.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CpuFeatures {
    /// The CPU's model name (`/proc/cpuinfo`), or "unknown CPU".
    pub model: String,
    /// AVX2 and FMA.
    pub avx2_fma: bool,
    /// AVX-512 F, BW and VL.
    pub avx512: bool,
    /// AVX512-BF16 (`vdpbf16ps`, the bf16 conversions).
    pub avx512_bf16: bool,
    /// AMX-TILE and AMX-BF16 by CPUID.
    pub amx: bool,
    /// The kernel granted this process the AMX tile state (`arch_prctl`), asked only where the
    /// row could be AMX.
    pub amx_granted: bool,
}

impl CpuFeatures {
    /// This CPU's features; asks Linux for the AMX tile state where CPUID reports AMX and the
    /// AMX row is not ruled out by `limit`.
    fn read(limit: Option<KernelRow>) -> Self {
        let mut features = Self { model: cpu_model(), ..Self::default() };
        #[cfg(target_arch = "x86_64")]
        {
            features.avx2_fma = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
            features.avx512 = is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512bw")
                && is_x86_feature_detected!("avx512vl");
            features.avx512_bf16 = is_x86_feature_detected!("avx512bf16");
            let leaf7 = std::arch::x86_64::__cpuid_count(7, 0);
            features.amx = (leaf7.edx >> 22) & 1 == 1 && (leaf7.edx >> 24) & 1 == 1;
        }
        let may_use_amx = limit.is_none_or(|l| l >= KernelRow::Amx);
        features.amx_granted = features.amx && may_use_amx && request_amx_tile_state();
        features
    }
}

/// Asks Linux for the AMX tile data state (`ARCH_REQ_XCOMP_PERM`); false elsewhere.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn request_amx_tile_state() -> bool {
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with this request only changes the process's xsave permissions.
    unsafe { libc::syscall(libc::SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) == 0 }
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn request_amx_tile_state() -> bool {
    false
}

/// The first `model name` of `/proc/cpuinfo`.
fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, name)| name.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// The row this process runs and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KernelTable {
    /// What the CPU offers.
    pub features: CpuFeatures,
    /// The row every hot loop runs.
    pub row: KernelRow,
    /// The highest row [`SIMD_ENV`] allows, where it is set to a row.
    pub limit: Option<KernelRow>,
    /// [`SIMD_ENV`]'s value where it names no row (then ignored).
    pub unknown_limit: Option<String>,
}

impl KernelTable {
    /// The table for `features` under `env` ([`SIMD_ENV`]'s value, if set).
    pub fn choose(features: CpuFeatures, env: Option<&str>) -> Self {
        let limit = env.and_then(KernelRow::parse);
        let unknown_limit = env.filter(|_| limit.is_none()).map(str::to_string);
        let best = KernelRow::ALL.into_iter().rev().find(|r| r.supported(&features));
        let best = best.unwrap_or(KernelRow::Portable);
        let row = limit.map_or(best, |l| l.min(best));
        Self { features, row, limit, unknown_limit }
    }

    /// One line: the CPU, the row and why that row.
    pub fn describe(&self) -> String {
        let f = &self.features;
        let has = |on: bool, name: &str| if on { name.to_string() } else { format!("no {name}") };
        let mut why = vec![
            has(f.avx2_fma, "avx2+fma"),
            has(f.avx512, "avx512"),
            has(f.avx512_bf16, "avx512-bf16"),
        ];
        why.push(match (f.amx, f.amx_granted) {
            (false, _) => "no amx".into(),
            (true, true) => "amx".into(),
            (true, false) => "amx not granted by the kernel (or ruled out)".into(),
        });
        if let Some(limit) = self.limit {
            why.push(format!("{SIMD_ENV}={}", limit.name()));
        }
        if let Some(value) = &self.unknown_limit {
            why.push(format!(
                "{SIMD_ENV}={value:?} ignored: use portable, avx2 (narrow), avx512 or amx"
            ));
        }
        format!("{}: kernels {} ({})", f.model, self.row.name(), why.join(", "))
    }
}

/// This process's kernel table, chosen on first use.
pub fn kernel_table() -> &'static KernelTable {
    static TABLE: OnceLock<KernelTable> = OnceLock::new();
    TABLE.get_or_init(|| {
        let env = std::env::var(SIMD_ENV).ok();
        let limit = env.as_deref().and_then(KernelRow::parse);
        KernelTable::choose(CpuFeatures::read(limit), env.as_deref())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cpu(avx2: bool, avx512: bool, bf16: bool, amx: bool) -> CpuFeatures {
        CpuFeatures {
            model: "test CPU".into(),
            avx2_fma: avx2,
            avx512,
            avx512_bf16: bf16,
            amx,
            amx_granted: amx,
        }
    }

    #[test]
    fn each_cpu_class_gets_its_row_and_the_variable_only_narrows_it() {
        let classes = [
            (cpu(false, false, false, false), KernelRow::Portable),
            (cpu(true, false, false, false), KernelRow::Avx2),
            (cpu(true, true, true, false), KernelRow::Avx512),
            (cpu(true, true, true, true), KernelRow::Amx),
        ];
        for (features, best) in classes {
            assert_eq!(KernelTable::choose(features.clone(), None).row, best);
            for limit in KernelRow::ALL {
                let table = KernelTable::choose(features.clone(), Some(limit.name()));
                assert_eq!(table.row, limit.min(best), "{limit:?} on {features:?}");
                assert!(table.row.supported(&features));
            }
        }
        let narrow = KernelTable::choose(cpu(true, true, true, true), Some("NARROW"));
        assert_eq!(narrow.row, KernelRow::Avx2);
        assert!(narrow.describe().contains("kernels avx2"), "{}", narrow.describe());
    }

    #[test]
    fn an_unknown_value_is_ignored_and_said() {
        let table = KernelTable::choose(cpu(true, true, false, false), Some("avx1024"));
        assert_eq!(table.row, KernelRow::Avx512);
        assert_eq!(table.unknown_limit.as_deref(), Some("avx1024"));
        assert!(table.describe().contains("\"avx1024\" ignored"), "{}", table.describe());
    }

    #[test]
    fn amx_needs_the_kernel_s_grant() {
        let refused = CpuFeatures { amx_granted: false, ..cpu(true, true, true, true) };
        let table = KernelTable::choose(refused, None);
        assert_eq!(table.row, KernelRow::Avx512);
        assert!(table.describe().contains("amx not granted"), "{}", table.describe());
    }

    #[test]
    fn this_process_s_table_is_one_its_cpu_runs() {
        let table = kernel_table();
        assert!(table.row.supported(&table.features), "{}", table.describe());
        assert!(!table.features.model.is_empty());
    }
}
