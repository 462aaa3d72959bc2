//! `trigrasp devices`: the CPU and the native kernels' row, then the GPU adapter that would be
//! used, its limits and features.

use anyhow::{Context, Result};

use trigrasp::backend::native::kernel_table;
use trigrasp::backend::wgpu::{AdapterPreference, GpuContext, GpuOptions};

/// Opens the GPU context of `adapter` (auto, hardware, software).
pub fn open_gpu(adapter: &str) -> Result<GpuContext> {
    let preference: AdapterPreference = adapter.parse()?;
    GpuContext::new(GpuOptions { adapter: preference, ..Default::default() })
        .context("creating the GPU context")
}

/// Prints the CPU's kernel row, then the adapter `adapter` names, its limits and the features it
/// offers (the CPU line comes first: it stands where no adapter opens).
pub fn run(adapter: &str) -> Result<()> {
    println!("cpu: {}", kernel_table().describe());
    let ctx = open_gpu(adapter)?;
    println!("adapter: {}", ctx.adapter);
    println!("max storage binding: {} MiB", ctx.max_binding_bytes() >> 20);
    let l = &ctx.limits;
    println!(
        "compute workgroups: {} invocations, size x {}, {} bytes of workgroup memory",
        l.max_compute_invocations_per_workgroup,
        l.max_compute_workgroup_size_x,
        l.max_compute_workgroup_storage_size
    );
    println!("timestamp queries: {}", ctx.timestamps);
    for (name, offered) in ctx.feature_report() {
        println!("{name}: {}", if offered { "yes" } else { "no" });
    }
    Ok(())
}
