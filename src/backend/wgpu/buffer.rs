//! Device tensors and the pool they come from.

use std::sync::mpsc;

use wgpu::util::DeviceExt;

use super::context::{GpuContext, GpuError};
use crate::tensor::{Shape, Tensor};

/// Storage buffers are never smaller than this: wgpu cannot bind an empty buffer.
const MIN_BUFFER_BYTES: u64 = 16;

fn storage_usage() -> wgpu::BufferUsages {
    wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC
}

/// Bytes a buffer for `len` f32 values takes, rounded up to 256 (the offset alignment of
/// storage bindings).
fn buffer_bytes(len: usize) -> u64 {
    ((len as u64 * 4).max(MIN_BUFFER_BYTES)).div_ceil(256) * 256
}

/// An NCHW f32 tensor in a device storage buffer.
pub struct GpuTensor {
    /// The buffer; may be larger than the tensor.
    pub buffer: wgpu::Buffer,
    /// The tensor's shape.
    pub shape: Shape,
}

impl GpuTensor {
    /// Allocates an uninitialised tensor (contents are zero on creation in wgpu).
    pub fn new(ctx: &GpuContext, shape: Shape) -> Result<Self, GpuError> {
        let size = buffer_bytes(shape.len());
        check_size(ctx, size)?;
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("tensor"),
            size,
            usage: storage_usage(),
            mapped_at_creation: false,
        });
        Ok(Self { buffer, shape })
    }

    /// Creates a device tensor holding `tensor`'s values.
    pub fn upload(ctx: &GpuContext, tensor: &Tensor) -> Result<Self, GpuError> {
        let out = Self::new(ctx, tensor.shape())?;
        out.write(ctx, tensor)?;
        Ok(out)
    }

    /// Overwrites the tensor's values (shapes must match).
    pub fn write(&self, ctx: &GpuContext, tensor: &Tensor) -> Result<(), GpuError> {
        if tensor.shape() != self.shape {
            return Err(GpuError::Device(format!(
                "writing a {} tensor into a {} buffer",
                tensor.shape(),
                self.shape
            )));
        }
        if !tensor.data().is_empty() {
            ctx.queue.write_buffer(&self.buffer, 0, bytemuck::cast_slice(tensor.data()));
        }
        Ok(())
    }

    /// Copies the tensor back to the host (submits and waits).
    pub fn download(&self, ctx: &GpuContext) -> Result<Tensor, GpuError> {
        let staging = Readback::new(ctx, self.shape);
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("download") });
        staging.record_copy(&mut encoder, self);
        ctx.queue.submit([encoder.finish()]);
        staging.read(ctx)
    }
}

/// A host-mappable buffer that a tensor is copied into for reading back.
pub struct Readback {
    buffer: wgpu::Buffer,
    shape: Shape,
}

impl Readback {
    /// A staging buffer for tensors of `shape`.
    pub fn new(ctx: &GpuContext, shape: Shape) -> Self {
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: buffer_bytes(shape.len()),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self { buffer, shape }
    }

    /// Records the copy of `tensor` into this buffer.
    pub fn record_copy(&self, encoder: &mut wgpu::CommandEncoder, tensor: &GpuTensor) {
        let bytes = tensor.shape.len() as u64 * 4;
        if bytes > 0 {
            encoder.copy_buffer_to_buffer(&tensor.buffer, 0, &self.buffer, 0, Some(bytes));
        }
    }

    /// Records the copy of value `from` (a flat index) of `tensor` to value `to` of this buffer.
    pub fn record_copy_value(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        tensor: &GpuTensor,
        from: usize,
        to: usize,
    ) {
        encoder.copy_buffer_to_buffer(
            &tensor.buffer,
            from as u64 * 4,
            &self.buffer,
            to as u64 * 4,
            Some(4),
        );
    }

    /// The number of values the buffer holds.
    pub fn len(&self) -> usize {
        self.shape.len()
    }

    /// Whether the buffer holds no value.
    pub fn is_empty(&self) -> bool {
        self.shape.len() == 0
    }

    /// Waits for the submitted copy and returns the values.
    pub fn read(&self, ctx: &GpuContext) -> Result<Tensor, GpuError> {
        let len = self.shape.len();
        if len == 0 {
            return Ok(Tensor::zeros(self.shape));
        }
        let bytes = len as u64 * 4;
        let slice = self.buffer.slice(0..bytes);
        let (sender, receiver) = mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |result| {
            let _ = sender.send(result);
        });
        ctx.wait_idle()?;
        receiver
            .recv()
            .map_err(|e| GpuError::Readback(e.to_string()))?
            .map_err(|e| GpuError::Readback(e.to_string()))?;
        let data = {
            let view =
                slice.get_mapped_range().map_err(|e| GpuError::Readback(format!("{e:?}")))?;
            bytemuck::cast_slice::<u8, f32>(&view).to_vec()
        };
        self.buffer.unmap();
        Tensor::from_vec(self.shape, data).map_err(|e| GpuError::Readback(e.to_string()))
    }
}

fn check_size(ctx: &GpuContext, bytes: u64) -> Result<(), GpuError> {
    let limit = ctx.max_binding_bytes();
    if bytes > limit {
        return Err(GpuError::TooLarge { bytes, limit });
    }
    Ok(())
}

/// Creates a read-only storage buffer holding `values` (weights, biases, lookup tables).
pub fn buffer_init(
    ctx: &GpuContext,
    label: &str,
    values: &[f32],
) -> Result<wgpu::Buffer, GpuError> {
    let bytes = buffer_bytes(values.len());
    check_size(ctx, bytes)?;
    let mut padded = values.to_vec();
    padded.resize(bytes as usize / 4, 0.0);
    Ok(ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytemuck::cast_slice(&padded),
        usage: storage_usage(),
    }))
}
