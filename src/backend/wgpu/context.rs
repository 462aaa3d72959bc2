//! Creating the wgpu device: adapter choice (hardware first, software fallback), real limits.

use std::fmt;
use std::str::FromStr;

use super::error::GpuError;
use super::pipeline::PipelineCache;
use super::GpuPrecision;

/// Which kind of adapter to use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AdapterPreference {
    /// A hardware GPU when there is one, else the software adapter.
    #[default]
    Auto,
    /// A hardware GPU (discrete, integrated or virtual) or an error.
    Hardware,
    /// The software adapter (Mesa lavapipe on Vulkan, device type `Cpu`) or an error.
    Software,
}

impl FromStr for AdapterPreference {
    type Err = GpuError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "hardware" | "gpu" => Ok(Self::Hardware),
            "software" | "cpu" | "lavapipe" | "llvmpipe" => Ok(Self::Software),
            other => Err(GpuError::UnknownPreference(other.to_string())),
        }
    }
}

/// How to create a [`GpuContext`].
#[derive(Clone, Copy, Debug, Default)]
pub struct GpuOptions {
    /// Kind of adapter.
    pub adapter: AdapterPreference,
    /// Graphics APIs to look at; `None` means all that wgpu was built with.
    pub apis: Option<wgpu::Backends>,
    /// The most timestamp support to ask the device for: by default all the adapter offers;
    /// less only to exercise the profiling fallbacks on an adapter that offers more.
    pub timestamps: TimestampSupport,
}

/// How finely the device can time GPU work with timestamp queries (ordered: less to more).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub enum TimestampSupport {
    /// No timestamp queries: GPU work cannot be timed on the device.
    None,
    /// `Features::TIMESTAMP_QUERY`: timestamps at the beginning and end of a pass, so a
    /// profiled plan records a pass per node.
    PerPass,
    /// `Features::TIMESTAMP_QUERY_INSIDE_PASSES` too: timestamps between the dispatches of one
    /// pass.
    #[default]
    InsidePasses,
}

impl TimestampSupport {
    /// What an adapter (or device) with `features` offers.
    pub fn of(features: wgpu::Features) -> Self {
        if features.contains(
            wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::TIMESTAMP_QUERY_INSIDE_PASSES,
        ) {
            Self::InsidePasses
        } else if features.contains(wgpu::Features::TIMESTAMP_QUERY) {
            Self::PerPass
        } else {
            Self::None
        }
    }

    /// The device features this support needs.
    pub fn features(self) -> wgpu::Features {
        match self {
            Self::None => wgpu::Features::empty(),
            Self::PerPass => wgpu::Features::TIMESTAMP_QUERY,
            Self::InsidePasses => {
                wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::TIMESTAMP_QUERY_INSIDE_PASSES
            }
        }
    }
}

impl fmt::Display for TimestampSupport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::None => "none",
            Self::PerPass => "per pass (TIMESTAMP_QUERY)",
            Self::InsidePasses => "inside passes (TIMESTAMP_QUERY_INSIDE_PASSES)",
        })
    }
}

/// What a client needs to know about the adapter in use.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterSummary {
    /// Adapter name, e.g. `llvmpipe (LLVM 15.0.6, 256 bits)`.
    pub name: String,
    /// Graphics API (`Vulkan`, `Gl`, `Metal`, ...).
    pub api: String,
    /// `DiscreteGpu`, `IntegratedGpu`, `VirtualGpu`, `Cpu` or `Other`.
    pub device_type: String,
    /// Driver name and version, where the adapter reports them.
    pub driver: String,
    /// True for a software adapter (device type `Cpu`).
    pub is_software: bool,
}

impl fmt::Display for AdapterSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({}, {}", self.name, self.api, self.device_type)?;
        if !self.driver.is_empty() {
            write!(f, ", {}", self.driver)?;
        }
        write!(f, ")")
    }
}

impl AdapterSummary {
    fn from_info(info: &wgpu::AdapterInfo) -> Self {
        let driver = [info.driver.as_str(), info.driver_info.as_str()]
            .iter()
            .filter(|s| !s.is_empty())
            .cloned()
            .collect::<Vec<_>>()
            .join(" ");
        Self {
            name: info.name.clone(),
            api: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver,
            is_software: info.device_type == wgpu::DeviceType::Cpu,
        }
    }
}

/// The device, its queue, and the compiled pipelines: create one per process and share it.
pub struct GpuContext {
    /// The wgpu device.
    pub device: wgpu::Device,
    /// The device's queue.
    pub queue: wgpu::Queue,
    /// Limits the device was opened with (the adapter's own).
    pub limits: wgpu::Limits,
    /// What the adapter offers (not all of it is asked for: see [`GpuContext::features`]).
    pub adapter_features: wgpu::Features,
    /// What the device was opened with: `SHADER_F16` where the adapter offers it.
    pub features: wgpu::Features,
    /// Adapter description.
    pub adapter: AdapterSummary,
    /// Compiled compute pipelines, one per shader entry point.
    pub pipelines: PipelineCache,
    /// The timestamp queries the device was opened with (what the adapter offers, at most
    /// [`GpuOptions::timestamps`]).
    pub timestamps: TimestampSupport,
    /// Nanoseconds per timestamp tick (`Queue::get_timestamp_period`).
    pub timestamp_period_ns: f32,
    _instance: wgpu::Instance,
}

/// Ranks adapters for a preference: higher is better, `None` means unusable.
fn rank(
    device_type: wgpu::DeviceType,
    api: wgpu::Backend,
    preference: AdapterPreference,
) -> Option<u32> {
    use wgpu::DeviceType as T;
    let hardware = match device_type {
        T::DiscreteGpu => Some(40),
        T::IntegratedGpu => Some(30),
        T::VirtualGpu => Some(20),
        T::Cpu | T::Other => None,
    };
    // Vulkan gives the software adapter its full compute limits; GL is a last resort.
    let api_bonus = match api {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 2,
        _ => 0,
    };
    let software = (device_type == T::Cpu).then_some(10);
    let base = match preference {
        AdapterPreference::Hardware => hardware,
        AdapterPreference::Software => software,
        AdapterPreference::Auto => hardware.or(software),
    }?;
    Some(base + api_bonus)
}

impl GpuContext {
    /// Creates the context: picks the best adapter for `options` and opens it with the
    /// adapter's real limits.
    pub fn new(options: GpuOptions) -> Result<Self, GpuError> {
        pollster::block_on(Self::new_async(options))
    }

    async fn new_async(options: GpuOptions) -> Result<Self, GpuError> {
        let mut descriptor = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        descriptor.backends = options.apis.unwrap_or(wgpu::Backends::all());
        // Validation layers are for debugging wgpu, not for running models.
        descriptor.flags = wgpu::InstanceFlags::empty().with_env();
        let instance = wgpu::Instance::new(descriptor);
        let adapters =
            instance.enumerate_adapters(options.apis.unwrap_or(wgpu::Backends::all())).await;
        let seen = adapters
            .iter()
            .map(|a| AdapterSummary::from_info(&a.get_info()).to_string())
            .collect::<Vec<_>>()
            .join("; ");
        let adapter = adapters
            .into_iter()
            .filter_map(|a| {
                let info = a.get_info();
                rank(info.device_type, info.backend, options.adapter).map(|r| (r, a))
            })
            .max_by_key(|(r, _)| *r)
            .map(|(_, a)| a)
            .ok_or_else(|| GpuError::NoAdapter {
                wanted: match options.adapter {
                    AdapterPreference::Auto => "GPU or software",
                    AdapterPreference::Hardware => "hardware GPU",
                    AdapterPreference::Software => "software (lavapipe)",
                },
                seen: if seen.is_empty() { "none".into() } else { seen },
            })?;
        let summary = AdapterSummary::from_info(&adapter.get_info());
        let limits = adapter.limits();
        let timestamps = TimestampSupport::of(adapter.features()).min(options.timestamps);
        // f16 storage is asked for only where the adapter has it, timestamp queries as far as
        // the adapter and the options allow; nothing else optional is used.
        let features =
            (adapter.features() & GpuPrecision::F16.required_features()) | timestamps.features();
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("trigrasp"),
                required_features: features,
                required_limits: limits.clone(),
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await
            .map_err(|source| GpuError::RequestDevice { adapter: summary.to_string(), source })?;
        let timestamp_period_ns = queue.get_timestamp_period();
        Ok(Self {
            device,
            queue,
            limits,
            adapter_features: adapter.features(),
            features,
            adapter: summary,
            pipelines: PipelineCache::default(),
            timestamps,
            timestamp_period_ns,
            _instance: instance,
        })
    }

    /// Whether the device was opened with what `precision` needs (f16: `SHADER_F16`).
    pub fn supports(&self, precision: GpuPrecision) -> bool {
        self.features.contains(precision.required_features())
    }

    /// The adapter features that matter here (f16 storage, GPU timestamps, subgroups), each
    /// with whether the adapter offers it: for `trigrasp devices`.
    pub fn feature_report(&self) -> Vec<(&'static str, bool)> {
        use wgpu::Features as F;
        [
            ("SHADER_F16", F::SHADER_F16),
            ("TIMESTAMP_QUERY", F::TIMESTAMP_QUERY),
            ("TIMESTAMP_QUERY_INSIDE_PASSES", F::TIMESTAMP_QUERY_INSIDE_PASSES),
            ("SUBGROUP", F::SUBGROUP),
        ]
        .into_iter()
        .map(|(name, feature)| (name, self.adapter_features.contains(feature)))
        .collect()
    }

    /// Largest buffer that can be bound as one storage binding.
    pub fn max_binding_bytes(&self) -> u64 {
        self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size)
    }

    /// Blocks until all submitted work is done.
    pub fn wait_idle(&self) -> Result<(), GpuError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| GpuError::Device(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_prefers_hardware_then_software_vulkan_over_gl() {
        use wgpu::{Backend as B, DeviceType as T};
        let auto = AdapterPreference::Auto;
        assert!(rank(T::DiscreteGpu, B::Vulkan, auto) > rank(T::Cpu, B::Vulkan, auto));
        assert!(rank(T::Cpu, B::Vulkan, auto) > rank(T::Cpu, B::Gl, auto));
        assert_eq!(rank(T::Cpu, B::Vulkan, AdapterPreference::Hardware), None);
        assert_eq!(rank(T::DiscreteGpu, B::Vulkan, AdapterPreference::Software), None);
    }

    #[test]
    fn timestamp_support_from_features_and_back() {
        use wgpu::Features as F;
        for support in
            [TimestampSupport::None, TimestampSupport::PerPass, TimestampSupport::InsidePasses]
        {
            assert_eq!(TimestampSupport::of(support.features()), support);
        }
        // Inside passes without the base feature is not usable.
        assert_eq!(TimestampSupport::of(F::TIMESTAMP_QUERY_INSIDE_PASSES), TimestampSupport::None);
        assert_eq!(
            TimestampSupport::of(F::TIMESTAMP_QUERY | F::SHADER_F16),
            TimestampSupport::PerPass
        );
        assert!(TimestampSupport::None < TimestampSupport::PerPass);
        assert!(TimestampSupport::PerPass < TimestampSupport::InsidePasses);
    }

    #[test]
    fn preference_parses_and_rejects_unknown() {
        assert_eq!("Software".parse::<AdapterPreference>().unwrap(), AdapterPreference::Software);
        assert!(matches!("tpu".parse::<AdapterPreference>(), Err(GpuError::UnknownPreference(_))));
    }
}
