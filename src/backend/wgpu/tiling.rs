//! Tile sizes of the implicit-GEMM convolution (`shaders/conv_gemm.wgsl`), chosen per layer
//! shape from the adapter's limits: a workgroup computes a `tm x tn` tile of the output (output
//! pixels x output channels), each invocation a `4 x 4` register block of it, and the reduction
//! (`K = in_channels x kernel_h x kernel_w`) advances `tk` at a time through two tiles in
//! workgroup memory (`tk x tm` gathered inputs, `tk x tn` weights).

/// Output pixels and output channels each invocation computes (its register block).
pub const REGISTER_BLOCK: u32 = 4;

/// What [`GemmTiling::choose`] reads of an adapter: the compute limits that bound a workgroup.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TilingLimits {
    /// `max_compute_workgroup_size_x` (the GEMM's workgroups are 1-D).
    pub max_workgroup_size_x: u32,
    /// `max_compute_invocations_per_workgroup`.
    pub max_invocations: u32,
    /// `max_compute_workgroup_storage_size`, in bytes.
    pub max_workgroup_storage: u32,
}

impl TilingLimits {
    /// The limits of a device opened with `limits`.
    pub fn of(limits: &wgpu::Limits) -> Self {
        Self {
            max_workgroup_size_x: limits.max_compute_workgroup_size_x,
            max_invocations: limits.max_compute_invocations_per_workgroup,
            max_workgroup_storage: limits.max_compute_workgroup_storage_size,
        }
    }
}

/// One tiling of the implicit GEMM: the values of the shader's pipeline-overridable constants.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct GemmTiling {
    /// Output pixels per workgroup tile (a multiple of [`REGISTER_BLOCK`]).
    pub tm: u32,
    /// Output channels per workgroup tile (a multiple of [`REGISTER_BLOCK`]).
    pub tn: u32,
    /// Reduction step staged in workgroup memory (a multiple of 4).
    pub tk: u32,
}

/// Tile heights tried, largest first: more pixels per workgroup reuse each staged weight more.
const TM: [u32; 4] = [64, 32, 16, 4];
/// Tile widths tried, largest first (capped at the layer's channels rounded up).
const TN: [u32; 5] = [64, 32, 16, 8, 4];
/// Reduction steps tried, largest first (capped at the layer's K rounded up): fewer barriers.
const TK: [u32; 4] = [32, 16, 8, 4];

impl GemmTiling {
    /// Invocations of one workgroup: one per register block of the tile.
    pub fn invocations(self) -> u32 {
        (self.tm / REGISTER_BLOCK) * (self.tn / REGISTER_BLOCK)
    }

    /// Bytes of workgroup memory the two staged tiles take with values of `value_bytes`.
    pub fn workgroup_bytes(self, value_bytes: u32) -> u32 {
        (self.tm + self.tn) * self.tk * value_bytes
    }

    /// Whether the tiling fits `limits` with values of `value_bytes`.
    pub fn fits(self, limits: TilingLimits, value_bytes: u32) -> bool {
        let inv = self.invocations();
        inv <= limits.max_workgroup_size_x
            && inv <= limits.max_invocations
            && self.workgroup_bytes(value_bytes) <= limits.max_workgroup_storage
    }

    /// The tiling of a layer with `n` output channels and a reduction of `k`, on an adapter with
    /// `limits`, its values stored in `value_bytes` bytes: the widest tile that covers the
    /// channels (no wider than 64), the tallest pixel tile and then the longest reduction step
    /// that fit, so that a narrow layer (a head's 2 or 1 outputs) wastes no lanes and a small
    /// adapter gets smaller tiles. `None` where not even a 4 x 4 x 4 tile fits.
    pub fn choose(n: usize, k: usize, limits: TilingLimits, value_bytes: u32) -> Option<Self> {
        let n_cap = (n.max(1) as u64).next_power_of_two().max(4);
        let k_cap = (k.max(1) as u64).next_power_of_two().max(4);
        let tns = TN.iter().copied().filter(|&tn| u64::from(tn) <= n_cap);
        for tn in tns {
            for tm in TM {
                for tk in TK.iter().copied().filter(|&tk| u64::from(tk) <= k_cap) {
                    let t = Self { tm, tn, tk };
                    if t.fits(limits, value_bytes) {
                        return Some(t);
                    }
                }
            }
        }
        None
    }

    /// The values of the shader's overridable constants (`TM`, `TN`, `TK`, and `WG`, the
    /// workgroup size).
    pub fn constants(self) -> [(&'static str, f64); 4] {
        [
            ("TM", f64::from(self.tm)),
            ("TN", f64::from(self.tn)),
            ("TK", f64::from(self.tk)),
            ("WG", f64::from(self.invocations())),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// WebGPU's defaults (`wgpu::Limits::downlevel_defaults` has the same compute limits but
    /// 16,352 bytes of workgroup storage).
    const DEFAULTS: TilingLimits = TilingLimits {
        max_workgroup_size_x: 256,
        max_invocations: 256,
        max_workgroup_storage: 16384,
    };
    /// Mesa lavapipe (llvmpipe, Mesa 22.3.6), as `trigrasp devices` reports it.
    const LAVAPIPE: TilingLimits = TilingLimits {
        max_workgroup_size_x: 1024,
        max_invocations: 1024,
        max_workgroup_storage: 32768,
    };
    /// A large discrete GPU.
    const LARGE: TilingLimits = TilingLimits {
        max_workgroup_size_x: 1024,
        max_invocations: 1024,
        max_workgroup_storage: 49152,
    };
    /// A small adapter: 64 invocations, 2 KiB of workgroup memory.
    const SMALL: TilingLimits =
        TilingLimits { max_workgroup_size_x: 64, max_invocations: 64, max_workgroup_storage: 2048 };

    #[test]
    fn wide_layers_get_the_largest_tile_that_fits() {
        let t = GemmTiling::choose(256, 320, DEFAULTS, 4).unwrap();
        assert_eq!(t, GemmTiling { tm: 64, tn: 64, tk: 32 });
        assert_eq!(t.workgroup_bytes(4), 16384);
        assert_eq!(t.invocations(), 256);
        for limits in [LAVAPIPE, LARGE] {
            assert_eq!(GemmTiling::choose(256, 2736, limits, 4), Some(t));
        }
        // With one byte of storage less the reduction step halves.
        let tight = TilingLimits { max_workgroup_storage: 16352, ..DEFAULTS };
        assert_eq!(GemmTiling::choose(256, 320, tight, 4).unwrap().tk, 16);
        // f16 halves the bytes, so the tight adapter keeps the long step.
        assert_eq!(GemmTiling::choose(256, 320, tight, 2).unwrap().tk, 32);
    }

    #[test]
    fn a_small_adapter_gets_smaller_tiles_within_its_limits() {
        for bytes in [4, 2] {
            let t = GemmTiling::choose(256, 320, SMALL, bytes).unwrap();
            assert!(t.fits(SMALL, bytes), "{t:?}");
            assert!(t.invocations() <= 64);
            assert!(t.workgroup_bytes(bytes) <= 2048);
        }
        assert_eq!(
            GemmTiling::choose(256, 320, SMALL, 4),
            Some(GemmTiling { tm: 16, tn: 64, tk: 4 })
        );
        // With 64 bytes of workgroup memory not even a 4 x 4 x 4 tile (128 bytes) fits.
        let tiny = TilingLimits { max_workgroup_storage: 64, ..SMALL };
        assert_eq!(GemmTiling::choose(256, 320, tiny, 4), None);
    }

    #[test]
    fn narrow_and_short_layers_get_narrow_and_short_tiles() {
        // A head's 2-class output over 64 channels x 1 tap.
        assert_eq!(
            GemmTiling::choose(2, 64, LAVAPIPE, 4),
            Some(GemmTiling { tm: 64, tn: 4, tk: 32 })
        );
        // The stem: 3 x 3 x 3 = 27 taps, 32 outputs.
        assert_eq!(
            GemmTiling::choose(32, 27, LAVAPIPE, 4),
            Some(GemmTiling { tm: 64, tn: 32, tk: 32 })
        );
        // 24 outputs round up to 32; K = 5 rounds up to 8.
        assert_eq!(
            GemmTiling::choose(24, 5, DEFAULTS, 4),
            Some(GemmTiling { tm: 64, tn: 32, tk: 8 })
        );
    }

    #[test]
    fn constants_name_every_override_of_the_shader() {
        let t = GemmTiling { tm: 32, tn: 16, tk: 8 };
        let c = t.constants();
        assert_eq!(c, [("TM", 32.0), ("TN", 16.0), ("TK", 8.0), ("WG", 32.0)]);
        let source = include_str!("../../../shaders/conv_gemm.wgsl");
        for (name, _) in c {
            assert!(source.contains(&format!("override {name}: u32")), "{name}");
        }
    }
}
