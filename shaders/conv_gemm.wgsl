// Implicit-GEMM convolution family: an ungrouped 2-D convolution (any kernel, stride, padding
// and dilation) as the product of the im2col matrix A (M = batch x out_h x out_w output pixels
// by K = in_c x kernel_h x kernel_w taps, gathered on the fly, never stored) and the weights B
// (K by N = out_c), with the fused epilogue of conv2d.wgsl: out = act(A B + bias + residual),
// written at a channel offset of the output.
//
// A workgroup computes one TM x TN tile of the output (pixels x channels), each invocation a
// 4 x 4 register block of it (4 consecutive pixels x 4 consecutive channels). The reduction
// advances TK taps at a time: the workgroup stages the TK x TM gathered inputs and the TK x TN
// weights in workgroup memory (vec4 lanes of 4 pixels, of 4 channels), then every invocation
// runs its TK rank-1 updates from there. Tile sizes are pipeline-overridable constants, chosen
// per layer from the adapter's limits by src/backend/wgpu/tiling.rs (WG = TM/4 x TN/4, set with
// them).
//
// Weights are packed by the host K-major, padded with zeros to whole tiles:
//   [ceil(K / TK) * TK][n_quads] x vec4, lane = output channel % 4, n_quads = ceil(N / TN) * TN / 4
// so the staging of B needs no bounds checks. Values are stored as `elem`, staged as `elem4`,
// summed in f32.

override TM: u32 = 64u;
override TN: u32 = 64u;
override TK: u32 = 16u;
override WG: u32 = 256u;

struct Params {
    batch: u32, in_c: u32, in_h: u32, in_w: u32,
    out_c: u32, out_h: u32, out_w: u32, out_c_total: u32,
    out_c_offset: u32, kernel_h: u32, kernel_w: u32, stride_y: u32,
    stride_x: u32, pad_y: u32, pad_x: u32, dil_y: u32,
    dil_x: u32, pixels: u32, reduction: u32, n_quads: u32,
    m_tiles: u32, n_tiles: u32, activation: u32, has_residual: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<elem>;
@group(0) @binding(2) var<storage, read> weights: array<elem4>;
@group(0) @binding(3) var<storage, read> bias: array<elem>;
@group(0) @binding(4) var<storage, read> residual: array<elem>;
@group(0) @binding(5) var<storage, read_write> output: array<elem>;

// Staged inputs: [TK][TM / 4] x vec4 of 4 consecutive pixels.
var<workgroup> a_tile: array<elem4, TK * TM / 4u>;
// Staged weights: [TK][TN / 4] x vec4 of 4 consecutive output channels.
var<workgroup> b_tile: array<elem4, TK * TN / 4u>;

fn activate(v: f32) -> f32 {
    switch p.activation {
        case 1u: { return max(v, 0.0); }
        case 2u: { return clamp(v, 0.0, 6.0); }
        default: { return v; }
    }
}

// Where output pixel m reads: its batch item's first input value, and the input row and column
// under its tap (0, 0) (a row far outside the input for the pixels past the end of M, so that
// every tap of theirs reads zero).
struct Origin {
    item: u32,
    iy: i32,
    ix: i32,
}

fn origin(m: u32) -> Origin {
    if (m >= p.pixels) {
        return Origin(0u, -1073741824, 0);
    }
    let plane = p.out_h * p.out_w;
    let r = m % plane;
    let iy = i32((r / p.out_w) * p.stride_y) - i32(p.pad_y);
    let ix = i32((r % p.out_w) * p.stride_x) - i32(p.pad_x);
    return Origin((m / plane) * p.in_c * p.in_h * p.in_w, iy, ix);
}

// Element (m, k) of the im2col matrix, for pixel m's origin `o` and tap (ic, ky, kx) of k: the
// input there, zero in the padding.
fn gather(o: Origin, ic: u32, ky: u32, kx: u32) -> elem {
    let iy = o.iy + i32(ky * p.dil_y);
    let ix = o.ix + i32(kx * p.dil_x);
    if (iy < 0 || iy >= i32(p.in_h) || ix < 0 || ix >= i32(p.in_w)) {
        return elem(0.0);
    }
    return input[o.item + (ic * p.in_h + u32(iy)) * p.in_w + u32(ix)];
}

// Bias, residual, activation and the store of pixel m's 4 channels from oc0, skipping the
// pixels and channels past the ends.
fn finish(m: u32, oc0: u32, acc: vec4<f32>) {
    if (m >= p.pixels) {
        return;
    }
    let plane = p.out_h * p.out_w;
    let n = m / plane;
    let r = m % plane;
    for (var j = 0u; j < 4u; j++) {
        let oc = oc0 + j;
        if (oc >= p.out_c) {
            return;
        }
        var v = acc[j] + f32(bias[oc]);
        if (p.has_residual != 0u) {
            v += f32(residual[(n * p.out_c + oc) * plane + r]);
        }
        output[(n * p.out_c_total + p.out_c_offset + oc) * plane + r] = elem(activate(v));
    }
}

@compute @workgroup_size(WG)
fn conv_gemm(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    // Tiles are laid out channel tile fastest on a grid that may wrap into y; the test is
    // uniform over the workgroup, so the barriers below stay in uniform control flow.
    let tile = wg.y * nwg.x + wg.x;
    if (tile >= p.m_tiles * p.n_tiles) {
        return;
    }
    let tm4 = TM / 4u;
    let tn4 = TN / 4u;
    let m0 = (tile / p.n_tiles) * TM;
    let q0 = (tile % p.n_tiles) * tn4;
    let tx = lid % tn4;
    let ty = lid / tn4;

    // The workgroup is TM/4 x TN/4 invocations, so invocation lid stages the inputs of one
    // pixel quad (aq) in rows ak, ak + TN/4, ... of every step: their origins are fixed.
    let aq = lid % tm4;
    let ak = lid / tm4;
    let ma = m0 + aq * 4u;
    let o0 = origin(ma);
    let o1 = origin(ma + 1u);
    let o2 = origin(ma + 2u);
    let o3 = origin(ma + 3u);
    let taps = p.kernel_h * p.kernel_w;

    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    let steps = (p.reduction + TK - 1u) / TK;
    for (var s = 0u; s < steps; s++) {
        let k0 = s * TK;
        for (var r = ak; r < TK; r += tn4) {
            let k = k0 + r;
            var v = elem4(0.0);
            if (k < p.reduction) {
                let ic = k / taps;
                let tap = k % taps;
                let ky = tap / p.kernel_w;
                let kx = tap % p.kernel_w;
                v = elem4(gather(o0, ic, ky, kx), gather(o1, ic, ky, kx), gather(o2, ic, ky, kx), gather(o3, ic, ky, kx));
            }
            a_tile[r * tm4 + aq] = v;
        }
        for (var i = lid; i < TK * tn4; i += WG) {
            b_tile[i] = weights[(k0 + i / tn4) * p.n_quads + q0 + i % tn4];
        }
        workgroupBarrier();
        for (var k = 0u; k < TK; k++) {
            let a = vec4<f32>(a_tile[k * tm4 + ty]);
            let b = vec4<f32>(b_tile[k * tn4 + tx]);
            acc0 += a.x * b;
            acc1 += a.y * b;
            acc2 += a.z * b;
            acc3 += a.w * b;
        }
        workgroupBarrier();
    }
    let m = m0 + ty * 4u;
    let oc0 = (q0 + tx) * 4u;
    finish(m, oc0, acc0);
    finish(m + 1u, oc0, acc1);
    finish(m + 2u, oc0, acc2);
    finish(m + 3u, oc0, acc3);
}
