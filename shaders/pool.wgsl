// Pooling family: global average pooling, its broadcast back over a plane (ASPP image
// pooling), and max pooling (ResNet stem).

struct Params {
    batch: u32, channels: u32, in_h: u32, in_w: u32,
    out_h: u32, out_w: u32, out_c_total: u32, out_c_offset: u32,
    kernel: u32, stride: u32, pad: u32, _pad0: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<elem>;
@group(0) @binding(2) var<storage, read_write> output: array<elem>;

// [N, C, H, W] -> [N, C, 1, 1]: one invocation per (n, c).
@compute @workgroup_size(64)
fn global_avg_pool(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= p.batch * p.channels) {
        return;
    }
    let plane = p.in_h * p.in_w;
    let base = id * plane;
    var sum = 0.0;
    for (var i = 0u; i < plane; i++) {
        sum += f32(input[base + i]);
    }
    output[id] = elem(sum / f32(plane));
}

// [N, C, 1, 1] -> channels [offset, offset + C) of [N, C_total, H, W].
@compute @workgroup_size(64)
fn broadcast_plane(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    let plane = p.out_h * p.out_w;
    if (id >= p.batch * p.channels * plane) {
        return;
    }
    let nc = id / plane;
    let c = nc % p.channels;
    let n = nc / p.channels;
    // A copy: the value keeps its storage type.
    output[(n * p.out_c_total + p.out_c_offset + c) * plane + id % plane] = input[nc];
}

// Max pooling with a square window; padding counts as -infinity, like PyTorch.
@compute @workgroup_size(64)
fn max_pool2d(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= p.batch * p.channels * p.out_h * p.out_w) {
        return;
    }
    let ox = id % p.out_w;
    var t = id / p.out_w;
    let oy = t % p.out_h;
    let nc = t / p.out_h;
    var best = -3.4028235e38;
    for (var ky = 0u; ky < p.kernel; ky++) {
        let iy = i32(oy * p.stride + ky) - i32(p.pad);
        if (iy < 0 || iy >= i32(p.in_h)) {
            continue;
        }
        for (var kx = 0u; kx < p.kernel; kx++) {
            let ix = i32(ox * p.stride + kx) - i32(p.pad);
            if (ix < 0 || ix >= i32(p.in_w)) {
                continue;
            }
            best = max(best, f32(input[(nc * p.in_h + u32(iy)) * p.in_w + u32(ix)]));
        }
    }
    let n = nc / p.channels;
    let c = nc % p.channels;
    output[((n * p.out_c_total + p.out_c_offset + c) * p.out_h + oy) * p.out_w + ox] = elem(best);
}
