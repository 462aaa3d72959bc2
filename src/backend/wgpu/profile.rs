//! GPU time per plan node from timestamp queries: between the dispatches of the one compute
//! pass where the device has `TIMESTAMP_QUERY_INSIDE_PASSES`, else (`TIMESTAMP_QUERY` only) a
//! pass per node with timestamps at its beginning and end. Without timestamps there is no
//! profiler, and [`GpuProfiler::new`] says why.

use super::buffer::read_mapped;
use super::{GpuContext, GpuError, PreparedDispatch, TimestampSupport};

/// Timestamp queries around every dispatch of a plan, and the seconds they summed.
pub struct GpuProfiler {
    support: TimestampSupport,
    queries: wgpu::QuerySet,
    count: u32,
    /// Where the query set is resolved (the queue writes it; only copies read it).
    resolve: wgpu::Buffer,
    readback: wgpu::Buffer,
    period_ns: f64,
    seconds: Vec<f64>,
}

impl GpuProfiler {
    /// A profiler for `nodes` dispatches, or why the device cannot time them.
    pub fn new(ctx: &GpuContext, nodes: usize) -> Result<Self, String> {
        Self::clock(ctx)?; // no timestamps: why not
        let support = ctx.timestamps;
        let count = match support {
            TimestampSupport::InsidePasses => nodes + 1,
            _ => 2 * nodes,
        };
        let count = u32::try_from(count)
            .ok()
            .filter(|&c| c <= wgpu::QUERY_SET_MAX_QUERIES)
            .ok_or_else(|| {
                format!(
                    "{nodes} nodes need {count} timestamps, more than a query set holds ({})",
                    wgpu::QUERY_SET_MAX_QUERIES
                )
            })?;
        let bytes = u64::from(count) * u64::from(wgpu::QUERY_SIZE);
        let queries = ctx.device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("node timestamps"),
            ty: wgpu::QueryType::Timestamp,
            count,
        });
        let buffer = |label, usage| {
            ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: bytes,
                usage,
                mapped_at_creation: false,
            })
        };
        let resolve = buffer(
            "timestamps resolved",
            wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
        );
        let readback = buffer(
            "timestamps read back",
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );
        Ok(Self {
            support,
            queries,
            count,
            resolve,
            readback,
            period_ns: f64::from(ctx.timestamp_period_ns),
            seconds: vec![0.0; nodes],
        })
    }

    /// How a profiler on `ctx` times the nodes, for reports; or why there can be none (the
    /// device has no timestamp queries).
    pub fn clock(ctx: &GpuContext) -> Result<String, String> {
        match ctx.timestamps {
            TimestampSupport::InsidePasses => {
                Ok("GPU timestamps between the dispatches of the one compute pass".into())
            }
            TimestampSupport::PerPass => {
                Ok("GPU timestamps at the beginning and end of a compute pass per node (the \
                    device has no timestamps inside passes)"
                    .into())
            }
            TimestampSupport::None => Err(format!(
                "the device on {} was opened without timestamp queries (wgpu TIMESTAMP_QUERY: \
                 the adapter does not offer them, or they were not asked for), so the GPU \
                 cannot time each node",
                ctx.adapter.name
            )),
        }
    }

    /// Records `dispatches` with their timestamps (one pass, or a pass each), then the
    /// resolution of the timestamps and their copy for reading back.
    pub fn record(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        dispatches: &[PreparedDispatch],
        skip: &dyn Fn(usize) -> bool,
    ) {
        if self.support == TimestampSupport::InsidePasses {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("gnac profiled"),
                timestamp_writes: None,
            });
            pass.write_timestamp(&self.queries, 0);
            for (i, d) in (1u32..).zip(dispatches) {
                if !skip(i as usize - 1) {
                    d.record(&mut pass);
                }
                pass.write_timestamp(&self.queries, i);
            }
        } else {
            for (i, d) in (0u32..).zip(dispatches) {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some(d.entry_point),
                    timestamp_writes: Some(wgpu::ComputePassTimestampWrites {
                        query_set: &self.queries,
                        beginning_of_pass_write_index: Some(2 * i),
                        end_of_pass_write_index: Some(2 * i + 1),
                    }),
                });
                if !skip(i as usize) {
                    d.record(&mut pass);
                }
            }
        }
        encoder.resolve_query_set(&self.queries, 0..self.count, &self.resolve, 0);
        encoder.copy_buffer_to_buffer(&self.resolve, 0, &self.readback, 0, None);
    }

    /// Waits for the submitted work, reads its timestamps and adds each node's seconds.
    pub fn collect(&mut self, ctx: &GpuContext) -> Result<(), GpuError> {
        let ticks: Vec<u64> = read_mapped(ctx, &self.readback, self.readback.size())?;
        let inside = self.support == TimestampSupport::InsidePasses;
        for (node, seconds) in self.seconds.iter_mut().enumerate() {
            let (start, end) = if inside {
                (ticks[node], ticks[node + 1])
            } else {
                (ticks[2 * node], ticks[2 * node + 1])
            };
            // A counter that wrapped or went backwards (some drivers between passes) counts 0.
            *seconds += end.saturating_sub(start) as f64 * self.period_ns * 1e-9;
        }
        Ok(())
    }

    /// The seconds summed per node since the profiler was made.
    pub fn seconds(&self) -> &[f64] {
        &self.seconds
    }
}
