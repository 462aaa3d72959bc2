//! The shader loader and the compiled compute pipelines: each family's module is built per
//! storage precision (a generated header, then `shaders/prelude.wgsl`, then the family's file)
//! and each pipeline compiled on first use.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::GpuPrecision;

/// One WGSL file under `shaders/`: a family of related kernels, written against the storage
/// aliases `elem` / `elem4` that the loader's header defines per [`GpuPrecision`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ShaderFamily {
    /// `shaders/conv2d.wgsl`: direct and depthwise convolution with fused epilogues.
    Conv2d,
    /// `shaders/conv_gemm.wgsl`: convolution as an implicit GEMM with workgroup-memory tiles,
    /// its tile sizes pipeline-overridable constants (`super::tiling`).
    ConvGemm,
    /// `shaders/resize.wgsl`: bilinear resizing.
    Resize,
    /// `shaders/pool.wgsl`: global average pooling, its broadcast back, max pooling.
    Pool,
    /// `shaders/pointwise.wgsl`: softmax over channels, sigmoid, elementwise add.
    Pointwise,
    /// `shaders/concat.wgsl`: copying a tensor into channels of another.
    Concat,
    /// `shaders/peaks.wgsl`: peak search (probability, smoothing, local maxima, selection).
    Peaks,
    /// `shaders/peak_heads.wgsl`: the angle and width heads at the peaks found.
    PeakHeads,
}

/// What every family shares (`flat_id`, the workgroup size), after the header.
const PRELUDE: &str = include_str!("../../../shaders/prelude.wgsl");

impl ShaderFamily {
    /// The family's own file, without header or prelude.
    pub fn own_source(self) -> &'static str {
        match self {
            Self::Conv2d => include_str!("../../../shaders/conv2d.wgsl"),
            Self::ConvGemm => include_str!("../../../shaders/conv_gemm.wgsl"),
            Self::Resize => include_str!("../../../shaders/resize.wgsl"),
            Self::Pool => include_str!("../../../shaders/pool.wgsl"),
            Self::Pointwise => include_str!("../../../shaders/pointwise.wgsl"),
            Self::Concat => include_str!("../../../shaders/concat.wgsl"),
            Self::Peaks => include_str!("../../../shaders/peaks.wgsl"),
            Self::PeakHeads => include_str!("../../../shaders/peak_heads.wgsl"),
        }
    }

    /// The WGSL module of the family in `precision`: [`header`], `shaders/prelude.wgsl`, then
    /// the family's own file.
    pub fn source(self, precision: GpuPrecision) -> String {
        [header(precision), PRELUDE, self.own_source()].concat()
    }

    /// Every family, for warming up and for tests.
    pub const ALL: [ShaderFamily; 8] = [
        Self::Conv2d,
        Self::ConvGemm,
        Self::Resize,
        Self::Pool,
        Self::Pointwise,
        Self::Concat,
        Self::Peaks,
        Self::PeakHeads,
    ];
}

/// The first lines of every module: the storage aliases of `precision` (and, for f16, the
/// `enable f16;` directive that must precede every declaration). Kernels load `elem` values
/// through `f32(...)`, accumulate in f32 and store through `elem(...)`.
pub fn header(precision: GpuPrecision) -> &'static str {
    match precision {
        GpuPrecision::F32 => "// Storage precision f32 (header made by the shader loader).\nalias elem = f32;\nalias elem4 = vec4<f32>;\n\n",
        GpuPrecision::F16 => "// Storage precision f16 (header made by the shader loader).\nenable f16;\nalias elem = f16;\nalias elem4 = vec4<f16>;\n\n",
    }
}

/// Values of a pipeline's overridable constants (`override NAME: u32` in WGSL), by name.
pub type PipelineConstants = [(&'static str, f64)];

/// A compiled pipeline's key: the family, its precision, the entry point and the values of its
/// overridable constants (as bits, in the order given), so that one shader serves every tiling.
type PipelineKey = (ShaderFamily, GpuPrecision, &'static str, Vec<(&'static str, u64)>);

/// Caches shader modules (one per family and precision) and compute pipelines (each entry point
/// of a module compiles once per set of constant values).
#[derive(Default)]
pub struct PipelineCache {
    modules: Mutex<HashMap<(ShaderFamily, GpuPrecision), wgpu::ShaderModule>>,
    pipelines: Mutex<HashMap<PipelineKey, Arc<wgpu::ComputePipeline>>>,
}

impl PipelineCache {
    /// The pipeline for `entry_point` in `family` at `precision` with the overridable
    /// `constants` (empty: the shader's defaults), compiling it on first use. Bind group
    /// layouts are derived from the shader (`layout: None`).
    pub fn get(
        &self,
        device: &wgpu::Device,
        family: ShaderFamily,
        precision: GpuPrecision,
        entry_point: &'static str,
        constants: &PipelineConstants,
    ) -> Arc<wgpu::ComputePipeline> {
        let bits = constants.iter().map(|&(name, v)| (name, v.to_bits())).collect();
        let key = (family, precision, entry_point, bits);
        if let Some(p) = self.pipelines.lock().expect("pipeline cache poisoned").get(&key) {
            return p.clone();
        }
        let module = {
            let mut modules = self.modules.lock().expect("pipeline cache poisoned");
            modules
                .entry((family, precision))
                .or_insert_with(|| {
                    device.create_shader_module(wgpu::ShaderModuleDescriptor {
                        label: Some(entry_point),
                        source: wgpu::ShaderSource::Wgsl(family.source(precision).into()),
                    })
                })
                .clone()
        };
        let pipeline = Arc::new(device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry_point),
            layout: None,
            module: &module,
            entry_point: Some(entry_point),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants,
                ..Default::default()
            },
            cache: None,
        }));
        self.pipelines.lock().expect("pipeline cache poisoned").insert(key, pipeline.clone());
        pipeline
    }

    /// Number of pipelines compiled so far.
    pub fn len(&self) -> usize {
        self.pipelines.lock().expect("pipeline cache poisoned").len()
    }

    /// True before any pipeline was compiled.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::wgpu::WORKGROUP_SIZE;

    /// Whether `source` has a line (not a comment) starting with `start`.
    fn declares(source: &str, start: &str) -> bool {
        source.lines().any(|l| l.trim_start().starts_with(start))
    }

    #[test]
    fn every_family_has_the_header_then_the_prelude_and_its_workgroup_size() {
        assert!(PRELUDE.contains(&format!("const WORKGROUP_SIZE: u32 = {WORKGROUP_SIZE}u;")));
        assert!(!declares(PRELUDE, "alias"), "the storage aliases come from the header only");
        for family in ShaderFamily::ALL {
            for precision in GpuPrecision::ALL {
                let source = family.source(precision);
                let prefix = [header(precision), PRELUDE].concat();
                assert!(source.starts_with(&prefix), "{family:?} {precision}: header, prelude");
                assert_eq!(source.matches("alias elem =").count(), 1, "{family:?} {precision}");
            }
            let own = family.own_source();
            assert!(!own.contains("fn flat_id"), "{family:?} keeps no copy of flat_id");
            assert!(!declares(own, "alias"), "{family:?} keeps no storage alias of its own");
            assert!(!declares(own, "enable"), "{family:?}: directives come from the header");
            let sizes: Vec<&str> =
                own.match_indices("@workgroup_size(").map(|(i, m)| &own[i + m.len()..]).collect();
            assert!(!sizes.is_empty(), "{family:?} has kernels");
            for rest in sizes {
                let size = &rest[..rest.find(')').unwrap()];
                // The GEMM's workgroup is its tile's (the overridable WG, set with the tiling).
                let tiled = family == ShaderFamily::ConvGemm && size == "WG";
                assert!(
                    tiled || size == WORKGROUP_SIZE.to_string() || size == "WORKGROUP_SIZE",
                    "{family:?}: @workgroup_size({size}) is not {WORKGROUP_SIZE}"
                );
            }
        }
        assert!(header(GpuPrecision::F16).contains("enable f16;"));
        assert!(header(GpuPrecision::F16).contains("alias elem4 = vec4<f16>;"));
        assert!(!header(GpuPrecision::F32).contains("enable"));
    }

    /// Storage arrays of activations and weights are declared through the aliases, so that
    /// the f16 header reaches them: a family binds `array<f32>`, `array<u32>` or the like only
    /// for 4-byte words of its own (lookup tables, scratch, results), each marked `// words`.
    #[test]
    fn every_storage_array_uses_the_aliases() {
        for family in ShaderFamily::ALL {
            let own = family.own_source();
            for line in own.lines().filter(|l| l.contains("var<storage")) {
                assert!(
                    line.contains("array<elem>")
                        || line.contains("array<elem4>")
                        || line.contains("// words"),
                    "{family:?}: {line}"
                );
            }
        }
    }

    /// Every family in both precisions passes naga's validation (what wgpu runs before it
    /// compiles a module), with f16 allowed as `SHADER_F16` allows it.
    #[test]
    fn every_family_validates_in_both_precisions() {
        for family in ShaderFamily::ALL {
            for precision in GpuPrecision::ALL {
                let source = family.source(precision);
                let module = wgpu::naga::front::wgsl::parse_str(&source).unwrap_or_else(|e| {
                    panic!("{family:?} {precision}: {}", e.emit_to_string(&source))
                });
                wgpu::naga::valid::Validator::new(
                    wgpu::naga::valid::ValidationFlags::all(),
                    wgpu::naga::valid::Capabilities::SHADER_FLOAT16,
                )
                .validate(&module)
                .unwrap_or_else(|e| panic!("{family:?} {precision}: {e:?}"));
            }
        }
    }
}
