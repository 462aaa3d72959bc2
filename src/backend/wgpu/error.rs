//! The GPU path's errors: what creating the device, compiling a kernel or running a plan can
//! refuse, with wgpu's own reason where there is one (mapped to the backend's errors in
//! `super`, so no wgpu type crosses the backend trait).

use thiserror::Error;

/// Errors from creating or using the GPU runtime.
#[derive(Debug, Error)]
pub enum GpuError {
    /// No adapter of the kind the adapter preference asks for was found.
    #[error("no {wanted} adapter found (adapters seen: {seen}); install Mesa's software Vulkan driver (Debian: mesa-vulkan-drivers) or pick another backend")]
    NoAdapter {
        /// The kind of adapter asked for ("GPU or software", "hardware GPU", ...).
        wanted: &'static str,
        /// Every adapter enumerated, `; `-separated ("none" when there was none).
        seen: String,
    },
    /// An adapter preference other than auto, hardware or software; holds what was given.
    #[error("unknown adapter preference {0:?}: use auto, hardware or software")]
    UnknownPreference(String),
    /// A `TRIGRASP_GPU_CONV` value other than auto, direct or gemm; holds what was given.
    #[error("unknown convolution kernel mode {0:?} (TRIGRASP_GPU_CONV): use auto, direct or gemm")]
    UnknownConvMode(String),
    /// The chosen adapter refused to open a device with the features and limits asked for.
    #[error("could not open the device on adapter {adapter}: {source}")]
    RequestDevice {
        /// Summary of the adapter that refused.
        adapter: String,
        /// wgpu's reason.
        source: wgpu::RequestDeviceError,
    },
    /// A buffer or a dispatch would exceed what the adapter can bind or dispatch at once.
    #[error(
        "a tensor of {bytes} bytes exceeds the adapter's storage binding limit of {limit} bytes"
    )]
    TooLarge {
        /// Bytes needed (for a dispatch: 4 bytes per invocation).
        bytes: u64,
        /// The adapter's largest storage binding, bytes.
        limit: u64,
    },
    /// Mapping or reading a buffer back to the host failed, or what came back is malformed.
    #[error("reading back from the device failed: {0}")]
    Readback(String),
    /// The device failed (a poll error) or was given a tensor of the wrong shape to write.
    #[error("the device reported an error: {0}")]
    Device(String),
    /// The tensors an op reads and writes are stored in more than one precision.
    #[error("{op}: its tensors are stored in different precisions ({found}); a kernel reads and writes one")]
    MixedPrecision {
        /// The op whose kernel was being prepared.
        op: &'static str,
        /// The precisions of its tensors, in order, `, `-separated.
        found: String,
    },
    /// An operation refused its shapes or parameters.
    #[error(transparent)]
    Op(#[from] crate::ops::OpError),
}
