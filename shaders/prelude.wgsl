// Prepended to every shader family by the loader (src/backend/wgpu/pipeline.rs): what all the
// kernels share. Every kernel runs @workgroup_size(64) over a flat invocation range.

const WORKGROUP_SIZE: u32 = 64u;

// The flat invocation index of a 2-D grid of 1-D workgroups (grids past 65,535 workgroups wrap
// into y; src/backend/wgpu/dispatch.rs). Kernels guard `id` against their invocation count.
fn flat_id(wg: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wg.y * nwg.x + wg.x) * WORKGROUP_SIZE + lid;
}
