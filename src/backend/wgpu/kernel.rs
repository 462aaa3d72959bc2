//! A prepared dispatch: pipeline, bind group and grid, built once and recorded as often as
//! needed (the model records all of its dispatches into one compute pass per inference).

use std::sync::Arc;

use wgpu::util::DeviceExt;

use super::{Dispatch, GpuContext, GpuError, GpuPrecision, ShaderFamily};
use crate::ops::to_u32;

/// Which compiled kernel a dispatch runs: an entry point of a family in a precision, with the
/// values of its overridable constants (empty: the shader's defaults).
#[derive(Clone, Copy)]
pub(crate) struct Kernel<'a> {
    pub family: ShaderFamily,
    pub precision: GpuPrecision,
    pub entry_point: &'static str,
    pub constants: &'a super::pipeline::PipelineConstants,
}

/// One kernel launch with all its bindings fixed.
pub struct PreparedDispatch {
    pipeline: Arc<wgpu::ComputePipeline>,
    bind_group: wgpu::BindGroup,
    grid: Dispatch,
    /// The kernel's entry point, for benchmarks and traces.
    pub entry_point: &'static str,
    /// Bytes of the storage buffers the dispatch binds, each distinct buffer once (the
    /// parameters' uniform left out): what it may read or write, an estimate of its traffic.
    pub bound_bytes: u64,
    _params: wgpu::Buffer,
}

impl PreparedDispatch {
    /// Prepares `entry_point` of `family`, compiled for values stored in `precision` (the
    /// precision of the tensors it reads and writes), with `params` at binding 0 and `buffers`
    /// at the given bindings, covering `invocations` flat invocations.
    pub(crate) fn new<P: bytemuck::Pod>(
        ctx: &GpuContext,
        family: ShaderFamily,
        precision: GpuPrecision,
        entry_point: &'static str,
        params: &P,
        buffers: &[(u32, &wgpu::Buffer)],
        invocations: usize,
    ) -> Result<Self, GpuError> {
        to_u32(entry_point, invocations)?;
        let max = ctx.limits.max_compute_workgroups_per_dimension;
        let grid = Dispatch::covering(invocations as u64, max);
        if grid.y > max {
            return Err(GpuError::TooLarge {
                bytes: invocations as u64 * 4,
                limit: ctx.max_binding_bytes(),
            });
        }
        let kernel = Kernel { family, precision, entry_point, constants: &[] };
        Self::with_grid(ctx, kernel, params, buffers, grid)
    }

    /// Prepares a kernel whose workgroups are its own (not [`super::WORKGROUP_SIZE`] flat
    /// invocations): `workgroups` of them, laid out like [`Dispatch::covering`]'s groups
    /// (the kernel computes its workgroup's index as `workgroup_id.y * num_workgroups.x +
    /// workgroup_id.x` and returns past the end), compiled with `kernel.constants`.
    pub(crate) fn workgroups<P: bytemuck::Pod>(
        ctx: &GpuContext,
        kernel: Kernel<'_>,
        params: &P,
        buffers: &[(u32, &wgpu::Buffer)],
        workgroups: u64,
    ) -> Result<Self, GpuError> {
        let max = ctx.limits.max_compute_workgroups_per_dimension;
        let grid = Dispatch::covering(workgroups.max(1) * u64::from(super::WORKGROUP_SIZE), max);
        if grid.y > max {
            return Err(GpuError::TooLarge {
                bytes: workgroups * u64::from(super::WORKGROUP_SIZE) * 4,
                limit: ctx.max_binding_bytes(),
            });
        }
        Self::with_grid(ctx, kernel, params, buffers, grid)
    }

    fn with_grid<P: bytemuck::Pod>(
        ctx: &GpuContext,
        kernel: Kernel<'_>,
        params: &P,
        buffers: &[(u32, &wgpu::Buffer)],
        grid: Dispatch,
    ) -> Result<Self, GpuError> {
        let Kernel { family, precision, entry_point, constants } = kernel;
        let pipeline = ctx.pipelines.get(&ctx.device, family, precision, entry_point, constants);
        let params_buffer = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(entry_point),
            contents: bytemuck::bytes_of(params),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let mut entries =
            vec![wgpu::BindGroupEntry { binding: 0, resource: params_buffer.as_entire_binding() }];
        entries.extend(buffers.iter().map(|(binding, buffer)| wgpu::BindGroupEntry {
            binding: *binding,
            resource: buffer.as_entire_binding(),
        }));
        let bind_group = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(entry_point),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        let bound_bytes = buffers
            .iter()
            .enumerate()
            .filter(|(i, (_, b))| !buffers[..*i].iter().any(|(_, seen)| seen == b))
            .map(|(_, (_, b))| b.size())
            .sum();
        Ok(Self { pipeline, bind_group, grid, entry_point, bound_bytes, _params: params_buffer })
    }

    /// Records the dispatch into a compute pass.
    pub fn record(&self, pass: &mut wgpu::ComputePass<'_>) {
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.dispatch_workgroups(self.grid.x, self.grid.y, 1);
    }
}

/// Records `dispatches` in order into one compute pass, submits, and waits for completion.
pub fn submit(ctx: &GpuContext, dispatches: &[&PreparedDispatch]) -> Result<(), GpuError> {
    let mut encoder =
        ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("ops") });
    {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("ops"),
            timestamp_writes: None,
        });
        for d in dispatches {
            d.record(&mut pass);
        }
    }
    ctx.queue.submit([encoder.finish()]);
    ctx.wait_idle()
}
