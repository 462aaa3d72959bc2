//! Dense 3x3 stride-1 planar f32 convolutions by Winograd's F(4x4, 3x3): 4x fewer
//! multiplications than one product per tap ([`crate::backend::native::layers::per_tap`]). The weights are transformed
//! once per layer ([`transform_weights`], `U = G g G^T`, kept in [`crate::backend::native::PackedConv`]); each
//! 4x4 block of outputs reads a 6x6 tile of the zero-padded input (`V = B^T d B`), the 36
//! transformed positions are 36 products `M = U V` (output channels x input channels times
//! input channels x tiles) and the outputs come back as `Y = A^T M A` (the matrices of Lavin
//! and Gray, interpolating at 0, +-1, +-2 and infinity). Tiles run in blocks (each block's
//! transformed tiles and products stay in L2), blocks in parallel, each block's products
//! single-threaded. Which layers run so: [`crate::backend::native::ConvStrategy::of`]; `TRIGRASP_WINOGRAD=off`
//! ([`WINOGRAD_ENV`]) keeps them per tap.
//!
//! The blocks depend only on the map's size, so each batch item (run apart by the caller) runs
//! the very blocks and products it runs alone, and equals it bit for bit. The heads' windows at
//! the peaks ([`crate::backend::native::layers::peak_heads`]) are too small for Winograd and run per tap: they equal the
//! dense maps up to f32 rounding, as before (the tests' 1e-4 tolerance).
//!
//! May import: the other kernels of `super` (GEMM, SIMD, the group input) and the runtime
//! room's scratch and parallel loops; never the layers. `transforms.rs` holds the transforms.

use crate::backend::native::kernels::group::GroupInput;
use crate::backend::native::kernels::operands::{DstBlock, GemmShape};
use crate::backend::native::kernels::sgemm::{sgemm, Parallelism, SgemmUpdate, Strided};
use crate::backend::native::runtime::scratch::{ConvScratch, ThreadScratch};
// The transforms take LANES tiles at once: one AVX-512 register of f32 per value of a tile.
use crate::backend::native::kernels::simd::{lanes_at, lanes_at_mut, LANES};
use crate::backend::native::wide_simd;
use crate::backend::native::{for_each_chunk, for_each_index};
use crate::tensor::Shape;

mod transforms;

pub(crate) use transforms::transform_weights;
use transforms::{lanewise, output_four, transform_six};

/// The environment switch: `TRIGRASP_WINOGRAD=off` runs the layers Winograd would take per tap
/// instead (for comparison).
pub const WINOGRAD_ENV: &str = "TRIGRASP_WINOGRAD";

/// Whether Winograd layers are enabled in this process (not `TRIGRASP_WINOGRAD=off`; read once).
pub fn winograd_enabled() -> bool {
    static ENABLED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ENABLED
        .get_or_init(|| !std::env::var(WINOGRAD_ENV).is_ok_and(|v| v.eq_ignore_ascii_case("off")))
}

/// Output pixels along each side of a tile.
const OUT_SIDE: usize = 4;

/// Input pixels along each side of a tile (`OUT_SIDE + 3 - 1`).
const IN_SIDE: usize = 6;

/// Transformed positions per tile (6 x 6).
const POSITIONS: usize = IN_SIDE * IN_SIDE;

/// The tile grid of a layer: `tw` tiles across and `th` down. The zero-padded input (`4 th + 2`
/// rows of `4 tw + 2`) is stored as 16 phase planes, plane `4 (y % 4) + x % 4` holding pixel
/// `(y, x)` at `(y / 4) stride + x / 4` (`stride = tw + 1`). Tile `(ty, tx)` is then slot
/// `s = ty stride + tx`, and its tap `(r, c)` is value `s + (r / 4) stride + c / 4` of plane
/// `4 (r % 4) + c % 4`: for each tap, consecutive slots read consecutive values. The slots
/// with `tx == tw` are not tiles; they are transformed and multiplied with the rest (one in
/// `tw + 1`) and dropped at the output.
#[derive(Clone, Copy)]
struct Grid {
    tw: usize,
    th: usize,
    /// Values per row of a phase plane (`tw + 1`).
    stride: usize,
    /// Values per phase plane: `th + 1` rows and the reads of the last slots past them.
    phase_plane: usize,
}

impl Grid {
    fn of(os: Shape) -> Self {
        let (th, tw) = (os.h.div_ceil(OUT_SIDE), os.w.div_ceil(OUT_SIDE));
        let stride = tw + 1;
        Grid { tw, th, stride, phase_plane: (th + 1) * stride + LANES }
    }

    /// The values of one input channel's 16 phase planes.
    fn padded_plane(self) -> usize {
        OUT_SIDE * OUT_SIDE * self.phase_plane
    }

    /// The slots: `th` rows of `stride`.
    fn slots(self) -> usize {
        self.th * self.stride
    }

    /// The values of each row of V and M: the slots, rounded up to whole chunks of lanes.
    fn width(self) -> usize {
        self.slots().next_multiple_of(LANES)
    }
}

/// A 3x3, stride-1, dilation-1 convolution of one group by F(4x4, 3x3), accumulating into
/// `dst` (`opg` planes of `os`; the caller seeds them with the bias and residual and applies
/// the activation after, as for [`crate::backend::native::layers::per_tap`]). `u` is [`transform_weights`] of the layer.
pub(crate) fn winograd(
    input: GroupInput,
    u: &[f32],
    dst: &mut [f32],
    scratch: &mut ConvScratch,
    threads: usize,
) {
    let planes = input.spec.out_per_group() * input.os.h * input.os.w;
    winograd_outputs(input, u, &mut [&mut dst[..planes]], scratch, threads);
}

/// [`winograd`] of several layers at once that read one input and differ only in their
/// outputs (the three heads' first layers): `u` is [`transform_weights`] of their weights
/// stacked output after output (`Σ opg` outputs), `dsts` each layer's output planes in that
/// order (`opg` planes of `os` each, `input.spec` the first layer's). One product per
/// position for all of them reads the transformed input once, where one per layer read it
/// once each.
pub(crate) fn winograd_outputs(
    input: GroupInput,
    u: &[f32],
    dsts: &mut [&mut [f32]],
    scratch: &mut ConvScratch,
    threads: usize,
) {
    let GroupInput { is, os, spec, .. } = input;
    let (py, px) = spec.padding;
    let ipg = spec.in_per_group();
    assert!(spec.kernel == (3, 3) && spec.stride == (1, 1) && spec.dilation == (1, 1));
    let plane = os.h * os.w;
    assert!(dsts.iter().all(|dst| dst.len().is_multiple_of(plane)));
    let opg: usize = dsts.iter().map(|dst| dst.len() / plane).sum();
    assert!(u.len() == POSITIONS * opg * ipg);
    // Tiles of the last row and column may reach past the output: the padded input is large
    // enough for whole tiles (oh + 2 <= 4 th + 2, and oh + 2 = ih + 2 py).
    let grid = Grid::of(os);
    let (slots, width) = (grid.slots(), grid.width());
    // V and M hold each channel's 36 rows together: channel c's row xi at (36 c + xi) width.
    let per_channel = POSITIONS * width;
    let layout = [grid.tw, grid.th, py, px, is.h, is.w];
    let key = scratch.tiles_key(input.image.as_ptr() as usize, (input.first_channel, ipg), layout);
    let (tiles, transform, products) = scratch.winograd_buffers(key);
    // Rows are whole cache lines; the binary's allocator starts both buffers on one
    // (`line_alloc`), so each store of 16 values fills one line.
    let v = grown(tiles, ipg * per_channel);
    let parallel = threads > 1;
    let input_channel = |(c, v_rows): (usize, &mut [f32])| {
        ThreadScratch::with(|scratch| {
            // Every channel of a layout writes the same interior: the rest stays zero.
            let mut phases = scratch.winograd_phases.borrow_mut();
            let phases = phases.for_layout(layout, grid.padded_plane());
            split_plane(input.plane(c), is.w, (py, px), grid, phases);
            input_tiles(phases, grid, v_rows);
        })
    };
    if transform {
        for_each_chunk(v, per_channel, parallel, input_channel);
    }
    let v = &*v;
    let m = grown(products, opg * per_channel);
    let products = DstBlock { ptr: m.as_mut_ptr(), row_stride: per_channel };
    let multiply = |xi: usize| {
        let products = &products;
        // SAFETY: U's matrix xi is opg x ipg (asserted length); V's rows xi of the ipg
        // channels and M's rows xi of the opg channels (slots values each, per_channel apart)
        // lie inside the buffers just sized. Each position's rows of M are its task's alone.
        unsafe {
            sgemm(
                GemmShape { m: opg, n: slots, k: ipg },
                Strided::row_major(products.ptr.add(xi * width), products.row_stride),
                Strided::row_major(u[xi * opg * ipg..].as_ptr(), ipg),
                Strided::row_major(v[xi * width..].as_ptr(), per_channel),
                SgemmUpdate::WRITE,
                Parallelism::None,
            )
        };
    };
    for_each_index(POSITIONS, parallel, multiply);
    let m = &*m;
    let output_channel = |m: &[f32], (o, out): (usize, &mut [f32])| {
        ThreadScratch::with(|scratch| {
            let mut ys = scratch.winograd_outputs.borrow_mut();
            let ys = grown(&mut ys, OUT_SIDE * OUT_SIDE * width);
            tile_outputs(&m[o * per_channel..][..per_channel], ys);
            output_rows(ys, grid, os, out);
        })
    };
    let mut first = 0;
    for dst in dsts {
        let planes = dst.len() / plane;
        let m = &m[first * per_channel..][..planes * per_channel];
        for_each_chunk(dst, plane, parallel, |(o, out)| output_channel(m, (o, out)));
        first += planes;
    }
}

/// The first `len` values of `buffer`, grown to hold them.
fn grown(buffer: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buffer.len() < len {
        buffer.resize(len, 0.0);
    }
    &mut buffer[..len]
}

wide_simd! {
    /// Copies one input plane (`width` wide) into its channel's 16 phase planes of `grid`
    /// (`planes`, zero outside the values copied), offset by `padding` (rows, columns).
    fn split_plane(src: &[f32], width: usize, padding: (usize, usize), grid: Grid, planes: &mut [f32]) => split_plane_inline
}

#[inline(always)]
fn split_plane_inline(
    src: &[f32],
    width: usize,
    (py, px): (usize, usize),
    grid: Grid,
    planes: &mut [f32],
) {
    // The source columns before the first padded column of phase 0, then whole groups of four.
    let lead = ((OUT_SIDE - px % OUT_SIDE) % OUT_SIDE).min(width);
    let start = (px + lead) / OUT_SIDE;
    let (stride, phase_plane) = (grid.stride, grid.phase_plane);
    for (y, src_row) in src.chunks(width).enumerate() {
        let (row_phase, row) = ((y + py) % OUT_SIDE, (y + py) / OUT_SIDE);
        // The padded row's four column phases: planes 4 row_phase + 0..4, row `row`.
        let mut phases = planes[OUT_SIDE * row_phase * phase_plane + row * stride..]
            .chunks_mut(phase_plane)
            .map(|plane| &mut plane[..stride]);
        let mut next = || phases.next().expect("four column phases");
        let [p0, p1, p2, p3] = [next(), next(), next(), next()];
        let (head, rest) = src_row.split_at(lead);
        for (x, &value) in head.iter().enumerate() {
            let column = x + px;
            let i = column / OUT_SIDE;
            match column % OUT_SIDE {
                1 => p1[i] = value,
                2 => p2[i] = value,
                _ => p3[i] = value,
            }
        }
        let quads = rest.chunks_exact(OUT_SIDE);
        let tail = quads.remainder();
        let count = quads.len();
        let outs = p0[start..start + count]
            .iter_mut()
            .zip(&mut p1[start..start + count])
            .zip(&mut p2[start..start + count])
            .zip(&mut p3[start..start + count]);
        for (quad, (((a, b), c), d)) in quads.zip(outs) {
            (*a, *b, *c, *d) = (quad[0], quad[1], quad[2], quad[3]);
        }
        let i = start + count;
        for (p, &value) in tail.iter().enumerate() {
            match p {
                0 => p0[i] = value,
                1 => p1[i] = value,
                _ => p2[i] = value,
            }
        }
    }
}

wide_simd! {
    /// `V = B^T d B` of every slot of one channel (its 16 phase planes `phases`) into its 36
    /// rows of V (`v_rows`, `grid.width()` values each), `LANES` slots at a time.
    fn input_tiles(phases: &[f32], grid: Grid, v_rows: &mut [f32]) => input_tiles_inline
}

#[inline(always)]
fn input_tiles_inline(phases: &[f32], grid: Grid, v_rows: &mut [f32]) {
    let width = grid.width();
    for slot in (0..width).step_by(LANES) {
        // e = d B across each row r of the tiles (e[b][r]), then B^T e down each column b.
        let mut e = [[[0.0f32; LANES]; IN_SIDE]; IN_SIDE];
        for r in 0..IN_SIDE {
            let at = |c: usize| {
                let plane = OUT_SIDE * (r % OUT_SIDE) + c % OUT_SIDE;
                lanes_at(phases, plane * grid.phase_plane + slot + r / 4 * grid.stride + c / 4)
            };
            let across = lanewise([at(0), at(1), at(2), at(3), at(4), at(5)], transform_six);
            for (column, values) in e.iter_mut().zip(across) {
                column[r] = values;
            }
        }
        for (b, column) in e.iter().enumerate() {
            for (a, values) in lanewise(column.each_ref(), transform_six).iter().enumerate() {
                *lanes_at_mut(v_rows, (IN_SIDE * a + b) * width + slot) = *values;
            }
        }
    }
}

/// Adds one output channel's `Y` (`ys`, from [`tile_outputs`]) onto its plane `out` (`os`),
/// tile row by tile row; the slots that are not tiles, and outputs past the map, are dropped.
fn output_rows(ys: &[f32], grid: Grid, os: Shape, out: &mut [f32]) {
    let width = grid.width();
    for ty in 0..grid.th {
        let oy = OUT_SIDE * ty;
        for r in 0..(os.h - oy).min(OUT_SIDE) {
            let y = |c: usize| &ys[(OUT_SIDE * r + c) * width + ty * grid.stride..][..grid.tw];
            add_row([y(0), y(1), y(2), y(3)], &mut out[(oy + r) * os.w..][..os.w]);
        }
    }
}

wide_simd! {
    /// `Y = A^T M A` of every slot of one output channel (its 36 rows of M, `m_rows`) into
    /// `ys`: output row `r`, column `c` of every slot at `(4 r + c) width`, `LANES` slots at a
    /// time.
    fn tile_outputs(m_rows: &[f32], ys: &mut [f32]) => tile_outputs_inline
}

#[inline(always)]
fn tile_outputs_inline(m_rows: &[f32], ys: &mut [f32]) {
    let width = ys.len() / (OUT_SIDE * OUT_SIDE);
    for slot in (0..width).step_by(LANES) {
        // Across each row a of M first (across[c][a]), then down each of the four columns c.
        let mut across = [[[0.0f32; LANES]; IN_SIDE]; OUT_SIDE];
        for a in 0..IN_SIDE {
            let p = |b: usize| lanes_at(m_rows, (IN_SIDE * a + b) * width + slot);
            let row = lanewise([p(0), p(1), p(2), p(3), p(4), p(5)], output_four);
            for (column, values) in across.iter_mut().zip(row) {
                column[a] = values;
            }
        }
        for (c, column) in across.iter().enumerate() {
            for (r, values) in lanewise(column.each_ref(), output_four).iter().enumerate() {
                *lanes_at_mut(ys, (OUT_SIDE * r + c) * width + slot) = *values;
            }
        }
    }
}

wide_simd! {
    /// Adds one output row of a run of tiles (`columns`: its 4 columns, a run each) onto
    /// `dst`, interleaved (tile k's column c at `4 k + c`); `dst` may end inside the last tile.
    fn add_row(columns: [&[f32]; OUT_SIDE], dst: &mut [f32]) => add_row_inline
}

#[inline(always)]
fn add_row_inline([y0, y1, y2, y3]: [&[f32]; OUT_SIDE], dst: &mut [f32]) {
    let whole = dst.len() / OUT_SIDE;
    let (quads, tail) = dst.split_at_mut(OUT_SIDE * whole);
    let columns = y0[..whole].iter().zip(&y1[..whole]).zip(&y2[..whole]).zip(&y3[..whole]);
    for (quad, (((a, b), c), d)) in quads.chunks_exact_mut(OUT_SIDE).zip(columns) {
        quad[0] += a;
        quad[1] += b;
        quad[2] += c;
        quad[3] += d;
    }
    for (c, value) in tail.iter_mut().enumerate() {
        *value += [y0, y1, y2][c][whole];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::native::kernels::epilogue::Finish;
    use crate::backend::reference::conv2d::conv2d_cpu_into;
    use crate::ops::conv2d::{Conv2dSpec, Conv2dWeights};
    use crate::ops::{Activation, ChannelOffset};
    use crate::tensor::Tensor;

    /// A deterministic value in [-1, 1) for index `i` of stream `seed`.
    fn noise(seed: u64, i: usize) -> f32 {
        let mut x = (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ seed.wrapping_mul(0xD1B5_4A32_D192_ED03);
        x ^= x >> 29;
        x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x ^= x >> 32;
        (x >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    }

    fn tensor(shape: Shape, seed: u64) -> Tensor {
        Tensor::from_vec(shape, (0..shape.len()).map(|i| noise(seed, i)).collect()).unwrap()
    }

    /// Runs `spec` on `input` by Winograd into channels `offset..` of an output of `out_c`
    /// channels, finished as `conv2d_native_into` finishes it, next to the reference.
    fn both(
        spec: &Conv2dSpec,
        input: Shape,
        residual: bool,
        (offset, out_c): (usize, usize),
        threads: usize,
    ) -> (Tensor, Tensor) {
        let seed = (input.c * 131 + input.h * 17 + input.w) as u64;
        let image = tensor(input, seed);
        let weights = Conv2dWeights {
            weight: tensor(Shape::new(spec.out_channels, spec.in_channels, 3, 3), seed + 1)
                .data()
                .to_vec(),
            bias: tensor(Shape::new(1, 1, 1, spec.out_channels), seed + 2).data().to_vec(),
        };
        let os = spec.output_shape(input).unwrap();
        let residual = residual.then(|| tensor(os, seed + 3));
        let total = Shape::new(input.n, out_c, os.h, os.w);
        let prefill = tensor(total, seed + 4);
        let mut expected = prefill.clone();
        conv2d_cpu_into(
            &image,
            &weights,
            spec,
            residual.as_ref(),
            &mut expected,
            ChannelOffset(offset),
        )
        .unwrap();
        let mut got = prefill;
        let u = transform_weights(&weights.weight, spec.out_channels, spec.in_channels);
        let mut scratch = ConvScratch::default();
        let plane = os.h * os.w;
        for item in 0..input.n {
            let one = &image.data()[item * input.c * input.h * input.w..];
            let start = total.index(item, offset, 0, 0);
            let dst = &mut got.data_mut()[start..start + os.c * plane];
            let residual =
                residual.as_ref().map(|r| &r.data()[item * os.c * plane..][..os.c * plane]);
            let finish =
                Finish { bias: &weights.bias, residual, plane, activation: spec.activation };
            finish.seed(dst);
            let group = GroupInput { image: one, is: input, os, spec, first_channel: 0 };
            winograd(group, &u, dst, &mut scratch, threads);
            finish.activate(dst);
        }
        (got, expected)
    }

    fn assert_near(what: &str, got: &Tensor, want: &Tensor) {
        assert_eq!(got.shape(), want.shape(), "{what}");
        let scale = want.data().iter().fold(1.0f32, |s, v| s.max(v.abs()));
        let worst =
            got.data().iter().zip(want.data()).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst <= 1e-5 * scale, "{what}: differs by {worst} (scale {scale})");
    }

    #[test]
    fn transformed_weights_of_a_unit_tap_are_its_g_columns() {
        // g = 1 at the centre tap only: U = G e1 e1^T G^T = outer product of G's middle column.
        let mut g = [0.0f32; 9];
        g[4] = 1.0;
        let u = transform_weights(&g, 1, 1);
        let column = [0.0, -1.0 / 6.0, 1.0 / 6.0, 1.0 / 12.0, -1.0 / 12.0, 0.0f64];
        for a in 0..IN_SIDE {
            for b in 0..IN_SIDE {
                let want = (column[a] * column[b]) as f32;
                assert_eq!(u[a * IN_SIDE + b], want, "U[{a}][{b}]");
            }
        }
    }

    #[test]
    fn winograd_equals_the_direct_convolution() {
        let cases = [
            // 1 tile, 2x2 output.
            (Conv2dSpec::new(3, 4, 3).padding(1), Shape::new(1, 3, 2, 2), false),
            // Odd sizes: the last tile row and column partial (1x1 output; 3 tiles across).
            (Conv2dSpec::new(5, 3, 3).padding(1), Shape::new(1, 5, 1, 5), false),
            (Conv2dSpec::new(7, 9, 3).padding(1), Shape::new(1, 7, 3, 6), true),
            // No padding, odd and even: 5x4 output.
            (Conv2dSpec::new(6, 5, 3), Shape::new(1, 6, 7, 6), false),
            // Padding 2 and 3: the copy starts at column phase 2 and 3 (8x10 and 9x11 outputs).
            (Conv2dSpec::new(4, 3, 3).padding(2), Shape::new(1, 4, 6, 8), true),
            (Conv2dSpec::new(4, 5, 3).padding(3), Shape::new(1, 4, 5, 7), false),
            // A wide map (51 tiles across): blocks that end mid-row.
            (Conv2dSpec::new(5, 3, 3).padding(1), Shape::new(1, 5, 3, 201), true),
            // Several blocks of tiles with a partial last one, two images.
            (
                Conv2dSpec::new(33, 17, 3).padding(1).activation(Activation::Relu),
                Shape::new(2, 33, 19, 23),
                true,
            ),
            (
                Conv2dSpec::new(10, 19, 3).padding(1).activation(Activation::Relu6),
                Shape::new(1, 10, 24, 31),
                false,
            ),
        ];
        for (spec, input, residual) in cases {
            for threads in [1, 2] {
                for (offset, extra) in [(0, 0), (2, 3)] {
                    let (got, want) =
                        both(&spec, input, residual, (offset, spec.out_channels + extra), threads);
                    assert_near(
                        &format!("{spec:?} on {input}, offset {offset}, {threads} threads"),
                        &got,
                        &want,
                    );
                }
            }
        }
    }

    #[test]
    fn a_kept_input_is_reused_within_a_run_and_forgotten_after() {
        // Two layers on input A, one on input B between them, then A rewritten for a new run.
        let spec = Conv2dSpec::new(6, 5, 3).padding(1);
        let shape = Shape::new(1, 6, 9, 13);
        let os = spec.output_shape(shape).unwrap();
        let (a, b) = (tensor(shape, 1), tensor(shape, 2));
        let weights = [tensor(Shape::new(5, 6, 3, 3), 3), tensor(Shape::new(5, 6, 3, 3), 4)];
        let u: Vec<Vec<f32>> = weights.iter().map(|w| transform_weights(w.data(), 5, 6)).collect();
        let run = |scratch: &mut ConvScratch, image: &[f32], u: &[f32]| {
            let mut dst = vec![0.0f32; os.len()];
            let group = GroupInput { image, is: shape, os, spec: &spec, first_channel: 0 };
            winograd(group, u, &mut dst, scratch, 2);
            dst
        };
        let alone = |image: &[f32], u: &[f32]| run(&mut ConvScratch::default(), image, u);
        let mut kept = ConvScratch::keeping_inputs();
        let mut input = a.data().to_vec();
        kept.next_run();
        assert_eq!(run(&mut kept, &input, &u[0]), alone(&input, &u[0]));
        assert_eq!(run(&mut kept, b.data(), &u[0]), alone(b.data(), &u[0]));
        assert_eq!(run(&mut kept, &input, &u[1]), alone(&input, &u[1]), "A's tiles, reused");
        assert!(kept
            .winograd_kept
            .iter()
            .any(|k| k.key.is_some_and(|k| k.input == input.as_ptr() as usize)));
        // Rewritten without a new run (which a plan never does), A's old tiles are what runs:
        // the proof that they were kept rather than transformed again.
        input.copy_from_slice(b.data());
        assert_eq!(run(&mut kept, &input, &u[0]), alone(a.data(), &u[0]), "kept within the run");
        kept.next_run();
        assert_eq!(run(&mut kept, &input, &u[1]), alone(b.data(), &u[1]), "a new run, new values");
    }

    #[test]
    fn a_batch_item_equals_the_item_alone_bit_for_bit() {
        // A 2-image batch on 2 threads: each image's outputs equal the image run alone on one
        // thread bit for bit (7 blocks of tiles, the last partial).
        let spec = Conv2dSpec::new(9, 8, 3).padding(1);
        let input = Shape::new(2, 9, 21, 27);
        let (batch, _) = both(&spec, input, false, (0, 8), 2);
        for item in 0..2 {
            let alone = Shape::new(1, 9, 21, 27);
            let seed = (input.c * 131 + input.h * 17 + input.w) as u64;
            let image = tensor(input, seed);
            let one = Tensor::from_vec(
                alone,
                image.data()[item * alone.len()..(item + 1) * alone.len()].to_vec(),
            )
            .unwrap();
            let weights = tensor(Shape::new(8, 9, 3, 3), seed + 1);
            let u = transform_weights(weights.data(), 8, 9);
            let os = spec.output_shape(alone).unwrap();
            let mut dst = vec![0.0f32; os.len()];
            let group =
                GroupInput { image: one.data(), is: alone, os, spec: &spec, first_channel: 0 };
            winograd(group, &u, &mut dst, &mut ConvScratch::default(), 1);
            let bias = tensor(Shape::new(1, 1, 1, 8), seed + 2);
            let want = &batch.data()[item * os.len()..(item + 1) * os.len()];
            let plane = os.h * os.w;
            for (i, (&got, &want)) in dst.iter().zip(want).enumerate() {
                assert_eq!(got + bias.data()[i / plane], want, "item {item}, value {i}");
            }
        }
    }
}
