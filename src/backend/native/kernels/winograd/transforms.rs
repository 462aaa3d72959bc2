//! Winograd's F(4x4, 3x3) transforms: the 3x3 weights to 6x6 (`G g G^T`, once per layer),
//! and the 6-point input and output transforms (`B^T d`, `A^T m`) applied lane by lane.

use super::*;

/// `G` of F(4x4, 3x3) applied to a kernel column (or row) `g`: row `a` of `G g`.
fn kernel_transform(a: usize, [g0, g1, g2]: [f64; 3]) -> f64 {
    match a {
        0 => g0 / 4.0,
        1 => -(g0 + g1 + g2) / 6.0,
        2 => -(g0 - g1 + g2) / 6.0,
        3 => g0 / 24.0 + g1 / 12.0 + g2 / 6.0,
        4 => g0 / 24.0 - g1 / 12.0 + g2 / 6.0,
        _ => g2,
    }
}

/// The weights `weight` (`opg x ipg x 3 x 3`) transformed for F(4x4, 3x3): `U = G g G^T` per
/// output and input channel (summed in f64, rounded once), laid out as 36 row-major
/// `opg x ipg` matrices, position `xi = 6 a + b` at `xi * opg * ipg`.
pub(crate) fn transform_weights(weight: &[f32], opg: usize, ipg: usize) -> Vec<f32> {
    let mut u = vec![0.0f32; POSITIONS * opg * ipg];
    for o in 0..opg {
        for c in 0..ipg {
            let g = &weight[(o * ipg + c) * 9..][..9];
            let tap = |r: usize, s: usize| f64::from(g[3 * r + s]);
            // t = G g (6 x 3), then U = t G^T (6 x 6).
            let t: [[f64; 3]; IN_SIDE] = std::array::from_fn(|a| {
                std::array::from_fn(|s| kernel_transform(a, [tap(0, s), tap(1, s), tap(2, s)]))
            });
            for (a, row) in t.into_iter().enumerate() {
                for b in 0..IN_SIDE {
                    u[(a * IN_SIDE + b) * opg * ipg + o * ipg + c] =
                        kernel_transform(b, row) as f32;
                }
            }
        }
    }
    u
}

/// `f` of each lane's six values, one from each of `rows`: lane `l` of output `i` is
/// `f([rows[0][l], .., rows[5][l]])[i]`.
#[inline(always)]
pub(super) fn lanewise<const N: usize>(
    rows: [&[f32; LANES]; IN_SIDE],
    f: impl Fn([f32; IN_SIDE]) -> [f32; N],
) -> [[f32; LANES]; N] {
    let mut out = [[0.0f32; LANES]; N];
    for lane in 0..LANES {
        let y = f(rows.map(|row| row[lane]));
        for (o, value) in out.iter_mut().zip(y) {
            o[lane] = value;
        }
    }
    out
}

/// `B^T x` of six values (B^T = [4 0 -5 0 1 0; 0 -4 -4 1 1 0; 0 4 -4 -1 1 0;
/// 0 -2 -1 2 1 0; 0 2 -1 -2 1 0; 0 4 0 -5 0 1]).
#[inline(always)]
pub(super) fn transform_six([x0, x1, x2, x3, x4, x5]: [f32; IN_SIDE]) -> [f32; IN_SIDE] {
    let (t1, t2) = (x4 - 4.0 * x2, x3 - 4.0 * x1);
    let (t3, t4) = (x4 - x2, 2.0 * (x3 - x1));
    [4.0 * x0 - 5.0 * x2 + x4, t1 + t2, t1 - t2, t3 + t4, t3 - t4, 4.0 * x1 - 5.0 * x3 + x5]
}

/// `A^T x` of six values (A^T = [1 1 1 1 1 0; 0 1 -1 2 -2 0; 0 1 1 4 4 0; 0 1 -1 8 -8 1]).
#[inline(always)]
pub(super) fn output_four([x0, x1, x2, x3, x4, x5]: [f32; IN_SIDE]) -> [f32; OUT_SIDE] {
    let (s12, d12, s34, d34) = (x1 + x2, x1 - x2, x3 + x4, x3 - x4);
    [x0 + s12 + s34, d12 + 2.0 * d34, s12 + 4.0 * s34, d12 + 8.0 * d34 + x5]
}
