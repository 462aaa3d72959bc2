//! The surface around a grasp: a robust least-squares plane fit to deprojected depth readings
//! (unit normal towards the camera, robust spread), and the median it uses.

use super::geometry::{dot, scale, sub};

/// The unit normal (towards the camera: negative z) and the robust spread (1.4826 MAD of the
/// distances) of a plane fitted to `points`: least squares, then again without the points
/// farther than 3 spreads (and 5 mm) from the first fit. `None` under 3 points.
pub(super) fn robust_plane(points: &[[f32; 3]]) -> Option<([f32; 3], f32)> {
    let first = fit_plane(points)?;
    let spread_of = |(n, c): ([f32; 3], [f32; 3]), pts: &[[f32; 3]]| {
        1.4826 * median(pts.iter().map(|p| dot(sub(*p, c), n).abs()).collect())
    };
    let s = spread_of(first, points);
    let kept: Vec<[f32; 3]> = points
        .iter()
        .copied()
        .filter(|p| dot(sub(*p, first.1), first.0).abs() <= (3.0 * s).max(0.005))
        .collect();
    let (n, c) = fit_plane(&kept).unwrap_or(first);
    let n = if n[2] > 0.0 { scale(n, -1.0) } else { n };
    Some((n, spread_of((n, c), &kept)))
}

/// Least-squares plane: (unit normal, centroid).
fn fit_plane(points: &[[f32; 3]]) -> Option<([f32; 3], [f32; 3])> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mut c = [0f64; 3];
    points.iter().for_each(|p| (0..3).for_each(|i| c[i] += f64::from(p[i]) / n));
    let mut cov = [[0f64; 3]; 3];
    for p in points {
        let d = [f64::from(p[0]) - c[0], f64::from(p[1]) - c[1], f64::from(p[2]) - c[2]];
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] += d[i] * d[j];
            }
        }
    }
    let normal = smallest_eigenvector(cov);
    let len = normal.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !len.is_finite() || len <= 0.0 {
        return None;
    }
    Some((normal.map(|v| (v / len) as f32), c.map(|v| v as f32)))
}

/// The eigenvector of the smallest eigenvalue of a symmetric 3x3 matrix (cyclic Jacobi).
fn smallest_eigenvector(mut a: [[f64; 3]; 3]) -> [f64; 3] {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..50 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off < 1e-18 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-30 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = if theta == 0.0 {
                1.0
            } else {
                theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
            };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A <- J^T A J and V <- V J, J the rotation by (c, s) in the (p, q) plane.
            let rotate_columns = |m: &mut [[f64; 3]; 3]| {
                for row in m.iter_mut() {
                    let (mp, mq) = (row[p], row[q]);
                    row[p] = c * mp - s * mq;
                    row[q] = s * mp + c * mq;
                }
            };
            rotate_columns(&mut a);
            let (ap, aq) = (a[p], a[q]);
            for k in 0..3 {
                a[p][k] = c * ap[k] - s * aq[k];
                a[q][k] = s * ap[k] + c * aq[k];
            }
            rotate_columns(&mut v);
        }
    }
    let i = (0..3).min_by(|&i, &j| a[i][i].total_cmp(&a[j][j])).unwrap_or(2);
    [v[0][i], v[1][i], v[2][i]]
}

pub(super) fn median(mut values: Vec<f32>) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f32::total_cmp);
    let m = values.len() / 2;
    if values.len() % 2 == 1 {
        values[m]
    } else {
        0.5 * (values[m - 1] + values[m])
    }
}
