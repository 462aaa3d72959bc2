// Resize family: bilinear resizing with PyTorch's F.interpolate(mode="bilinear") semantics for
// both align_corners settings, written at a channel offset of the output.

struct Params {
    batch: u32, channels: u32, in_h: u32, in_w: u32,
    out_h: u32, out_w: u32, out_c_total: u32, out_c_offset: u32,
    align_corners: u32, _pad0: u32, _pad1: u32, _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<elem>;
@group(0) @binding(2) var<storage, read_write> output: array<elem>;

struct Taps {
    i0: u32,
    i1: u32,
    frac: f32,
}

// Source taps of destination index `dst` along one axis.
fn taps(dst: u32, in_size: u32, out_size: u32) -> Taps {
    var src: f32;
    if (p.align_corners != 0u) {
        var scale = 0.0;
        if (out_size > 1u) {
            scale = f32(in_size - 1u) / f32(out_size - 1u);
        }
        src = scale * f32(dst);
    } else {
        let scale = f32(in_size) / f32(out_size);
        src = max(scale * (f32(dst) + 0.5) - 0.5, 0.0);
    }
    let i0 = min(u32(floor(src)), in_size - 1u);
    let i1 = min(i0 + 1u, in_size - 1u);
    return Taps(i0, i1, src - f32(i0));
}

@compute @workgroup_size(64)
fn resize_bilinear(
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
    t = t / p.out_h;
    let c = t % p.channels;
    let n = t / p.channels;
    let ty = taps(oy, p.in_h, p.out_h);
    let tx = taps(ox, p.in_w, p.out_w);
    let base = (n * p.channels + c) * p.in_h;
    let r0 = (base + ty.i0) * p.in_w;
    let r1 = (base + ty.i1) * p.in_w;
    let top = (1.0 - tx.frac) * f32(input[r0 + tx.i0]) + tx.frac * f32(input[r0 + tx.i1]);
    let bottom = (1.0 - tx.frac) * f32(input[r1 + tx.i0]) + tx.frac * f32(input[r1 + tx.i1]);
    let value = (1.0 - ty.frac) * top + ty.frac * bottom;
    output[((n * p.out_c_total + p.out_c_offset + c) * p.out_h + oy) * p.out_w + ox] = elem(value);
}
