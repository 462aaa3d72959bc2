// Convolution family: 2-D convolution with stride, padding, dilation and groups, and a fused
// epilogue: out = act(conv(x) + bias + residual), written at a channel offset of the output
// (so a concatenation costs nothing).
//
// Weights are packed by the host into vec4 lanes of 4 output channels:
//   conv2d_blocked:   [groups * blocks_per_group][in_per_group][kernel_h][kernel_w] x vec4
//   conv2d_depthwise: [channel_blocks][kernel_h][kernel_w] x vec4 (lane = channel % 4)
// Every invocation computes 4 consecutive output pixels of a row (register blocking); the
// blocked kernel computes them for 4 output channels at once. Values are stored as `elem`
// (the loader's storage precision), loaded through f32(...) and summed in f32.

struct Params {
    batch: u32, in_c: u32, in_h: u32, in_w: u32,
    out_c: u32, out_h: u32, out_w: u32, out_c_total: u32,
    out_c_offset: u32, kernel_h: u32, kernel_w: u32, stride_y: u32,
    stride_x: u32, pad_y: u32, pad_x: u32, dil_y: u32,
    dil_x: u32, groups: u32, in_per_group: u32, out_per_group: u32,
    blocks_per_group: u32, x_blocks: u32, activation: u32, has_residual: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<elem>;
@group(0) @binding(2) var<storage, read> weights: array<elem4>;
@group(0) @binding(3) var<storage, read> bias: array<elem>;
@group(0) @binding(4) var<storage, read> residual: array<elem>;
@group(0) @binding(5) var<storage, read_write> output: array<elem>;

fn activate(v: f32) -> f32 {
    switch p.activation {
        case 1u: { return max(v, 0.0); }
        case 2u: { return clamp(v, 0.0, 6.0); }
        default: { return v; }
    }
}

// Input value at (row start, ix), zero outside the image (padding).
fn load(row: u32, ix: i32) -> f32 {
    if (ix < 0 || ix >= i32(p.in_w)) {
        return 0.0;
    }
    return f32(input[row + u32(ix)]);
}

// Bias, residual, activation and the store of one output value.
fn finish(n: u32, oc: u32, oy: u32, ox: u32, value: f32) {
    var v = value + f32(bias[oc]);
    if (p.has_residual != 0u) {
        v += f32(residual[((n * p.out_c + oc) * p.out_h + oy) * p.out_w + ox]);
    }
    output[((n * p.out_c_total + p.out_c_offset + oc) * p.out_h + oy) * p.out_w + ox] = elem(activate(v));
}

// Stores one pixel's 4 channel lanes, skipping lanes past the group's channels.
fn finish_lanes(n: u32, g: u32, oc_in_group: u32, oy: u32, ox: u32, acc: vec4<f32>) {
    if (ox >= p.out_w) {
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        if (oc_in_group + j < p.out_per_group) {
            finish(n, g * p.out_per_group + oc_in_group + j, oy, ox, acc[j]);
        }
    }
}

@compute @workgroup_size(64)
fn conv2d_blocked(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    let blocks = p.groups * p.blocks_per_group;
    if (id >= p.batch * blocks * p.out_h * p.x_blocks) {
        return;
    }
    let xb = id % p.x_blocks;
    var t = id / p.x_blocks;
    let oy = t % p.out_h;
    t = t / p.out_h;
    let block = t % blocks;
    let n = t / blocks;
    let g = block / p.blocks_per_group;
    let oc_in_group = (block % p.blocks_per_group) * 4u;
    let ox0 = xb * 4u;
    let sx = i32(p.stride_x);
    let taps = p.kernel_h * p.kernel_w;

    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var ic = 0u; ic < p.in_per_group; ic++) {
        let plane = (n * p.in_c + g * p.in_per_group + ic) * p.in_h;
        let w_base = (block * p.in_per_group + ic) * taps;
        for (var ky = 0u; ky < p.kernel_h; ky++) {
            let iy = i32(oy * p.stride_y + ky * p.dil_y) - i32(p.pad_y);
            if (iy < 0 || iy >= i32(p.in_h)) {
                continue;
            }
            let row = (plane + u32(iy)) * p.in_w;
            for (var kx = 0u; kx < p.kernel_w; kx++) {
                let w = vec4<f32>(weights[w_base + ky * p.kernel_w + kx]);
                let ix = i32(ox0 * p.stride_x + kx * p.dil_x) - i32(p.pad_x);
                acc0 += w * load(row, ix);
                acc1 += w * load(row, ix + sx);
                acc2 += w * load(row, ix + 2 * sx);
                acc3 += w * load(row, ix + 3 * sx);
            }
        }
    }
    finish_lanes(n, g, oc_in_group, oy, ox0, acc0);
    finish_lanes(n, g, oc_in_group, oy, ox0 + 1u, acc1);
    finish_lanes(n, g, oc_in_group, oy, ox0 + 2u, acc2);
    finish_lanes(n, g, oc_in_group, oy, ox0 + 3u, acc3);
}

@compute @workgroup_size(64)
fn conv2d_depthwise(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= p.batch * p.out_c * p.out_h * p.x_blocks) {
        return;
    }
    let xb = id % p.x_blocks;
    var t = id / p.x_blocks;
    let oy = t % p.out_h;
    t = t / p.out_h;
    let c = t % p.out_c;
    let n = t / p.out_c;
    let ox0 = xb * 4u;
    let sx = i32(p.stride_x);
    let plane = (n * p.in_c + c) * p.in_h;
    let w_base = (c / 4u) * p.kernel_h * p.kernel_w;
    let lane = c % 4u;

    var acc = vec4<f32>(0.0);
    for (var ky = 0u; ky < p.kernel_h; ky++) {
        let iy = i32(oy * p.stride_y + ky * p.dil_y) - i32(p.pad_y);
        if (iy < 0 || iy >= i32(p.in_h)) {
            continue;
        }
        let row = (plane + u32(iy)) * p.in_w;
        for (var kx = 0u; kx < p.kernel_w; kx++) {
            let w = f32(weights[w_base + ky * p.kernel_w + kx][lane]);
            let ix = i32(ox0 * p.stride_x + kx * p.dil_x) - i32(p.pad_x);
            acc += w * vec4<f32>(load(row, ix), load(row, ix + sx), load(row, ix + 2 * sx), load(row, ix + 3 * sx));
        }
    }
    for (var i = 0u; i < 4u; i++) {
        if (ox0 + i < p.out_w) {
            finish(n, c, oy, ox0 + i, acc[i]);
        }
    }
}
