//! The storage precision of the GPU path: the type every activation, weight, bias and residual
//! is kept in on the device. Kernels load through `f32(...)`, accumulate in f32 and store
//! through `elem(...)` (the WGSL alias the shader loader sets per precision), so a precision
//! changes what is stored, never the arithmetic. Host tensors stay f32: values are converted on
//! upload and on read-back.

use half::f16;

use super::error::GpuError;

/// The type values are stored in on the device.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum GpuPrecision {
    /// f32 storage: the kernels equal the CPU twins up to summation order.
    #[default]
    F32,
    /// f16 storage (half the memory and bandwidth), f32 accumulation; needs the adapter's
    /// `SHADER_F16` feature.
    F16,
}

impl GpuPrecision {
    /// Both precisions.
    pub const ALL: [GpuPrecision; 2] = [Self::F32, Self::F16];

    /// Lower-case name (`f32`, `f16`).
    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::F16 => "f16",
        }
    }

    /// Bytes one value takes in a buffer.
    pub fn bytes(self) -> u64 {
        match self {
            Self::F32 => 4,
            Self::F16 => 2,
        }
    }

    /// The device features the precision needs.
    pub fn required_features(self) -> wgpu::Features {
        match self {
            Self::F32 => wgpu::Features::empty(),
            Self::F16 => wgpu::Features::SHADER_F16,
        }
    }

    /// Bytes `len` values take, rounded up to whole 4-byte words (buffer copies and writes move
    /// whole words).
    pub fn words_bytes(self, len: usize) -> u64 {
        (len as u64 * self.bytes()).div_ceil(4) * 4
    }

    /// `values` in this precision's bytes (f16: rounded to nearest), padded with zeros to whole
    /// 4-byte words.
    pub fn encode(self, values: &[f32]) -> Vec<u8> {
        let mut bytes = match self {
            Self::F32 => bytemuck::cast_slice(values).to_vec(),
            Self::F16 => {
                let halves: Vec<f16> = values.iter().map(|&v| f16::from_f32(v)).collect();
                bytemuck::cast_slice(&halves).to_vec()
            }
        };
        bytes.resize(self.words_bytes(values.len()) as usize, 0);
        bytes
    }

    /// The first `len` values of `bytes` (this precision's layout), as f32.
    pub fn decode(self, bytes: &[u8], len: usize) -> Vec<f32> {
        let bytes = &bytes[..len * self.bytes() as usize];
        match self {
            Self::F32 => bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            Self::F16 => {
                bytes.chunks_exact(2).map(|b| f16::from_le_bytes([b[0], b[1]]).to_f32()).collect()
            }
        }
    }
}

/// The one precision of the tensors an `op` reads and writes (a kernel is compiled for one),
/// or the error naming them.
pub fn common_precision(
    op: &'static str,
    precisions: &[GpuPrecision],
) -> Result<GpuPrecision, GpuError> {
    let first = precisions.first().copied().unwrap_or_default();
    if precisions.iter().all(|&p| p == first) {
        return Ok(first);
    }
    let found = precisions.iter().map(|p| p.name()).collect::<Vec<_>>().join(", ");
    Err(GpuError::MixedPrecision { op, found })
}

impl std::fmt::Display for GpuPrecision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_round_trip_through_each_storage() {
        let values = [1.0, -2.5, 0.1, 65504.0, 3.0e-4];
        for p in GpuPrecision::ALL {
            let bytes = p.encode(&values);
            assert_eq!(bytes.len() as u64, p.words_bytes(values.len()));
            assert_eq!(bytes.len() % 4, 0, "{p}: whole words");
            let back = p.decode(&bytes, values.len());
            for (v, b) in values.iter().zip(&back) {
                // f16 keeps 11 significant bits: a relative error of at most 2^-11.
                let tolerance = if p == GpuPrecision::F32 { 0.0 } else { v.abs() * 2f32.powi(-11) };
                assert!((v - b).abs() <= tolerance, "{p}: {v} came back as {b}");
            }
        }
        assert_eq!(common_precision("op", &[GpuPrecision::F16; 3]).unwrap(), GpuPrecision::F16);
        assert!(matches!(
            common_precision("op", &[GpuPrecision::F16, GpuPrecision::F32]),
            Err(GpuError::MixedPrecision { op: "op", .. })
        ));
        // An odd count of halves is padded to a whole word.
        assert_eq!(GpuPrecision::F16.encode(&[1.0; 3]).len(), 8);
        assert_eq!(GpuPrecision::F16.words_bytes(3), 8);
        assert_eq!(GpuPrecision::F32.words_bytes(3), 12);
    }
}
