//! The CPU twin of peak search (`ops::peaks`): softmax, separable Gaussian smoothing, local
//! maxima, greedy suppression by distance, top-k.

use crate::ops::peaks::{Peak, PeakSearch};
use crate::ops::OpError;
use crate::tensor::Tensor;

const OP: &str = "peak search";

/// The peaks of batch item `item` of `confidence_logits` (`[N, 2, H, W]`, class 1 graspable),
/// best first.
pub fn find_peaks(
    confidence_logits: &Tensor,
    item: usize,
    search: &PeakSearch,
) -> Result<Vec<Peak>, OpError> {
    search.validate()?;
    let s = confidence_logits.shape();
    if s.c != 2 {
        return Err(OpError::Shape {
            op: OP,
            detail: format!("the confidence map has {} channels, expected 2", s.c),
        });
    }
    if item >= s.n {
        return Err(OpError::Shape {
            op: OP,
            detail: format!("batch item {item} requested but the maps hold {}", s.n),
        });
    }
    let (h, w) = (s.h, s.w);
    if h == 0 || w == 0 || search.top_k == 0 {
        return Ok(Vec::new());
    }
    let prob =
        graspable_probability(confidence_logits.plane(item, 0), confidence_logits.plane(item, 1));
    let smooth = gaussian_blur(&prob, h, w, search);
    Ok(suppress(&smooth, h, w, search)
        .into_iter()
        .map(|i| Peak { x: i % w, y: i / w, confidence: smooth[i] })
        .collect())
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Softmax over two classes, class 1: `sigmoid(l1 - l0)`.
fn graspable_probability(not_graspable: &[f32], graspable: &[f32]) -> Vec<f32> {
    not_graspable.iter().zip(graspable).map(|(&l0, &l1)| sigmoid(l1 - l0)).collect()
}

/// Separable Gaussian blur of an `h x w` plane, replicating edge pixels. `sigma == 0` copies.
///
/// Each output sums its taps in kernel order, as the GPU twin does; the loops run over whole
/// lines (taps outer, pixels inner) so that they vectorise without changing that order.
fn gaussian_blur(src: &[f32], h: usize, w: usize, search: &PeakSearch) -> Vec<f32> {
    if search.sigma == 0.0 {
        return src.to_vec();
    }
    let kernel = search.gaussian_kernel();
    let r = kernel.len() / 2;
    // Rows: each row copied once inside `r` replicated edge pixels a side.
    let mut rows = vec![0.0f32; src.len()];
    let mut padded = vec![0.0f32; w + 2 * r];
    for (row, out) in src.chunks_exact(w).zip(rows.chunks_exact_mut(w)) {
        for (j, p) in padded.iter_mut().enumerate() {
            *p = row[j.saturating_sub(r).min(w - 1)];
        }
        for (t, &kv) in kernel.iter().enumerate() {
            for (o, &v) in out.iter_mut().zip(&padded[t..t + w]) {
                *o += kv * v;
            }
        }
    }
    // Columns: each output row sums whole input rows, the edge rows replicated.
    let mut out = vec![0.0f32; src.len()];
    for (y, out_row) in out.chunks_exact_mut(w).enumerate() {
        for (t, &kv) in kernel.iter().enumerate() {
            let source = (y + t).saturating_sub(r).min(h - 1);
            for (o, &v) in out_row.iter_mut().zip(&rows[source * w..][..w]) {
                *o += kv * v;
            }
        }
    }
    out
}

/// Indices of the accepted peaks, best first: local maxima (>= their 8 neighbours) at or above
/// `min_confidence`, greedily kept when at least `min_distance` from every better kept peak.
/// Kept peaks are bucketed in a grid of `min_distance` cells, so the suppression is linear in
/// the number of candidates whatever `top_k`.
fn suppress(p: &[f32], h: usize, w: usize, search: &PeakSearch) -> Vec<usize> {
    let is_local_max = |y: usize, x: usize| {
        let v = p[y * w + x];
        (y.saturating_sub(1)..(y + 2).min(h))
            .all(|yy| (x.saturating_sub(1)..(x + 2).min(w)).all(|xx| p[yy * w + xx] <= v))
    };
    let mut candidates: Vec<usize> = (0..h * w)
        .filter(|&i| p[i] >= search.min_confidence && is_local_max(i / w, i % w))
        .collect();
    // Best first; ties in raster order, so the result is deterministic.
    candidates.sort_by(|&a, &b| p[b].total_cmp(&p[a]).then(a.cmp(&b)));

    let min_d2 = search.min_distance * search.min_distance;
    // Cell side >= min_distance: a suppressor lies in the candidate's cell or a neighbour.
    let cell = search.min_distance.max(1.0);
    let cells_of = |len: usize| ((len as f32 / cell).ceil() as usize).max(1);
    let (gw, gh) = (cells_of(w), cells_of(h));
    let cell_at = |i: usize| {
        (((i % w) as f32 / cell) as usize).min(gw - 1)
            + (((i / w) as f32 / cell) as usize).min(gh - 1) * gw
    };
    let mut grid: Vec<Vec<usize>> = vec![Vec::new(); gw * gh];
    let mut kept: Vec<usize> = Vec::with_capacity(search.top_k.min(candidates.len()));
    for i in candidates {
        if kept.len() == search.top_k {
            break;
        }
        let (cx, cy) = (cell_at(i) % gw, cell_at(i) / gw);
        let far = |&j: &usize| {
            let (dy, dx) = ((i / w) as f32 - (j / w) as f32, (i % w) as f32 - (j % w) as f32);
            dx * dx + dy * dy >= min_d2
        };
        let free = (cy.saturating_sub(1)..(cy + 2).min(gh)).all(|y| {
            (cx.saturating_sub(1)..(cx + 2).min(gw)).all(|x| grid[y * gw + x].iter().all(far))
        });
        if free {
            grid[cy * gw + cx].push(i);
            kept.push(i);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Shape;

    fn search(min_distance: f32, top_k: usize) -> PeakSearch {
        PeakSearch { top_k, min_confidence: 0.2, min_distance, sigma: 0.0 }
    }

    #[test]
    fn grid_suppression_equals_brute_force() {
        // Pseudo-random peaky map; compare with a direct O(n^2) greedy suppression.
        let (h, w) = (37, 53);
        let mut state = 12345u32;
        let p: Vec<f32> = (0..h * w)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (state >> 8) as f32 / (1u32 << 24) as f32
            })
            .collect();
        for min_distance in [0.0f32, 1.0, 1.5, 2.0, 3.7, 8.0, 60.0, f32::INFINITY] {
            for top_k in [1usize, 5, 1000] {
                let got = suppress(&p, h, w, &search(min_distance, top_k));
                let mut cand = suppress(&p, h, w, &search(0.0, usize::MAX));
                cand.sort_by(|&a, &b| p[b].total_cmp(&p[a]).then(a.cmp(&b)));
                let mut want: Vec<usize> = Vec::new();
                for i in cand {
                    let d2 = |j: usize| {
                        ((i % w) as f32 - (j % w) as f32).powi(2)
                            + ((i / w) as f32 - (j / w) as f32).powi(2)
                    };
                    if want.len() < top_k
                        && want.iter().all(|&j| d2(j) >= min_distance * min_distance)
                    {
                        want.push(i);
                    }
                }
                assert_eq!(got, want, "min_distance {min_distance}, top_k {top_k}");
                assert!(!got.is_empty());
            }
        }
    }

    /// The blur as the definition reads, one pixel and one tap at a time.
    fn naive_blur(src: &[f32], h: usize, w: usize, search: &PeakSearch) -> Vec<f32> {
        let kernel = search.gaussian_kernel();
        let r = (kernel.len() / 2) as isize;
        let pass = |input: &[f32], lines: usize, len: usize, at: &dyn Fn(usize, usize) -> usize| {
            let mut out = vec![0.0f32; input.len()];
            for line in 0..lines {
                for i in 0..len {
                    let mut acc = 0.0f32;
                    for (t, &kv) in kernel.iter().enumerate() {
                        let j = (i as isize + t as isize - r).clamp(0, len as isize - 1) as usize;
                        acc += kv * input[at(line, j)];
                    }
                    out[at(line, i)] = acc;
                }
            }
            out
        };
        let rows = pass(src, h, w, &|y, x| y * w + x);
        pass(&rows, w, h, &|x, y| y * w + x)
    }

    #[test]
    fn gaussian_blur_equals_the_definition_bit_for_bit() {
        let mut state = 99u32;
        for (h, w) in [(1, 1), (1, 9), (7, 1), (5, 6), (37, 53), (80, 80)] {
            let p: Vec<f32> = (0..h * w)
                .map(|_| {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (state >> 8) as f32 / (1u32 << 24) as f32
                })
                .collect();
            // Radii below, near and far above the map's sides (edges replicated past both).
            for sigma in [0.3f32, 1.0, 2.0, 7.5, 40.0] {
                let s = PeakSearch { sigma, ..search(0.0, 1) };
                let fast = gaussian_blur(&p, h, w, &s);
                let naive = naive_blur(&p, h, w, &s);
                let same = fast.iter().zip(&naive).all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "{h}x{w}, sigma {sigma}");
            }
        }
    }

    #[test]
    fn gaussian_blur_preserves_constant_and_mass_centre() {
        let s = |sigma| PeakSearch { sigma, ..search(0.0, 1) };
        let c = gaussian_blur(&[0.7; 35], 5, 7, &s(1.5));
        assert!(c.iter().all(|v| (v - 0.7).abs() < 1e-6));
        let mut delta = vec![0.0f32; 21 * 21];
        delta[10 * 21 + 10] = 1.0;
        let b = gaussian_blur(&delta, 21, 21, &s(2.0));
        assert!((b.iter().sum::<f32>() - 1.0).abs() < 1e-4);
        assert!(b[10 * 21 + 10] > b[10 * 21 + 11] && b[10 * 21 + 11] > b[10 * 21 + 12]);
        assert!((b[10 * 21 + 11] - b[11 * 21 + 10]).abs() < 1e-7, "isotropic");
        // 1-D Gaussian with sigma 2: ratio of neighbour to centre is exp(-1/8) per axis.
        assert!((b[10 * 21 + 11] / b[10 * 21 + 10] - (-1.0f32 / 8.0).exp()).abs() < 1e-4);
    }

    #[test]
    fn wrong_maps_are_errors_not_panics() {
        let s = search(1.0, 5);
        assert!(find_peaks(&Tensor::zeros(Shape::new(1, 3, 4, 4)), 0, &s).is_err());
        assert!(find_peaks(&Tensor::zeros(Shape::new(1, 2, 4, 4)), 1, &s).is_err());
        let bad = PeakSearch { sigma: f32::NAN, ..s };
        assert!(find_peaks(&Tensor::zeros(Shape::new(1, 2, 4, 4)), 0, &bad).is_err());
    }
}
