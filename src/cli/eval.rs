//! `trigrasp eval`: the paper's metrics on the test images of a split, through the detector.

use std::path::PathBuf;

use anyhow::{Context, Result};

use trigrasp::args::ModelArgs;
use trigrasp::eval::{
    self, EvalConfig, EvalSet, Event as EvalEvent, Outcome, Report, RoiPolicy, Split, SplitKind,
    SWEEP_SCALES,
};
use trigrasp::grasp::{Detector, ImageLimits};

use super::{parse_scales_arg, Scales};

/// `trigrasp eval`'s arguments.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// Which split: iw (image-wise) or ow (object-wise).
    #[arg(long)]
    split: SplitKind,
    /// Cornell data folder (default: ../shared/data/cornell).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Folder of the split files iw.json and ow.json (default: train/splits).
    #[arg(long)]
    splits: Option<PathBuf>,
    /// Images: crops (crops224, the whole crop as ROI) or raw (640x480 frames, the crops' window).
    #[arg(long, default_value = "crops")]
    set: EvalSet,
    /// Evaluate only the first N images (by name).
    #[arg(long)]
    limit: Option<usize>,
    /// Print every image's grasp and verdict.
    #[arg(long)]
    verbose: bool,
    /// Base d of the triangle metric in network-input pixels (default: the model's).
    #[arg(long)]
    base: Option<f32>,
    /// Region of interest of raw frames (`--set raw`): window (the crops' 321x321 window, the
    /// training scale), whole (the detector's default: the centred square of the frame), sweep
    /// (0.6x to 1.5x of the window, one table row per scale), or depth (chosen from the frame's
    /// depth `pcdXXXXd.png` with the Kinect's nominal intrinsics so the table lands at the
    /// training scale, centred on the default square).
    #[arg(long, default_value = "window", value_parser = ["window", "whole", "sweep", "depth"])]
    roi_policy: String,
    /// Multi-scale detection: `auto` (1,0.67) or factors of the region of interest (e.g.
    /// 1,0.75,0.5), the network run on each, grasps merged.
    #[arg(long, default_value = "1", value_parser = parse_scales_arg)]
    scales: Scales,
    /// Raw frames (`--set raw`) as a camera K times as far from the table would see them (0.5
    /// to 3): image and depth shrunk by K about the principal point, depth times K, labels mapped.
    #[arg(long)]
    camera_distance: Option<f32>,
    /// Score weights whose model card says they were trained on this split's test ids (the
    /// figures then measure memory, not accuracy, and are marked so).
    #[arg(long)]
    allow_trained_on_test: bool,
    #[command(flatten)]
    model: ModelArgs,
}

/// `trigrasp eval`: the test images of a split through the detector; progress and failures on
/// stderr, the summary on stdout ending with the `triangle:` and `rectangle:` lines.
pub fn run(args: &EvalArgs) -> Result<()> {
    let (kind, set, verbose) = (args.split, args.set, args.verbose);
    let root = eval::data_root(args.data.as_deref())?;
    let split = Split::load(&eval::splits_dir(args.splits.as_deref()), kind)?;
    let mut samples = eval::list_samples(&root, set, &split.test)?;
    samples.truncate(args.limit.unwrap_or(usize::MAX));
    if let Some(base) = args.base {
        anyhow::ensure!(
            base.is_finite() && base > 0.0,
            "--base must be a positive number of pixels"
        );
    }
    let (engine, auto) = args.model.open()?;
    if let Some(auto) = auto {
        eprintln!("eval: backend auto: {}", auto.reason);
    }
    let configured_base = engine.model().config.base;
    let contaminated = match eval::held_out_splits(engine.model().card.as_ref()) {
        Some(held_out) if !held_out.iter().any(|k| k == kind.name()) => {
            let which = if held_out.is_empty() { "none".to_string() } else { held_out.join(", ") };
            anyhow::ensure!(
                args.allow_trained_on_test,
                "these weights were trained on the {kind} split's test ids (their model card holds \
                 out the test ids of: {which}), so their score there measures memory, not accuracy; \
                 evaluate the per-split weights instead, or pass --allow-trained-on-test"
            );
            eprintln!("WARNING: the weights were trained on the {kind} test ids: the figures below are not accuracy");
            true
        }
        Some(_) => false,
        None => {
            eprintln!(
                "warning: the weights' model card does not say which ids they were trained on"
            );
            false
        }
    };
    let (model_id, backend) = (engine.model().model_id.clone(), engine.backend().describe());
    let mut detector = Detector::new(engine, ImageLimits::default());
    let what = format!(
        "model {model_id} on {backend}, split {kind} (seed {}), set {set}: {} images of {} test ids",
        split.seed, samples.len(), split.test.len()
    );
    eprintln!("eval: {what}, data {}", root.display());
    anyhow::ensure!(
        set == EvalSet::Raw || args.roi_policy == "window",
        "--roi-policy {} frames raw frames: add --set raw",
        args.roi_policy
    );
    let policies: Vec<RoiPolicy> = match args.roi_policy.as_str() {
        "whole" => vec![RoiPolicy::Whole],
        "depth" => vec![RoiPolicy::Depth],
        "sweep" => SWEEP_SCALES.iter().map(|&s| RoiPolicy::Scaled(s)).collect(),
        _ => vec![RoiPolicy::Window],
    };
    let camera = match args.camera_distance {
        None => None,
        Some(k) => {
            anyhow::ensure!(
                set == EvalSet::Raw,
                "--camera-distance moves the camera of raw frames: add --set raw"
            );
            let (lo, hi) = eval::distance::DISTANCE_RANGE;
            Some(
                eval::distance::FartherCamera::new(k, &eval::CORNELL_INTRINSICS).with_context(
                    || format!("--camera-distance must be in [{lo}, {hi}], not {k}"),
                )?,
            )
        }
    };
    let start = std::time::Instant::now();
    let mut run = |raw_roi: RoiPolicy| {
        let scales = args.scales.0.clone();
        let config =
            EvalConfig { base: args.base, raw_roi, scales, camera, ..EvalConfig::default() };
        eval::evaluate(&mut detector, &samples, &config, &mut |event| match event {
            EvalEvent::Image { sample, outcome: Outcome::Failed(why) } => {
                eprintln!("{}: failed: {why}", sample.name)
            }
            EvalEvent::Image { sample, outcome: Outcome::Scored { grasp, verdict } } if verbose => {
                let mark = |ok: bool| if ok { "ok" } else { "miss" };
                let grasp = grasp.map_or("no grasp".into(), |g| {
                    format!(
                        "x={:.0} y={:.0} theta={:.1}deg w={:.1} conf={:.3}",
                        g.x,
                        g.y,
                        g.theta.to_degrees(),
                        g.width,
                        g.confidence
                    )
                });
                println!(
                    "{}: {grasp} triangle={} strict={} rectangle={}",
                    sample.name,
                    mark(verdict.triangle),
                    mark(verdict.triangle_strict),
                    mark(verdict.rectangle)
                );
            }
            EvalEvent::Image { .. } => {}
            EvalEvent::Progress { done, total, report } => eprintln!(
                "[{done}/{total}] {} triangle {}, rectangle {} ({:.1} s)",
                raw_roi.name(),
                report.triangle(),
                report.rectangle(),
                start.elapsed().as_secs_f64()
            ),
        })
    };
    let reports: Vec<(RoiPolicy, Report)> = policies.iter().map(|&p| (p, run(p))).collect();
    if policies.contains(&RoiPolicy::Depth) {
        let mut sides: Vec<u32> = samples
            .iter()
            .filter_map(|s| {
                eval::depth_roi(s, RoiPolicy::Depth.roi(640, 480), camera.as_ref()).ok()
            })
            .map(|roi| roi.w)
            .collect();
        sides.sort_unstable();
        if let (Some(first), Some(last)) = (sides.first(), sides.last()) {
            println!(
                "depth ROI side: median {} px (min {first}, max {last}) over {} frames; the window is {} px",
                sides[sides.len() / 2],
                sides.len(),
                eval::RAW_ROI.w
            );
        }
    }
    let report = reports.last().map(|(_, r)| *r).unwrap_or_default();
    let seconds = start.elapsed().as_secs_f64();
    println!(
        "{what}, {seconds:.1} s ({:.1} ms per image)",
        1e3 * seconds / report.images.max(1) as f64
    );
    if let Some(c) = &camera {
        println!(
            "camera: {} times the frames' distance (image and depth shrunk about the principal \
             point, depth times the factor, labels mapped)",
            c.factor
        );
    }
    println!("skipped: {} images without labels (not counted)", report.skipped);
    println!(
        "failed: {} images (counted wrong); no grasp: {} images (counted wrong)",
        report.failed, report.no_grasp
    );
    let base = args.base.unwrap_or(configured_base);
    let whose = if args.base.is_some() { "set by --base" } else { "the model's configured base" };
    println!(
        "metrics: triangle = base d {base} px at the network input ({whose}); triangle strict = \
         base d = each ground-truth rectangle's jaw size; rectangle = parallel-jaw IoU > 0.25 and \
         axis within 30 deg mod pi"
    );
    if contaminated {
        println!("WARNING: trained on these test ids (--allow-trained-on-test): not an accuracy");
    }
    if reports.len() > 1 {
        // One row per window scale; the frame size is that of the first sample (640x480).
        for (policy, r) in &reports {
            let RoiPolicy::Scaled(scale) = *policy else { continue };
            let side = policy.roi(640, 480).w;
            println!(
                "scale {scale:.2} (ROI {side} px): triangle {}, triangle strict {}, rectangle {}",
                r.triangle(),
                r.triangle_strict(),
                r.rectangle()
            );
        }
        return Ok(());
    }
    for line in report.metric_lines() {
        println!("{line}");
    }
    Ok(())
}
