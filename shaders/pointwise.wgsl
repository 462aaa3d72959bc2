// Pointwise family: softmax over channels, sigmoid, elementwise add.

struct Params {
    batch: u32, channels: u32, plane: u32, len: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<elem>;
@group(0) @binding(2) var<storage, read> other: array<elem>;
@group(0) @binding(3) var<storage, read_write> output: array<elem>;

// Softmax across the channels of each pixel: one invocation per (n, pixel).
@compute @workgroup_size(64)
fn softmax_channels(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= p.batch * p.plane) {
        return;
    }
    let n = id / p.plane;
    let base = n * p.channels * p.plane + id % p.plane;
    var top = -3.4028235e38;
    for (var c = 0u; c < p.channels; c++) {
        top = max(top, f32(input[base + c * p.plane]));
    }
    var sum = 0.0;
    for (var c = 0u; c < p.channels; c++) {
        sum += exp(f32(input[base + c * p.plane]) - top);
    }
    for (var c = 0u; c < p.channels; c++) {
        output[base + c * p.plane] = elem(exp(f32(input[base + c * p.plane]) - top) / sum);
    }
}

@compute @workgroup_size(64)
fn sigmoid(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= p.len) {
        return;
    }
    output[id] = elem(1.0 / (1.0 + exp(-f32(input[id]))));
}

@compute @workgroup_size(64)
fn add(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= p.len) {
        return;
    }
    output[id] = elem(f32(input[id]) + f32(other[id]));
}
