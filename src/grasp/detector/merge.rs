//! The grasps of a multi-scale detection's passes merged into one list, in the image's pixels.

use super::super::triangle::Grasp;

/// The grasps of several scales as one list: best confidence first, each kept only when no
/// better one lies within `radius` image pixels of it, at most `top_k`.
pub fn merge_across_scales(
    mut found: Vec<(Grasp, f32)>,
    radius: f32,
    top_k: usize,
) -> Vec<(Grasp, f32)> {
    found.sort_by(|a, b| b.0.confidence.total_cmp(&a.0.confidence));
    let mut kept: Vec<(Grasp, f32)> = Vec::with_capacity(top_k);
    for (g, scale) in found {
        if kept.len() == top_k {
            break;
        }
        if kept.iter().all(|(k, _)| k.center().distance(g.center()) > radius) {
            kept.push((g, scale));
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grasp(x: f32, y: f32, confidence: f32) -> Grasp {
        Grasp::new(x, y, 0.0, 30.0, 20.0, confidence)
    }

    #[test]
    fn scales_merge_best_first_without_near_duplicates() {
        let found = vec![
            (grasp(10.0, 10.0, 0.5), 1.0),
            (grasp(12.0, 10.0, 0.9), 0.67), // the same place, better: it wins
            (grasp(80.0, 10.0, 0.7), 1.0),
            (grasp(200.0, 10.0, 0.2), 0.67),
        ];
        let merged = merge_across_scales(found.clone(), 5.0, 10);
        let got: Vec<(f32, f32)> = merged.iter().map(|(g, s)| (g.confidence, *s)).collect();
        assert_eq!(got, vec![(0.9, 0.67), (0.7, 1.0), (0.2, 0.67)]);
        assert_eq!(merge_across_scales(found, 5.0, 2).len(), 2);
    }
}
