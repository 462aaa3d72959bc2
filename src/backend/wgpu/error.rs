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

impl From<GpuError> for crate::backend::BackendError {
    /// The GPU path's errors as what the user can do about them.
    fn from(e: GpuError) -> Self {
        use crate::backend::BackendError as B;
        let message = e.to_string();
        match e {
            GpuError::NoAdapter { .. }
            | GpuError::RequestDevice { .. }
            | GpuError::UnknownPreference(_)
            | GpuError::UnknownConvMode(_) => B::Unavailable(message),
            GpuError::TooLarge { .. } => B::OutOfMemory(message),
            GpuError::Readback(_) | GpuError::Device(_) => B::DeviceLost(message),
            GpuError::MixedPrecision { .. } | GpuError::Op(_) => B::Internal(message),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::BackendError;

    #[test]
    fn gpu_errors_cross_the_trait_as_what_the_user_can_do() {
        let no_adapter = GpuError::NoAdapter { wanted: "hardware GPU", seen: "none".into() };
        let message = no_adapter.to_string();
        let crossed = BackendError::from(no_adapter);
        assert!(matches!(&crossed, BackendError::Unavailable(m) if *m == message), "{crossed:?}");
        assert!(crossed.to_string().starts_with("no device: no hardware GPU adapter"), "{crossed}");
        let too_large = GpuError::TooLarge { bytes: 1 << 40, limit: 1 << 27 };
        assert!(matches!(BackendError::from(too_large), BackendError::OutOfMemory(_)));
        let lost = GpuError::Device("lost".into());
        assert!(matches!(BackendError::from(lost), BackendError::DeviceLost(_)));
        let readback = GpuError::Readback("map failed".into());
        assert!(matches!(BackendError::from(readback), BackendError::DeviceLost(_)));
    }
}
