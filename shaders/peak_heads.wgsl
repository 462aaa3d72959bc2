// Peak heads family: the angle and width heads at the peaks that shaders/peaks.wgsl found,
// written into their records of the result buffer (see there). The native backend's
// backend/native/peak_heads.rs does the same on the CPU.
//
// A map value at output pixel (x, y) is the bilinear mix of at most 2x2 head logits (the source
// taps (i0, i1, frac) of the upsampling, per row and column, in the taps tables the host made
// with ops::resize::source_taps), and each logit depends on a window of the decoder features
// (the head's receptive field). Per peak ("slot": item * k_cap + j, j < the item's count):
//
//   window_gather  copies the features' window (2 + 2 * margin rows and columns around the top
//                  left tap) into a window buffer, zero outside the map
//   window_conv    one head layer, unpadded, on the windows: bias, activation, then the
//                  positions outside the map zeroed, which is exactly the zero padding the dense
//                  layer's next layer sees; once per layer of the chain, the last one a 1x1 that
//                  leaves the 2x2 logits
//   window_mix     the bilinear mix of the 2x2 logits into the peak's record
//   map_gather     (dense heads) the values of a whole output map at the peak, into its record
//
// Slots past an item's count exit at once, so one dispatch serves any top_k up to k_cap.

struct Params {
    batch: u32, k_cap: u32, item_len: u32, record_len: u32,
    in_c: u32, in_h: u32, in_w: u32, out_c: u32,
    out_h: u32, out_w: u32, kernel_h: u32, kernel_w: u32,
    dil_y: u32, dil_x: u32, margin_y: u32, margin_x: u32,
    map_c: u32, map_h: u32, map_w: u32, activation: u32,
    record_offset: u32, blocks: u32, _pad0: u32, _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
// Per output row (column): i0, i1, frac, unused.
@group(0) @binding(1) var<storage, read> taps_y: array<vec4<f32>>;  // words
@group(0) @binding(2) var<storage, read> taps_x: array<vec4<f32>>;  // words
@group(0) @binding(3) var<storage, read_write> result: array<f32>;  // words
@group(0) @binding(4) var<storage, read> map: array<elem>;
@group(0) @binding(5) var<storage, read> window_in: array<f32>;  // words
@group(0) @binding(6) var<storage, read> weights: array<elem4>;
@group(0) @binding(7) var<storage, read> bias: array<elem>;
@group(0) @binding(8) var<storage, read_write> window_out: array<f32>;  // words

struct Peak {
    found: bool,
    item: u32,
    // Where the peak's record starts in `result`.
    record: u32,
    x: u32,
    y: u32,
}

fn peak_of(slot: u32) -> Peak {
    let item = slot / p.k_cap;
    let j = slot % p.k_cap;
    let base = item * p.item_len;
    let record = base + 1u + j * p.record_len;
    if (j >= u32(result[base])) {
        return Peak(false, item, record, 0u, 0u);
    }
    return Peak(true, item, record, u32(result[record]), u32(result[record + 1u]));
}

// The map position (row, column) of window row 0 and column 0: the top left tap, less the
// margin.
fn window_origin(peak: Peak) -> vec2<i32> {
    let y0 = i32(taps_y[peak.y].x);
    let x0 = i32(taps_x[peak.x].x);
    return vec2<i32>(y0 - i32(p.margin_y), x0 - i32(p.margin_x));
}

fn inside_map(y: i32, x: i32) -> bool {
    return y >= 0 && y < i32(p.map_h) && x >= 0 && x < i32(p.map_w);
}

fn activate(v: f32) -> f32 {
    switch p.activation {
        case 1u: { return max(v, 0.0); }
        case 2u: { return clamp(v, 0.0, 6.0); }
        default: { return v; }
    }
}

// The output window position of flat index `id`: row and column, and what is left of the index
// above them (channel or block, then slot).
struct Position {
    rest: u32,
    row: u32,
    col: u32,
}

fn position_of(id: u32) -> Position {
    let t = id / p.out_w;
    return Position(t / p.out_h, t % p.out_h, id % p.out_w);
}

@compute @workgroup_size(64)
fn window_gather(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= p.batch * p.k_cap * p.out_c * p.out_h * p.out_w) {
        return;
    }
    let at = position_of(id);
    let c = at.rest % p.out_c;
    let peak = peak_of(at.rest / p.out_c);
    if (!peak.found) {
        return;
    }
    let origin = window_origin(peak);
    let my = origin.x + i32(at.row);
    let mx = origin.y + i32(at.col);
    var v = 0.0;
    if (inside_map(my, mx)) {
        v = f32(map[((peak.item * p.map_c + c) * p.map_h + u32(my)) * p.map_w + u32(mx)]);
    }
    window_out[id] = v;
}

@compute @workgroup_size(64)
fn window_conv(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= p.batch * p.k_cap * p.blocks * p.out_h * p.out_w) {
        return;
    }
    let at = position_of(id);
    let row = at.row;
    let col = at.col;
    let block = at.rest % p.blocks;
    let slot = at.rest / p.blocks;
    let peak = peak_of(slot);
    if (!peak.found) {
        return;
    }
    let taps = p.kernel_h * p.kernel_w;
    var acc = vec4<f32>(0.0);
    for (var ic = 0u; ic < p.in_c; ic++) {
        let plane = (slot * p.in_c + ic) * p.in_h;
        let w_base = (block * p.in_c + ic) * taps;
        for (var ky = 0u; ky < p.kernel_h; ky++) {
            let at = (plane + row + ky * p.dil_y) * p.in_w + col;
            for (var kx = 0u; kx < p.kernel_w; kx++) {
                acc += vec4<f32>(weights[w_base + ky * p.kernel_w + kx]) * window_in[at + kx * p.dil_x];
            }
        }
    }
    let origin = window_origin(peak);
    let inside = inside_map(origin.x + i32(row), origin.y + i32(col));
    for (var j = 0u; j < 4u; j++) {
        let oc = block * 4u + j;
        if (oc < p.out_c) {
            var v = 0.0;
            if (inside) {
                v = activate(acc[j] + f32(bias[oc]));
            }
            window_out[((slot * p.out_c + oc) * p.out_h + row) * p.out_w + col] = v;
        }
    }
}

@compute @workgroup_size(64)
fn window_mix(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= p.batch * p.k_cap * p.in_c) {
        return;
    }
    let c = id % p.in_c;
    let slot = id / p.in_c;
    let peak = peak_of(slot);
    if (!peak.found) {
        return;
    }
    let ty = taps_y[peak.y];
    let tx = taps_x[peak.x];
    // Window rows and columns of the taps: i0 is row 0, i1 row 0 or 1.
    let r1 = u32(ty.y) - u32(ty.x);
    let c1 = u32(tx.y) - u32(tx.x);
    let plane = (slot * p.in_c + c) * p.in_h;
    let a00 = window_in[plane * p.in_w];
    let a01 = window_in[plane * p.in_w + c1];
    let a10 = window_in[(plane + r1) * p.in_w];
    let a11 = window_in[(plane + r1) * p.in_w + c1];
    let top = (1.0 - tx.z) * a00 + tx.z * a01;
    let bottom = (1.0 - tx.z) * a10 + tx.z * a11;
    result[peak.record + p.record_offset + c] = (1.0 - ty.z) * top + ty.z * bottom;
}

@compute @workgroup_size(64)
fn map_gather(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= p.batch * p.k_cap * p.map_c) {
        return;
    }
    let c = id % p.map_c;
    let peak = peak_of(id / p.map_c);
    if (!peak.found) {
        return;
    }
    let at = ((peak.item * p.map_c + c) * p.map_h + peak.y) * p.map_w + peak.x;
    result[peak.record + p.record_offset + c] = f32(map[at]);
}
