//! `TRIGRASP_REQUIRE`: the hardware paths a test run must check.
//!
//! Some tests can only run where the machine has a piece of hardware: the bf16 kernels need
//! AMX, the f16 GPU path an adapter with `SHADER_F16`. On a machine without it such a test
//! checks what that machine gets instead (the typed refusal) and says on stderr that the path
//! was not run. With the path named in `TRIGRASP_REQUIRE` (a comma or space separated list of
//! `amx`, `avx512bf16`, `f16`) the same test fails instead, so a run that should have checked a
//! path cannot pass without checking it. `scripts/test` sets the variable to what the machine
//! has (`scripts/hardware-paths`).

use std::fmt;

/// The environment variable naming the required paths.
pub const REQUIRE_ENV: &str = "TRIGRASP_REQUIRE";

/// A hardware path that some tests can only run where the machine has it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HardwarePath {
    /// The native backend's bf16 kernels on AMX tiles.
    Amx,
    /// bf16 arithmetic on AVX512-BF16 (CPUs with it but no AMX).
    Avx512Bf16,
    /// The wgpu backends' f16 storage (`SHADER_F16`).
    F16,
}

impl HardwarePath {
    /// Every path, in the order the summaries list them.
    pub const ALL: [HardwarePath; 3] =
        [HardwarePath::Amx, HardwarePath::Avx512Bf16, HardwarePath::F16];

    /// The name `TRIGRASP_REQUIRE` uses.
    pub fn name(self) -> &'static str {
        match self {
            HardwarePath::Amx => "amx",
            HardwarePath::Avx512Bf16 => "avx512bf16",
            HardwarePath::F16 => "f16",
        }
    }

    /// Whether `TRIGRASP_REQUIRE` names this path. An unknown name there is a mistake in the
    /// test setup, and fails loudly rather than checking less than asked.
    pub fn required(self) -> bool {
        match std::env::var(REQUIRE_ENV) {
            Ok(list) => match parse_required(&list) {
                Ok(paths) => paths.contains(&self),
                Err(unknown) => panic!(
                    "{REQUIRE_ENV}={list:?}: unknown path {unknown:?} (known: amx, avx512bf16, f16)"
                ),
            },
            Err(_) => false,
        }
    }

    /// Called by a test where this path cannot run on this machine: fails the test when the
    /// path is required, else says plainly on stderr that `what` was not run and why.
    pub fn not_run(self, what: &str, why: impl fmt::Display) {
        if self.required() {
            panic!("{REQUIRE_ENV} names {self}, but {what} could not run here: {why}");
        }
        eprintln!("NOT RUN: {what}: {why} (set {REQUIRE_ENV}={self} to make this a failure)");
    }
}

impl fmt::Display for HardwarePath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The paths of a `TRIGRASP_REQUIRE` value, or the first name that is not one.
pub fn parse_required(list: &str) -> Result<Vec<HardwarePath>, String> {
    list.split(|c: char| c == ',' || c.is_whitespace())
        .filter(|s| !s.is_empty())
        .map(|name| {
            HardwarePath::ALL.into_iter().find(|p| p.name() == name).ok_or_else(|| name.to_string())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_parse_with_commas_or_spaces_and_unknown_names_are_refused() {
        assert_eq!(parse_required(""), Ok(vec![]));
        assert_eq!(parse_required("amx, f16"), Ok(vec![HardwarePath::Amx, HardwarePath::F16]));
        assert_eq!(parse_required("avx512bf16"), Ok(vec![HardwarePath::Avx512Bf16]));
        assert_eq!(parse_required("amx,gpu"), Err("gpu".to_string()));
        for path in HardwarePath::ALL {
            assert_eq!(parse_required(path.name()), Ok(vec![path]));
        }
    }
}
