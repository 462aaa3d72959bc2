//! The angle and width heads evaluated at chosen pixels only (native backend,
//! `HeadEvaluation::AtPeaks`) equal the dense maps at those pixels, borders and corners
//! included, for every golden model; and the detector finds the same grasps either way.
//!
//! Tolerance: 1e-4 absolute + 1e-4 relative (the same sums in another order).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use trigrasp::backend::native::NativeBackend;
use trigrasp::backend::native::NativeOptions;
use trigrasp::backend::reference::ReferenceBackend;
use trigrasp::backend::{Engine, HardwarePath, HeadEvaluation, HeadSample};
use trigrasp::model::{MapOutputs, Model};
use trigrasp::tensor::{Shape, Tensor};

fn golden_weights() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let mut found: Vec<PathBuf> = std::fs::read_dir(root)
        .unwrap()
        .filter_map(|e| Some(e.ok()?.path().join("weights.safetensors")))
        .filter(|p| p.exists())
        .collect();
    found.sort();
    found
}

/// A deterministic input in roughly normalised range.
fn input(size: usize, seed: usize) -> Tensor {
    let shape = Shape::new(1, 3, size, size);
    Tensor::from_vec(
        shape,
        (0..shape.len())
            .map(|i| (((i + seed) * 2654435761) % 2001) as f32 / 1000.0 - 1.0)
            .collect(),
    )
    .unwrap()
}

fn engine(model: &Arc<Model>, heads: HeadEvaluation) -> Engine {
    Engine::new(Arc::clone(model), NativeBackend::arc(NativeOptions::default()))
        .unwrap()
        .with_head_evaluation(heads)
}

/// One golden model's dense maps beside what the heads-at-peaks engine answers at some points.
struct AtPoints {
    weights: PathBuf,
    maps: MapOutputs,
    confidence: Tensor,
    points: Vec<(usize, usize)>,
    samples: Vec<HeadSample>,
}

/// For every golden model under `options`: the dense maps of input `seed`, and the heads-at-peaks
/// engine's confidence and heads at `points(size)`.
fn at_points(
    options: NativeOptions,
    seed: usize,
    points: impl Fn(usize) -> Vec<(usize, usize)>,
) -> Vec<AtPoints> {
    let engine = |model: &Arc<Model>, heads| {
        Engine::new(Arc::clone(model), NativeBackend::arc(options))
            .unwrap()
            .with_head_evaluation(heads)
    };
    golden_weights()
        .into_iter()
        .map(|weights| {
            let model = Arc::new(Model::load(&weights).unwrap());
            let size = model.config.input_size;
            let x = input(size, seed);
            let maps = engine(&model, HeadEvaluation::Dense).run(&x).unwrap();
            let mut sparse = engine(&model, HeadEvaluation::AtPeaks);
            let mut features = sparse.confidence(&x).unwrap();
            let points = points(size);
            let samples = features.heads_at(0, &points).unwrap();
            let confidence = features.confidence;
            AtPoints { weights, maps, confidence, points, samples }
        })
        .collect()
}

impl AtPoints {
    /// Asserts every angle logit and width at the points is `near` the dense map's value
    /// (`near(value, wanted, the map's largest magnitude or 1)`).
    fn assert_heads_near(&self, near: impl Fn(f32, f32, f32) -> bool) {
        let scale = |t: &Tensor| t.data().iter().fold(1.0f32, |m, v| m.max(v.abs()));
        let (angle_scale, width_scale) = (scale(&self.maps.angle), scale(&self.maps.width));
        let name = self.weights.display();
        assert_eq!(self.samples.len(), self.points.len());
        let k = self.maps.angle.shape().c;
        for (&(px, py), s) in self.points.iter().zip(&self.samples) {
            assert_eq!(s.angle.len(), k);
            for (c, &v) in s.angle.iter().enumerate() {
                let want = self.maps.angle.at(0, c, py, px);
                assert!(
                    near(v, want, angle_scale),
                    "{name}: angle bin {c} at ({px}, {py}): {v} vs {want}"
                );
            }
            let want = self.maps.width.at(0, 0, py, px);
            assert!(
                near(s.width, want, width_scale),
                "{name}: width at ({px}, {py}): {} vs {want}",
                s.width
            );
        }
    }
}

#[test]
fn heads_at_pixels_equal_the_dense_maps() {
    let points = |size: usize| {
        let last = size - 1;
        vec![
            (0, 0),
            (last, 0),
            (0, last),
            (last, last),
            (1, 2),
            (size / 2, size / 3),
            (last - 2, 5),
            (37 % size, 61 % size),
        ]
    };
    for c in at_points(NativeOptions::default(), 7, points) {
        let worst = c
            .confidence
            .data()
            .iter()
            .zip(c.maps.confidence.data())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-5, "{}: confidence differs by {worst}", c.weights.display());
        c.assert_heads_near(|v, want, _| (v - want).abs() <= 1e-4 + 1e-4 * want.abs());
    }
}

/// In bf16 on AMX hosts the plan keeps the decoder features as a channels-last image and the
/// heads at the peaks read their windows from it; the dense heads run channels-last too and
/// round every layer's outputs to bf16, the windows only their products' inputs. On these
/// random-weight models that moves values by up to 3% of the map's scale either way (measured
/// against f32 as well), hence a tolerance of 5% of the scale; a window read from the wrong
/// place moves them by the whole scale.
#[test]
fn heads_at_pixels_stay_near_the_dense_maps_in_bf16() {
    use trigrasp::backend::{PrecisionChoice, PrecisionError};
    let precision = match PrecisionChoice::Bf16.native() {
        Ok(p) => p,
        Err(e) => {
            assert_eq!(e, PrecisionError::NoAmx, "a host without AMX refuses bf16");
            return HardwarePath::Amx.not_run("heads at the peaks in bf16", e);
        }
    };
    let points =
        |size: usize| vec![(0, 0), (size - 1, size - 1), (size / 2, size / 3), (3, size - 2)];
    for c in at_points(NativeOptions { precision, ..NativeOptions::default() }, 11, points) {
        assert_eq!(
            c.confidence.data(),
            c.maps.confidence.data(),
            "{}: the confidence runs the same nodes",
            c.weights.display()
        );
        c.assert_heads_near(|v, want, scale| (v - want).abs() <= 0.05 * scale);
    }
}

#[test]
fn dense_engines_answer_heads_at_from_their_maps() {
    let model = Arc::new(Model::load(&golden_weights()[0]).unwrap());
    let x = input(model.config.input_size, 3);
    let maps = engine(&model, HeadEvaluation::Dense).run(&x).unwrap();
    let mut reference = Engine::new(Arc::clone(&model), Arc::new(ReferenceBackend)).unwrap();
    let s = &reference.confidence(&x).unwrap().heads_at(0, &[(4, 9)]).unwrap()[0];
    assert!((s.width - maps.width.at(0, 0, 9, 4)).abs() <= 1e-4);
    assert!((s.angle[3] - maps.angle.at(0, 3, 9, 4)).abs() <= 1e-4);
}

#[test]
fn heads_at_refuses_what_it_cannot_answer() {
    let model = Arc::new(Model::load(&golden_weights()[0]).unwrap());
    let size = model.config.input_size;
    for heads in [HeadEvaluation::AtPeaks, HeadEvaluation::Dense] {
        // Heads read before a run, or after another run, do not compile: `Features` borrows
        // the engine for the run that made it.
        let mut e = engine(&model, heads);
        let mut features = e.confidence(&input(size, 1)).unwrap();
        assert!(features.heads_at(0, &[(size, 0)]).is_err(), "{heads:?}: column past the map");
        assert!(features.heads_at(0, &[(0, size)]).is_err(), "{heads:?}: row past the map");
        assert!(features.heads_at(1, &[(0, 0)]).is_err(), "{heads:?}: batch item past the input");
        assert!(features.heads_at(0, &[(0, 0)]).is_ok(), "{heads:?}: a pixel inside");
    }
}

#[test]
fn the_detector_finds_the_same_grasps_either_way() {
    use trigrasp::grasp::{DetectOptions, DetectRequest, Detector, ImageLimits};
    let image = image::RgbImage::from_fn(160, 120, |x, y| {
        image::Rgb([(x * 3 % 256) as u8, (y * 5 % 256) as u8, ((x * y) % 251) as u8])
    });
    let options = DetectOptions { top_k: 20, min_confidence: 0.0, ..DetectOptions::default() };
    for weights in golden_weights() {
        let model = Arc::new(Model::load(&weights).unwrap());
        let detect = |heads| {
            Detector::new(engine(&model, heads), ImageLimits::default())
                .run(&DetectRequest::decoded(&image).with_options(options.clone()))
                .unwrap()
                .grasps
        };
        let (dense, peaks) = (detect(HeadEvaluation::Dense), detect(HeadEvaluation::AtPeaks));
        assert!(!dense.is_empty(), "{}: some grasp with no threshold", weights.display());
        assert_eq!(dense.len(), peaks.len());
        for (a, b) in dense.iter().zip(&peaks) {
            assert_eq!((a.x, a.y, a.confidence), (b.x, b.y, b.confidence), "{}", weights.display());
            let turn = (a.theta - b.theta).rem_euclid(std::f32::consts::TAU);
            assert!(
                turn.min(std::f32::consts::TAU - turn) < 1e-3 && (a.width - b.width).abs() < 1e-2,
                "{}: {a:?} vs {b:?}",
                weights.display()
            );
        }
    }
}
