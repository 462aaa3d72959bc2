//! Compiled compute pipelines, one per shader entry point, compiled on first use.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// One WGSL file under `shaders/`: a family of related kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ShaderFamily {
    /// `shaders/conv2d.wgsl`: direct and depthwise convolution with fused epilogues.
    Conv2d,
    /// `shaders/resize.wgsl`: bilinear resizing.
    Resize,
    /// `shaders/pool.wgsl`: global average pooling, its broadcast back, max pooling.
    Pool,
    /// `shaders/pointwise.wgsl`: softmax over channels, sigmoid, elementwise add.
    Pointwise,
    /// `shaders/concat.wgsl`: copying a tensor into channels of another.
    Concat,
}

impl ShaderFamily {
    /// The WGSL source of the family: `shaders/prelude.wgsl` (what every kernel shares), then
    /// the family's own file.
    pub fn source(self) -> &'static str {
        match self {
            Self::Conv2d => concat!(
                include_str!("../../../shaders/prelude.wgsl"),
                include_str!("../../../shaders/conv2d.wgsl")
            ),
            Self::Resize => concat!(
                include_str!("../../../shaders/prelude.wgsl"),
                include_str!("../../../shaders/resize.wgsl")
            ),
            Self::Pool => concat!(
                include_str!("../../../shaders/prelude.wgsl"),
                include_str!("../../../shaders/pool.wgsl")
            ),
            Self::Pointwise => concat!(
                include_str!("../../../shaders/prelude.wgsl"),
                include_str!("../../../shaders/pointwise.wgsl")
            ),
            Self::Concat => concat!(
                include_str!("../../../shaders/prelude.wgsl"),
                include_str!("../../../shaders/concat.wgsl")
            ),
        }
    }

    /// Every family, for warming up and for tests.
    pub const ALL: [ShaderFamily; 5] =
        [Self::Conv2d, Self::Resize, Self::Pool, Self::Pointwise, Self::Concat];
}

/// Caches shader modules and compute pipelines (each shader variant compiles once).
#[derive(Default)]
pub struct PipelineCache {
    modules: Mutex<HashMap<ShaderFamily, wgpu::ShaderModule>>,
    pipelines: Mutex<HashMap<(ShaderFamily, &'static str), Arc<wgpu::ComputePipeline>>>,
}

impl PipelineCache {
    /// The pipeline for `entry_point` in `family`, compiling it on first use. Bind group
    /// layouts are derived from the shader (`layout: None`).
    pub fn get(
        &self,
        device: &wgpu::Device,
        family: ShaderFamily,
        entry_point: &'static str,
    ) -> Arc<wgpu::ComputePipeline> {
        let key = (family, entry_point);
        if let Some(p) = self.pipelines.lock().expect("pipeline cache poisoned").get(&key) {
            return p.clone();
        }
        let module = {
            let mut modules = self.modules.lock().expect("pipeline cache poisoned");
            modules
                .entry(family)
                .or_insert_with(|| {
                    device.create_shader_module(wgpu::ShaderModuleDescriptor {
                        label: Some(entry_point),
                        source: wgpu::ShaderSource::Wgsl(family.source().into()),
                    })
                })
                .clone()
        };
        let pipeline = Arc::new(device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry_point),
            layout: None,
            module: &module,
            entry_point: Some(entry_point),
            compilation_options: Default::default(),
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

    #[test]
    fn every_family_has_the_prelude_and_its_workgroup_size() {
        let prelude = include_str!("../../../shaders/prelude.wgsl");
        assert!(prelude.contains(&format!("const WORKGROUP_SIZE: u32 = {WORKGROUP_SIZE}u;")));
        for family in ShaderFamily::ALL {
            let source = family.source();
            assert!(source.starts_with(prelude), "{family:?} starts with the prelude");
            let own = &source[prelude.len()..];
            assert!(!own.contains("fn flat_id"), "{family:?} keeps no copy of flat_id");
            let sizes: Vec<&str> =
                own.match_indices("@workgroup_size(").map(|(i, m)| &own[i + m.len()..]).collect();
            assert!(!sizes.is_empty(), "{family:?} has kernels");
            for rest in sizes {
                let size = &rest[..rest.find(')').unwrap()];
                assert!(
                    size == WORKGROUP_SIZE.to_string() || size == "WORKGROUP_SIZE",
                    "{family:?}: @workgroup_size({size}) is not {WORKGROUP_SIZE}"
                );
            }
        }
    }
}
