// Concat family: copies a tensor into channels [offset, offset + C) of a wider one. Most
// concatenations in the model cost nothing (producers write at a channel offset); this kernel
// is for the others.

struct Params {
    batch: u32, channels: u32, plane: u32, out_c_total: u32,
    out_c_offset: u32, _pad0: u32, _pad1: u32, _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<elem>;
@group(0) @binding(2) var<storage, read_write> output: array<elem>;

@compute @workgroup_size(64)
fn copy_channels(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= p.batch * p.channels * p.plane) {
        return;
    }
    let nc = id / p.plane;
    let c = nc % p.channels;
    let n = nc / p.channels;
    // A copy: the value keeps its storage type.
    output[(n * p.out_c_total + p.out_c_offset + c) * p.plane + id % p.plane] = input[id];
}
