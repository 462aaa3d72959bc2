//! `trigrasp eval` against the real Cornell copy in `../shared/data/cornell` (read-only) and the
//! split files of `train/splits/`: label parsing, splits, the metric on real labels, and the
//! whole evaluation path on a few crops with a small model.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use trigrasp::backend::{BackendChoice, Engine};
use trigrasp::eval::dataset::{read_crop_labels, read_raw_labels};
use trigrasp::eval::{
    self, list_samples, score, EvalConfig, EvalSet, Event, Outcome, Sample, ScoringConfig, Split,
    SplitKind, Verdict,
};
use trigrasp::grasp::{Detector, Grasp, ImageLimits};
use trigrasp::model::graph::{ConvLayer, LayerId, LayerSource};
use trigrasp::model::{Backbone, Model, ModelConfig, ModelError, Network};
use trigrasp::ops::conv2d::{Conv2dSpec, Conv2dWeights};
use trigrasp::tensor::Shape;

const MANIFEST: &str = env!("CARGO_MANIFEST_DIR");
const GOLDEN_WEIGHTS: &str = "tests/golden/mbv2_aspp1246/weights.safetensors";

fn data() -> PathBuf {
    eval::data_root(Some(&Path::new(MANIFEST).join(eval::dataset::DEFAULT_DATA_DIR)))
        .expect("the Cornell copy")
}

fn splits() -> PathBuf {
    Path::new(MANIFEST).join(eval::dataset::DEFAULT_SPLITS_DIR)
}

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() < 1e-3
}

#[test]
#[allow(clippy::excessive_precision)] // the label file's own digits
fn crop_labels_of_a_real_file() {
    let rects = read_crop_labels(&data().join("crops224/labels/pcd0100_1.txt")).unwrap();
    assert_eq!(rects.len(), 4);
    // `3 144.099695 85.204659 183.415088 103.458426`: cls 3 is -70 degrees.
    let r = rects[0];
    assert!(
        close(r.x, (144.099695 + 183.415088) / 2.0) && close(r.y, (85.204659 + 103.458426) / 2.0)
    );
    assert!(close(r.opening, 183.415088 - 144.099695) && close(r.jaw, 103.458426 - 85.204659));
    assert!(close(r.theta, (-70f32).to_radians()));
}

#[test]
fn every_label_file_of_the_copy_parses() {
    let root = data();
    let mut empty = 0;
    for entry in std::fs::read_dir(root.join("crops224/labels")).unwrap() {
        let path = entry.unwrap().path();
        empty += usize::from(read_crop_labels(&path).unwrap_or_else(|e| panic!("{e}")).is_empty());
    }
    assert!(empty >= 2, "the README says a few label files are empty");
    let mut nan = 0;
    for entry in std::fs::read_dir(root.join("raw")).unwrap() {
        let path = entry.unwrap().path();
        if path.to_string_lossy().ends_with("cpos.txt") {
            nan += read_raw_labels(&path).unwrap_or_else(|e| panic!("{e}")).skipped_nan;
        }
    }
    assert!(nan >= 1);
}

#[test]
fn raw_labels_skip_nan_rectangles_and_read_crlf() {
    let path = data().join("raw/pcd0165cpos.txt");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(
        text.contains("\r\n") && text.contains("NaN"),
        "the sample file should show both quirks"
    );
    let labels = read_raw_labels(&path).unwrap();
    // 12 lines: three rectangles, the third with NaN corners.
    assert_eq!((labels.rectangles.len(), labels.skipped_nan), (2, 1));
    // First corners: (310, 269.716) -> (313, 301) -> (341, 298) -> (338, 266.716).
    let r = labels.rectangles[0];
    assert!(close(r.x, (310.0 + 313.0 + 341.0 + 338.0) / 4.0), "{r:?}");
    assert!(close(r.opening, 3f32.hypot(301.0 - 269.716)) && close(r.jaw, 28f32.hypot(3.0)));
    assert!(labels.rectangles.iter().all(|r| r.x.is_finite() && r.theta.is_finite()));
}

/// `objects.txt`: image id -> object id.
fn objects() -> HashMap<String, String> {
    let text = std::fs::read_to_string(data().join("objects.txt")).unwrap();
    text.lines()
        .filter_map(|l| {
            l.split_whitespace().collect::<Vec<_>>().get(..2).map(|f| (f[0].into(), f[1].into()))
        })
        .collect()
}

#[test]
fn split_files_are_disjoint_and_object_wise_means_objects() {
    let objects = objects();
    for kind in [SplitKind::Iw, SplitKind::Ow] {
        let split = Split::load(&splits(), kind).unwrap();
        assert_eq!(split.kind, kind);
        let train: HashSet<&String> = split.train.iter().collect();
        assert!(split.test.iter().all(|id| !train.contains(id)), "{kind}: an id on both sides");
        let share = split.test.len() as f64 / (split.test.len() + split.train.len()) as f64;
        assert!((0.2..0.3).contains(&share), "{kind}: test share {share}");
        if kind == SplitKind::Ow {
            let test_objects: HashSet<&String> = split.test.iter().map(|id| &objects[id]).collect();
            assert!(
                split.train.iter().all(|id| !test_objects.contains(&objects[id])),
                "an object on both sides"
            );
        }
    }
    // Asking for one kind and finding the other is an error naming the file.
    let dir = std::env::temp_dir().join(format!("trigrasp-eval-split-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("ow.json"),
        r#"{"seed": 1, "kind": "iw", "train": [], "test": ["0100"]}"#,
    )
    .unwrap();
    let err = Split::load(&dir, SplitKind::Ow).unwrap_err().to_string();
    assert!(err.contains("ow.json") && err.contains("iw split"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn test_images_belong_to_test_ids_only() {
    let split = Split::load(&splits(), SplitKind::Iw).unwrap();
    let test: HashSet<&str> = split.test.iter().map(String::as_str).collect();
    let crops = list_samples(&data(), EvalSet::Crops, &split.test).unwrap();
    assert!(crops.len() > 200, "{}", crops.len());
    assert!(crops.iter().all(|s| test.contains(s.image_id.as_str())
        && s.name.starts_with(&format!("pcd{}_", s.image_id))));
    assert!(crops.windows(2).all(|w| w[0].name < w[1].name));
    let raw = list_samples(&data(), EvalSet::Raw, &split.test).unwrap();
    assert!(
        !raw.is_empty()
            && raw.iter().all(|s| test.contains(s.image_id.as_str()) && s.labels.is_some())
    );
}

#[test]
fn metric_on_a_real_label() {
    let truths = read_crop_labels(&data().join("crops224/labels/pcd0100_1.txt")).unwrap();
    let config = ScoringConfig::with_base(40.0);
    let [t0, t1] = truths[1].to_triangles(40.0);
    let both = Verdict { triangle: true, triangle_strict: true, rectangle: true };
    assert_eq!(score(Some(&t0), &truths, &config), both);
    assert_eq!(
        score(Some(&t1), &truths, &config),
        both,
        "theta + pi is a valid three-finger grasp"
    );
    // Every rectangle of this file has the same angle: 40 degrees off misses them all.
    let turned = Grasp::new(t0.x, t0.y, t0.theta + 40f32.to_radians(), t0.width, 40.0, 1.0);
    assert_eq!(score(Some(&turned), &truths, &config), Verdict::default());
    // Same triangle, moved well away from every rectangle.
    let moved = Grasp::new(t0.x, t0.y + 100.0, t0.theta, t0.width, 40.0, 1.0);
    assert_eq!(score(Some(&moved), &truths, &config), Verdict::default());
}

/// Deterministic small weights for every layer the builder asks for (used only where the golden
/// weights are missing).
struct HashedLayers(Network);

impl LayerSource for HashedLayers {
    fn layer(&mut self, name: &str, spec: Conv2dSpec) -> Result<LayerId, ModelError> {
        if let Some(id) = self.0.find(name) {
            return Ok(id);
        }
        let gain = (2.0 / (spec.in_per_group() * spec.kernel.0 * spec.kernel.1) as f32).sqrt();
        let wave =
            |i: usize, phase: f32| ((i as f32 * 0.754_877 + phase).sin() * 43_758.547).fract();
        let phase = self.0.layers.len() as f32;
        let weight = (0..spec.weight_len()).map(|i| gain * wave(i, phase)).collect();
        let bias = (0..spec.out_channels).map(|i| 0.05 * wave(i, phase + 0.5)).collect();
        self.0.push(ConvLayer { name: name.into(), spec, weights: Conv2dWeights { weight, bias } })
    }
}

/// The golden test weights when they are there, else a small plain model with hashed weights;
/// both at a 96x96 input, so the crops are resized and the grasps mapped back.
fn small_model() -> Model {
    let golden = Path::new(MANIFEST).join(GOLDEN_WEIGHTS);
    if golden.exists() {
        return Model::load(&golden).unwrap();
    }
    let config = ModelConfig {
        backbone: Backbone::Plain { channels: [8, 16, 16, 32] },
        output_stride: 8,
        aspp_rates: vec![1, 2],
        aspp_channels: 16,
        low_level_channels: 8,
        head_channels: vec![8],
        input_size: 96,
        ..ModelConfig::default()
    };
    let mut source = HashedLayers(Network::default());
    trigrasp::model::gnac::build(&config, Shape::new(1, 3, 96, 96), &mut source).unwrap();
    Model::from_network(config, "hashed".into(), source.0).unwrap()
}

fn crop(name: &str) -> Sample {
    let root = data();
    let labels = root.join(format!("crops224/labels/{name}.txt"));
    Sample {
        name: name.into(),
        image_id: name[3..7].into(),
        image: root.join(format!("crops224/images/{name}.png")),
        labels: labels.exists().then_some(labels),
        set: EvalSet::Crops,
        depth: None,
    }
}

#[test]
fn evaluation_runs_the_detector_and_counts_add_up() {
    let backend = BackendChoice::Cpu.open().unwrap();
    let engine = Engine::new(Arc::new(small_model()), backend).unwrap();
    let mut detector = Detector::new(engine, ImageLimits::default());
    let missing =
        Sample { image: data().join("crops224/images/pcd9999_1.png"), ..crop("pcd0100_1") };
    // Two labelled crops, one with an empty label file, one whose image is missing.
    let samples = [crop("pcd0100_1"), crop("pcd0101_2"), crop("pcd1003_2"), missing];
    let config = EvalConfig { progress_every: 2, ..EvalConfig::default() };
    let (mut outcomes, mut progress) = (Vec::new(), Vec::new());
    let report = eval::evaluate(&mut detector, &samples, &config, &mut |event| match event {
        Event::Image { outcome, .. } => outcomes.push(outcome.clone()),
        Event::Progress { done, total, .. } => progress.push((done, total)),
    });
    assert_eq!(progress, [(2, 4), (4, 4)]);
    assert_eq!(report.images, 4);
    assert_eq!((report.evaluated, report.skipped, report.failed), (3, 1, 1));
    // The counts are the verdicts of the images' outcomes (this random model's scores mean
    // nothing; the shipped weights' are pinned in `the_shipped_weights_score_their_pinned_counts`).
    let verdicts: Vec<_> = outcomes
        .iter()
        .filter_map(|o| match o {
            Outcome::Scored { verdict, .. } => Some(*verdict),
            _ => None,
        })
        .collect();
    assert_eq!(verdicts.len(), 2);
    let count = |f: fn(&trigrasp::eval::Verdict) -> bool| verdicts.iter().filter(|v| f(v)).count();
    assert_eq!(report.triangle_correct, count(|v| v.triangle), "{report:?}");
    assert_eq!(report.triangle_strict_correct, count(|v| v.triangle_strict), "{report:?}");
    assert_eq!(report.rectangle_correct, count(|v| v.rectangle), "{report:?}");
    assert_eq!(outcomes[2], Outcome::Unlabelled);
    assert!(
        matches!(&outcomes[3], Outcome::Failed(why) if why.contains("pcd9999_1.png")),
        "{:?}",
        outcomes[3]
    );
    for outcome in &outcomes[..2] {
        let Outcome::Scored { grasp: Some(g), .. } = outcome else {
            panic!("no grasp: {outcome:?}")
        };
        // In crop pixels, with the model's base scaled from its 96-pixel input to the crop.
        assert!((0.0..224.0).contains(&g.x) && (0.0..224.0).contains(&g.y), "{g:?}");
        assert!(close(g.base, 40.0 * 224.0 / 96.0), "{g:?}");
    }
    assert_eq!(report.no_grasp, 0);
}

/// `trigrasp eval` with the small golden model on three test crops; `extra` flags appended.
fn eval_stdout(extra: &[&str]) -> String {
    let golden = Path::new(MANIFEST).join(GOLDEN_WEIGHTS);
    assert!(golden.exists(), "{GOLDEN_WEIGHTS} is committed");
    let out = Command::new(env!("CARGO_BIN_EXE_trigrasp"))
        .args(["eval", "--split", "ow", "--limit", "3", "--backend", "cpu", "--verbose"])
        .args(extra)
        .arg("--weights")
        .arg(&golden)
        .current_dir(MANIFEST)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    stdout
}

#[test]
fn the_command_prints_the_three_metric_lines_last_and_their_rules() {
    let stdout = eval_stdout(&[]);
    let lines: Vec<&str> = stdout.lines().collect();
    let [.., skipped, _failed, rules, triangle, strict, rectangle] = lines[..] else {
        panic!("{stdout}")
    };
    assert!(skipped.starts_with("skipped: "), "{stdout}");
    assert!(rules.starts_with("metrics: triangle = base d "), "{rules}");
    assert!(rules.contains("(the model's configured base)"), "{rules}");
    assert!(rules.contains("triangle strict = base d = each ground-truth rectangle's jaw size"));
    let mut counted = Vec::new();
    for (line, name) in
        [(triangle, "triangle"), (strict, "triangle strict"), (rectangle, "rectangle")]
    {
        let rest = line.strip_prefix(&format!("{name}: ")).unwrap_or_else(|| panic!("{line}"));
        let (pct, counts) = rest.split_once("% (").unwrap();
        let (k, n) = counts.trim_end_matches(')').split_once('/').unwrap();
        let (k, n): (usize, usize) = (k.parse().unwrap(), n.parse().unwrap());
        assert!(k <= n && n <= 3, "{line}");
        assert_eq!(pct, format!("{:.2}", if n == 0 { 0.0 } else { 100.0 * k as f64 / n as f64 }));
        counted.push(n);
    }
    // --verbose: one line per scored image (none failed here), each with the three verdicts.
    let scored =
        lines.iter().filter(|l| l.contains(" triangle=") && l.contains(" strict=")).count();
    assert_eq!(scored, counted[0]);
}

#[test]
fn base_overrides_the_configured_base_and_is_checked() {
    let stdout = eval_stdout(&["--base", "7.5"]);
    assert!(
        stdout.contains("metrics: triangle = base d 7.5 px at the network input (set by --base)")
    );
    let out = Command::new(env!("CARGO_BIN_EXE_trigrasp"))
        .args(["eval", "--split", "ow", "--limit", "1", "--base", "0"])
        .current_dir(MANIFEST)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--base must be a positive number"));
}

#[test]
fn the_roi_sweep_prints_one_row_per_window_scale() {
    let stdout = eval_stdout(&["--set", "raw", "--roi-policy", "sweep"]);
    let rows: Vec<&str> = stdout.lines().filter(|l| l.starts_with("scale ")).collect();
    let sides: Vec<&str> = rows
        .iter()
        .map(|r| r.split("(ROI ").nth(1).and_then(|s| s.split(' ').next()).unwrap())
        .collect();
    assert_eq!(sides, ["193", "225", "257", "289", "321", "385", "480"], "{stdout}");
    assert!(rows.iter().all(|r| r.contains("triangle strict ") && r.contains("rectangle ")));
    let out = Command::new(env!("CARGO_BIN_EXE_trigrasp"))
        .args(["eval", "--split", "ow", "--limit", "1", "--roi-policy", "whole"])
        .current_dir(MANIFEST)
        .output()
        .unwrap();
    assert!(!out.status.success(), "--roi-policy needs --set raw");
    assert!(String::from_utf8_lossy(&out.stderr).contains("add --set raw"));
}

/// The shipped weights' exact counts on the first IW test crops (`tests/eval_pinned.json`, the
/// same counts the PyTorch evaluator is pinned to in `train/tests`): a change of the decoder,
/// the scorer or the data reading that moves one crop's verdict fails here.
#[test]
fn the_shipped_weights_score_their_pinned_counts() {
    let pinned: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(Path::new(MANIFEST).join("tests/eval_pinned.json")).unwrap(),
    )
    .unwrap();
    let weights = Path::new(MANIFEST).join(pinned["weights"].as_str().unwrap());
    let card = trigrasp::model::WeightsFile::open(&weights).unwrap();
    assert_eq!(
        card.model_id,
        pinned["model_id"].as_str().unwrap(),
        "the shipped weights changed: redo tests/eval_pinned.json (its 'about' says how)"
    );
    let limit = pinned["limit"].as_u64().unwrap().to_string();
    let split = pinned["split"].as_str().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_trigrasp"))
        .args(["eval", "--split", split, "--limit", &limit, "--backend", "cpu"])
        .args(["--precision", "f32"])
        .arg("--weights")
        .arg(&weights)
        .current_dir(MANIFEST)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    for (name, key) in [
        ("triangle", "triangle"),
        ("triangle strict", "triangle_strict"),
        ("rectangle", "rectangle"),
    ] {
        let line = stdout
            .lines()
            .find(|l| l.starts_with(&format!("{name}: ")))
            .unwrap_or_else(|| panic!("no {name} line: {stdout}"));
        let counts = line.split_once("% (").unwrap().1.trim_end_matches(')');
        let want = &pinned[key];
        assert_eq!(counts, format!("{}/{}", want[0], want[1]), "{name}: {stdout}");
    }
}
