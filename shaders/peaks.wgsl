// Peak search family (ops::peaks on the device; the CPU twin is backend/reference/peaks.rs):
// from the confidence logits [N, 2, H, W] of every batch item, the graspable probability
// softmax(logits)[1], a separable Gaussian smoothing with replicated edges, the local maxima
// (>= their 8 neighbours) at or above min_confidence, then greedy suppression by distance and
// top-k. Four kernels, recorded in this order:
//
//   peak_blur_rows   probability and the horizontal pass (also zeroes the candidate counters)
//   peak_blur_cols   the vertical pass: the smoothed map
//   peak_candidates  the local-maximum test; each maximum appends its raster index to its item's
//                    candidate list (an atomic counter; the list holds H * W entries, the most a
//                    map can have: a constant map makes every pixel a maximum)
//   peak_select      one workgroup per item: rounds of a parallel argmax over the candidates
//                    (ties to the lower raster index), each round's winner kept and every
//                    candidate within min_distance of it dropped, until top_k are kept or none
//                    is left. The best remaining candidate is always the next one the twin's
//                    greedy scan in sorted order keeps, so the peaks are the same.
//
// The result buffer holds, per item, `item_len` f32 words: the number of peaks found, then one
// record of `record_len` words per peak: x, y, smoothed probability, then the heads' values
// (written by shaders/peak_heads.wgsl). `Search` is written per call, the rest per plan.

struct Params {
    batch: u32, height: u32, width: u32, item_len: u32,
    record_len: u32, _pad0: u32, _pad1: u32, _pad2: u32,
}

// Taps of the widest kernel (sigma = ops::peaks::MAX_SIGMA: 2 * 300 + 1 = 601), 4 per vec4.
const MAX_TAP_VEC4S: u32 = 151u;
// A candidate slot dropped by the selection, and "no candidate" in the argmax.
const NONE: u32 = 0xffffffffu;

struct Search {
    top_k: u32,
    radius: u32,
    min_confidence: f32,
    min_distance2: f32,
    weights: array<vec4<f32>, MAX_TAP_VEC4S>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<uniform> search: Search;
@group(0) @binding(2) var<storage, read> logits: array<elem>;
@group(0) @binding(3) var<storage, read_write> rows: array<f32>;  // words
@group(0) @binding(4) var<storage, read_write> smoothed: array<f32>;  // words
@group(0) @binding(5) var<storage, read_write> counters: array<atomic<u32>>;  // words
@group(0) @binding(6) var<storage, read_write> candidates: array<u32>;  // words
@group(0) @binding(7) var<storage, read_write> result: array<f32>;  // words

fn weight(t: u32) -> f32 {
    return search.weights[t / 4u][t % 4u];
}

// sigmoid(l1 - l0), as the twin computes it. The difference is floored at -87 so that exp
// stays finite (WGSL does not promise infinities): this changes only probabilities below
// 1.7e-38.
fn graspable(n: u32, y: u32, x: u32) -> f32 {
    let plane = p.height * p.width;
    let i = n * 2u * plane + y * p.width + x;
    let d = max(f32(logits[i + plane]) - f32(logits[i]), -87.0);
    return 1.0 / (1.0 + exp(-d));
}

// A pixel of the maps: batch item, row, column (`id` below batch * height * width).
struct Pixel {
    n: u32,
    y: u32,
    x: u32,
}

fn pixel_of(id: u32) -> Pixel {
    return Pixel(id / (p.height * p.width), (id / p.width) % p.height, id % p.width);
}

fn pixels() -> u32 {
    return p.batch * p.height * p.width;
}

@compute @workgroup_size(64)
fn peak_blur_rows(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= pixels()) {
        return;
    }
    if (id < p.batch) {
        atomicStore(&counters[id], 0u);
    }
    let px = pixel_of(id);
    let r = i32(search.radius);
    var acc = 0.0;
    for (var t = 0; t <= 2 * r; t++) {
        let j = clamp(i32(px.x) + t - r, 0, i32(p.width) - 1);
        acc += weight(u32(t)) * graspable(px.n, px.y, u32(j));
    }
    rows[id] = acc;
}

@compute @workgroup_size(64)
fn peak_blur_cols(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= pixels()) {
        return;
    }
    let px = pixel_of(id);
    let base = px.n * p.height * p.width;
    let r = i32(search.radius);
    var acc = 0.0;
    for (var t = 0; t <= 2 * r; t++) {
        let j = clamp(i32(px.y) + t - r, 0, i32(p.height) - 1);
        acc += weight(u32(t)) * rows[base + u32(j) * p.width + px.x];
    }
    smoothed[id] = acc;
}

@compute @workgroup_size(64)
fn peak_candidates(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = flat_id(wg, nwg, lid);
    if (id >= pixels()) {
        return;
    }
    let v = smoothed[id];
    if (!(v >= search.min_confidence)) {
        return;
    }
    let px = pixel_of(id);
    let plane = p.height * p.width;
    for (var dy = -1; dy <= 1; dy++) {
        for (var dx = -1; dx <= 1; dx++) {
            let yy = i32(px.y) + dy;
            let xx = i32(px.x) + dx;
            if (yy < 0 || yy >= i32(p.height) || xx < 0 || xx >= i32(p.width)) {
                continue;
            }
            if (smoothed[px.n * plane + u32(yy) * p.width + u32(xx)] > v) {
                return;
            }
        }
    }
    let slot = atomicAdd(&counters[px.n], 1u);
    candidates[px.n * plane + slot] = id % plane;
}

var<workgroup> best_value: array<f32, WORKGROUP_SIZE>;
var<workgroup> best_index: array<u32, WORKGROUP_SIZE>;
var<workgroup> shared_count: u32;
var<workgroup> chosen: u32;

// Whether candidate (value a, raster index ia) ranks before (b, ib): higher value, then lower
// index; NONE ranks last.
fn before(a: f32, ia: u32, b: f32, ib: u32) -> bool {
    if (ia == NONE) {
        return false;
    }
    return ib == NONE || a > b || (a == b && ia < ib);
}

// One workgroup per batch item (the workgroup's flat index), so that the item, the candidate
// count and every round's winner are uniform across it (its barriers need that).
@compute @workgroup_size(64)
fn peak_select(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let item = wg.y * nwg.x + wg.x;
    if (item >= p.batch) {
        return;
    }
    let plane = p.height * p.width;
    let list = item * plane;
    if (lid == 0u) {
        shared_count = atomicLoad(&counters[item]);
    }
    let count = workgroupUniformLoad(&shared_count);
    let out = item * p.item_len;
    var kept = 0u;
    var last = NONE;
    loop {
        if (kept >= search.top_k) {
            break;
        }
        // Drop what the last winner suppresses (and the winner itself), and find the best of
        // the rest.
        var value = 0.0;
        var index = NONE;
        for (var i = lid; i < count; i += WORKGROUP_SIZE) {
            let c = candidates[list + i];
            if (c == NONE) {
                continue;
            }
            if (last != NONE) {
                let dx = f32(c % p.width) - f32(last % p.width);
                let dy = f32(c / p.width) - f32(last / p.width);
                if (c == last || dx * dx + dy * dy < search.min_distance2) {
                    candidates[list + i] = NONE;
                    continue;
                }
            }
            let v = smoothed[list + c];
            if (before(v, c, value, index)) {
                value = v;
                index = c;
            }
        }
        best_value[lid] = value;
        best_index[lid] = index;
        workgroupBarrier();
        for (var s = WORKGROUP_SIZE / 2u; s > 0u; s >>= 1u) {
            if (lid < s && before(best_value[lid + s], best_index[lid + s], best_value[lid], best_index[lid])) {
                best_value[lid] = best_value[lid + s];
                best_index[lid] = best_index[lid + s];
            }
            workgroupBarrier();
        }
        if (lid == 0u) {
            chosen = best_index[0];
        }
        let c = workgroupUniformLoad(&chosen);
        if (c == NONE) {
            break;
        }
        if (lid == 0u) {
            let at = out + 1u + kept * p.record_len;
            result[at] = f32(c % p.width);
            result[at + 1u] = f32(c / p.width);
            result[at + 2u] = best_value[0];
        }
        last = c;
        kept += 1u;
    }
    if (lid == 0u) {
        result[out] = f32(kept);
    }
}
