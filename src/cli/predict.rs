//! `trigrasp predict`: the grasps of one image, as a table or the service's JSON, optionally in
//! metres (with depth and a camera file) and drawn on the image.

use std::path::PathBuf;

use anyhow::{Context, Result};

use trigrasp::api::DetectionJson;
use trigrasp::args::ModelArgs;
use trigrasp::grasp::depth_roi::RoiChoice;
use trigrasp::grasp::spatial::{CameraSetup, DepthImage};
use trigrasp::grasp::{
    draw_checked, DepthInput, DetectOptions, DetectRequest, Detector, ImageLimits, OverlayStyle,
};

use super::{parse_scales_arg, Scales};

// `trigrasp predict`'s arguments (a plain comment: clap takes doc comments as help text).
#[derive(clap::Args)]
pub struct PredictArgs {
    /// The image.
    image: PathBuf,
    /// Print the JSON answer of the service instead of a table.
    #[arg(long)]
    json: bool,
    /// Most grasps to return.
    #[arg(long, default_value_t = 5)]
    top_k: usize,
    /// Smallest confidence to return, in [0, 1].
    #[arg(long, default_value_t = 0.1)]
    min_confidence: f32,
    /// Region of interest "x,y,w,h" in image pixels (default: the centred square), or
    /// "auto-depth" (with --depth: sized so the table lands at the training scale).
    #[arg(long)]
    roi: Option<RoiChoice>,
    /// Base d (distance between the two base fingers) in image pixels.
    #[arg(long)]
    base: Option<f32>,
    /// Multi-scale detection: `auto` (1,0.67) or factors of the region (e.g. 1,0.67), the
    /// network run on each, grasps merged.
    #[arg(long, default_value = "1", value_parser = parse_scales_arg)]
    scales: Scales,
    /// Depth aligned with the image: a 16-bit PNG or TIFF (units of the camera file's
    /// depth_scale, millimetres by default), a 32-bit float TIFF (metres), or raw
    /// little-endian f32 metres with --depth-size.
    #[arg(long, requires = "camera")]
    depth: Option<PathBuf>,
    /// Width and height of a raw f32 depth file, "WxH".
    #[arg(long)]
    depth_size: Option<String>,
    /// The camera and gripper as JSON: intrinsics {fx, fy, cx, cy}, depth_scale, camera_pose
    /// ({matrix} or {translation, quaternion}), gripper {base_m, opening_min_m,
    /// opening_max_m, clearance_m}.
    #[arg(long, requires = "depth")]
    camera: Option<PathBuf>,
    /// With depth: drop the grasps that fail a gripper check.
    #[arg(long)]
    reject_infeasible: bool,
    /// Write the image with the grasps drawn on it to this PNG.
    #[arg(long)]
    overlay: Option<PathBuf>,
    #[command(flatten)]
    model: ModelArgs,
}

/// Runs `trigrasp predict`.
pub fn run(args: PredictArgs) -> Result<()> {
    let PredictArgs {
        image,
        json,
        top_k,
        min_confidence,
        roi,
        base,
        scales,
        depth,
        depth_size,
        camera,
        reject_infeasible,
        overlay,
        model,
    } = args;
    let engine = model.engine()?;
    let (model_id, backend) = (engine.model().model_id.clone(), engine.backend().describe());
    let mut detector = Detector::new(engine, ImageLimits::default());
    let bytes = std::fs::read(&image).with_context(|| format!("reading {}", image.display()))?;
    let given = match roi {
        Some(RoiChoice::Given(roi)) => Some(roi),
        Some(RoiChoice::FromDepth) | None => None,
    };
    let options = DetectOptions { roi: given, top_k, min_confidence, base, scales: scales.0 };
    let spatial = match (&depth, &camera) {
        (Some(depth), Some(camera)) => {
            let setup = std::fs::read_to_string(camera)
                .with_context(|| format!("reading {}", camera.display()))?;
            let setup = CameraSetup::from_json(&setup)
                .with_context(|| format!("camera file {}", camera.display()))?;
            let raw =
                std::fs::read(depth).with_context(|| format!("reading {}", depth.display()))?;
            let depth = match &depth_size {
                Some(size) => {
                    let (w, h) = size
                        .split_once('x')
                        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
                        .context("--depth-size is WxH, e.g. 640x480")?;
                    DepthImage::from_f32_le(&raw, w, h)?
                }
                None => DepthImage::from_file_bytes(&raw, setup.depth_scale)?,
            };
            Some((depth, setup))
        }
        _ => None,
    };
    let from_depth = matches!(roi, Some(RoiChoice::FromDepth));
    if from_depth && spatial.is_none() {
        anyhow::bail!("--roi auto-depth chooses the region from depth: add --depth and --camera")
    }
    let mut request = DetectRequest::encoded(&bytes).with_options(options);
    if let Some((depth, camera)) = &spatial {
        request = request.with_depth(DepthInput {
            depth,
            camera,
            roi_from_depth: from_depth,
            reject_infeasible,
        });
    }
    request.keep_image = overlay.is_some();
    let mut detection = detector.run(&request)?;
    if let (Some(chosen), false) = (&detection.depth_roi, json) {
        println!("region from depth: {} (table at {:.3} m)", chosen.roi, chosen.table_depth_m);
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&DetectionJson::new(&detection, &model_id, &backend))?
        );
    } else {
        println!(
            "{} ({}x{}), model {model_id} on {backend}",
            image.display(),
            detection.width,
            detection.height
        );
        println!(
            "{:>4} {:>8} {:>8} {:>8} {:>8} {:>8} {:>6}",
            "rank", "x", "y", "theta°", "w", "d", "conf"
        );
        for (i, g) in detection.grasps.iter().enumerate() {
            println!(
                "{:>4} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>6.3}",
                i + 1,
                g.x,
                g.y,
                g.theta.to_degrees(),
                g.width,
                g.base,
                g.confidence
            );
        }
        let t = detection.timings;
        println!(
            "ms: decode {:.1}, preprocess {:.1}, inference {:.1}, postprocess {:.1}",
            t.decode_ms, t.preprocess_ms, t.inference_ms, t.postprocess_ms
        );
    }
    if let Some(path) = overlay {
        let mut picture = detection.image.take().context("the decoded image was not kept")?;
        let checks = detection.feasibility();
        draw_checked(&mut picture, &detection.grasps, checks.as_deref(), &OverlayStyle::default());
        picture.save(&path).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
