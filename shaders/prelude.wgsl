// Prepended to every shader family by the loader (src/backend/wgpu/pipeline.rs): what all the
// kernels share. Every kernel runs @workgroup_size(64) over a flat invocation range.

const WORKGROUP_SIZE: u32 = 64u;

// The storage type of activations, weights, biases and residuals comes from the header the
// loader puts before this prelude: `alias elem` and `alias elem4` (f32 and vec4<f32>, or f16
// and vec4<f16> after `enable f16;` for --precision f16). Every kernel loads through f32(...),
// accumulates in f32 and stores through elem(...); Params stay u32/f32.

// The flat invocation index of a 2-D grid of 1-D workgroups (grids past 65,535 workgroups wrap
// into y; src/backend/wgpu/dispatch.rs). Kernels guard `id` against their invocation count.
fn flat_id(wg: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wg.y * nwg.x + wg.x) * WORKGROUP_SIZE + lid;
}
