//! Device tensors and the buffers that bring values to the device and back. Every buffer
//! knows the [`GpuPrecision`] its values are stored in: sizes are in that precision's bytes,
//! uploads convert from f32 and read-backs convert to f32, so host tensors stay f32.

use std::sync::mpsc;

use wgpu::util::DeviceExt;

use super::context::GpuContext;
use super::error::GpuError;
use super::GpuPrecision;
use crate::tensor::{Shape, Tensor};

/// Storage buffers are never smaller than this: wgpu cannot bind an empty buffer.
const MIN_BUFFER_BYTES: u64 = 16;

fn storage_usage() -> wgpu::BufferUsages {
    wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC
}

/// Bytes a buffer for `len` values in `precision` takes, rounded up to 256 (the offset
/// alignment of storage bindings).
fn buffer_bytes(len: usize, precision: GpuPrecision) -> u64 {
    precision.words_bytes(len).max(MIN_BUFFER_BYTES).div_ceil(256) * 256
}

/// An NCHW tensor in a device storage buffer, its values in `precision`.
pub struct GpuTensor {
    /// The buffer; may be larger than the tensor.
    pub buffer: wgpu::Buffer,
    /// The tensor's shape.
    pub shape: Shape,
    /// The type its values are stored in.
    pub precision: GpuPrecision,
}

impl GpuTensor {
    /// Allocates an uninitialised tensor (contents are zero on creation in wgpu).
    pub fn new(ctx: &GpuContext, shape: Shape, precision: GpuPrecision) -> Result<Self, GpuError> {
        let size = buffer_bytes(shape.len(), precision);
        check_size(ctx, size)?;
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("tensor"),
            size,
            usage: storage_usage(),
            mapped_at_creation: false,
        });
        Ok(Self { buffer, shape, precision })
    }

    /// Creates a device tensor holding `tensor`'s values, converted to `precision`.
    pub fn upload(
        ctx: &GpuContext,
        tensor: &Tensor,
        precision: GpuPrecision,
    ) -> Result<Self, GpuError> {
        let out = Self::new(ctx, tensor.shape(), precision)?;
        out.write(ctx, tensor)?;
        Ok(out)
    }

    /// Overwrites the tensor's values (shapes must match), converted to its precision.
    pub fn write(&self, ctx: &GpuContext, tensor: &Tensor) -> Result<(), GpuError> {
        if tensor.shape() != self.shape {
            return Err(GpuError::Device(format!(
                "writing a {} tensor into a {} buffer",
                tensor.shape(),
                self.shape
            )));
        }
        if !tensor.data().is_empty() {
            ctx.queue.write_buffer(&self.buffer, 0, &self.precision.encode(tensor.data()));
        }
        Ok(())
    }

    /// Copies the tensor back to the host as f32 (submits and waits).
    pub fn download(&self, ctx: &GpuContext) -> Result<Tensor, GpuError> {
        let staging = Readback::new(ctx, self.shape, self.precision);
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("download") });
        staging.record_copy(&mut encoder, self)?;
        ctx.queue.submit([encoder.finish()]);
        staging.read(ctx)
    }
}

/// A host-mappable buffer that a tensor of one shape and precision is copied into for reading
/// back.
pub struct Readback {
    buffer: wgpu::Buffer,
    shape: Shape,
    precision: GpuPrecision,
}

impl Readback {
    /// A staging buffer for tensors of `shape` stored in `precision`.
    pub fn new(ctx: &GpuContext, shape: Shape, precision: GpuPrecision) -> Self {
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: buffer_bytes(shape.len(), precision),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self { buffer, shape, precision }
    }

    /// Records the copy of `tensor` (of this buffer's shape and precision) into this buffer.
    pub fn record_copy(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        tensor: &GpuTensor,
    ) -> Result<(), GpuError> {
        if (tensor.shape, tensor.precision) != (self.shape, self.precision) {
            return Err(GpuError::Device(format!(
                "reading a {} {} tensor through a {} {} read-back buffer",
                tensor.shape, tensor.precision, self.shape, self.precision
            )));
        }
        let bytes = self.precision.words_bytes(self.shape.len());
        if bytes > 0 {
            encoder.copy_buffer_to_buffer(&tensor.buffer, 0, &self.buffer, 0, Some(bytes));
        }
        Ok(())
    }

    /// Bytes a copy into this buffer moves (the tensor in its precision).
    pub fn bytes(&self) -> u64 {
        self.precision.words_bytes(self.shape.len())
    }

    /// Waits for the submitted copy and returns the values as f32.
    pub fn read(&self, ctx: &GpuContext) -> Result<Tensor, GpuError> {
        let len = self.shape.len();
        if len == 0 {
            return Ok(Tensor::zeros(self.shape));
        }
        let bytes = map_read(ctx, &self.buffer, self.precision.words_bytes(len))?;
        Tensor::from_vec(self.shape, self.precision.decode(&bytes, len))
            .map_err(|e| GpuError::Readback(e.to_string()))
    }
}

/// Single values of device tensors gathered into a host-mappable buffer, one 4-byte slot each
/// (the heads at the decoded peaks). Buffer copies move whole 4-byte words, so an f16 value
/// comes with its neighbour in the word: the gather remembers which half it wanted.
pub struct Gather {
    buffer: wgpu::Buffer,
    capacity: usize,
    picks: Vec<Pick>,
}

/// Where a gathered value sits in its slot.
#[derive(Clone, Copy)]
struct Pick {
    precision: GpuPrecision,
    /// The upper half of the word (an f16 value at an odd index).
    high: bool,
}

impl Gather {
    /// A gather of at most `capacity` values.
    pub fn new(ctx: &GpuContext, capacity: usize) -> Self {
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("gather"),
            size: buffer_bytes(capacity, GpuPrecision::F32),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self { buffer, capacity, picks: Vec::with_capacity(capacity) }
    }

    /// The number of values the gather can hold.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Forgets the copies recorded since the last read (the next one fills slot 0).
    pub fn clear(&mut self) {
        self.picks.clear();
    }

    /// Records the copy of value `index` (flat) of `tensor` into the next slot.
    pub fn record(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        tensor: &GpuTensor,
        index: usize,
    ) -> Result<(), GpuError> {
        if self.picks.len() >= self.capacity || index >= tensor.shape.len() {
            return Err(GpuError::Device(format!(
                "gathering value {index} of a {} tensor into slot {} of {}",
                tensor.shape,
                self.picks.len(),
                self.capacity
            )));
        }
        let precision = tensor.precision;
        let per_word = (4 / precision.bytes()) as usize;
        let word = (index / per_word) as u64 * 4;
        let slot = self.picks.len() as u64 * 4;
        encoder.copy_buffer_to_buffer(&tensor.buffer, word, &self.buffer, slot, Some(4));
        self.picks.push(Pick { precision, high: index % per_word == 1 });
        Ok(())
    }

    /// Waits for the submitted copies and returns the recorded values in order, as f32; the
    /// gather is empty again afterwards.
    pub fn read(&mut self, ctx: &GpuContext) -> Result<Vec<f32>, GpuError> {
        let picks = std::mem::take(&mut self.picks);
        if picks.is_empty() {
            return Ok(Vec::new());
        }
        let bytes = map_read(ctx, &self.buffer, picks.len() as u64 * 4)?;
        Ok(picks
            .iter()
            .zip(bytes.chunks_exact(4))
            .map(|(pick, word)| {
                let start = if pick.high { 2 } else { 0 };
                pick.precision.decode(&word[start..], 1)[0]
            })
            .collect())
    }
}

/// A host-mappable buffer of 4-byte words (f32, whatever the precision the maps are stored
/// in), for small results copied out of a storage buffer: the detector's peaks and heads.
pub struct WordReadback {
    buffer: wgpu::Buffer,
    words: usize,
}

impl WordReadback {
    /// A staging buffer for up to `words` words.
    pub fn new(ctx: &GpuContext, words: usize) -> Self {
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("word readback"),
            size: buffer_bytes(words, GpuPrecision::F32),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self { buffer, words }
    }

    /// The number of words the buffer holds.
    pub fn capacity(&self) -> usize {
        self.words
    }

    /// Records the copy of the first `words` words of `source` into this buffer.
    pub fn record_copy(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        source: &wgpu::Buffer,
        words: usize,
    ) -> Result<(), GpuError> {
        if words > self.words {
            return Err(GpuError::Readback(format!(
                "{words} words do not fit a read-back buffer of {}",
                self.words
            )));
        }
        if words > 0 {
            encoder.copy_buffer_to_buffer(source, 0, &self.buffer, 0, Some(words as u64 * 4));
        }
        Ok(())
    }

    /// Waits for the submitted copy and returns its first `words` words as f32.
    pub fn read(&self, ctx: &GpuContext, words: usize) -> Result<Vec<f32>, GpuError> {
        if words == 0 {
            return Ok(Vec::new());
        }
        read_mapped(ctx, &self.buffer, words.min(self.words) as u64 * 4)
    }
}

/// Waits for the submitted work, then maps the first `bytes` of `buffer` (a `MAP_READ` buffer)
/// and returns them as values of `T`.
pub(crate) fn read_mapped<T: bytemuck::Pod>(
    ctx: &GpuContext,
    buffer: &wgpu::Buffer,
    bytes: u64,
) -> Result<Vec<T>, GpuError> {
    Ok(bytemuck::pod_collect_to_vec(&map_read(ctx, buffer, bytes)?))
}

/// Maps the first `bytes` of `buffer` once the submitted work is done and copies them out.
fn map_read(ctx: &GpuContext, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<u8>, GpuError> {
    let slice = buffer.slice(0..bytes);
    let (sender, receiver) = mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |result| {
        let _ = sender.send(result);
    });
    ctx.wait_idle()?;
    receiver
        .recv()
        .map_err(|e| GpuError::Readback(e.to_string()))?
        .map_err(|e| GpuError::Readback(e.to_string()))?;
    let data = slice.get_mapped_range().map_err(|e| GpuError::Readback(format!("{e:?}")))?.to_vec();
    buffer.unmap();
    Ok(data)
}

fn check_size(ctx: &GpuContext, bytes: u64) -> Result<(), GpuError> {
    let limit = ctx.max_binding_bytes();
    if bytes > limit {
        return Err(GpuError::TooLarge { bytes, limit });
    }
    Ok(())
}

/// Creates a read-only storage buffer holding `values` in `precision` (weights, biases).
pub fn buffer_init(
    ctx: &GpuContext,
    label: &str,
    values: &[f32],
    precision: GpuPrecision,
) -> Result<wgpu::Buffer, GpuError> {
    let bytes = buffer_bytes(values.len(), precision);
    check_size(ctx, bytes)?;
    let mut contents = precision.encode(values);
    contents.resize(bytes as usize, 0);
    Ok(ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: &contents,
        usage: storage_usage(),
    }))
}

/// Creates a storage buffer of 4-byte words (f32 or u32) holding `words`, whatever the
/// precision of the maps: lookup tables and the scratch of kernels that keep their own f32.
pub fn words_buffer<T: bytemuck::Pod>(
    ctx: &GpuContext,
    label: &str,
    words: &[T],
) -> Result<wgpu::Buffer, GpuError> {
    const { assert!(std::mem::size_of::<T>() == 4, "a word is 4 bytes") };
    let bytes = buffer_bytes(words.len(), GpuPrecision::F32);
    check_size(ctx, bytes)?;
    let mut padded: Vec<u8> = bytemuck::cast_slice(words).to_vec();
    padded.resize(bytes as usize, 0);
    Ok(ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: &padded,
        usage: storage_usage(),
    }))
}

/// Creates a storage buffer of `words` 4-byte words, zero (wgpu clears new buffers): the
/// scratch of kernels that keep their own f32 or u32 values.
pub fn zeroed_words(ctx: &GpuContext, label: &str, words: usize) -> Result<wgpu::Buffer, GpuError> {
    let size = buffer_bytes(words, GpuPrecision::F32);
    check_size(ctx, size)?;
    Ok(ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size,
        usage: storage_usage(),
        mapped_at_creation: false,
    }))
}
