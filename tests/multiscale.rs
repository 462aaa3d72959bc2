//! Multi-scale detection maps each pass's grasps back to the image: a grasp a detection at
//! `scales = [1, 0.67]` reports for scale s is exactly the grasp a one-scale detection of the
//! region scaled by s finds, in image pixels, with its base scaled with the region.

use std::path::Path;
use std::sync::Arc;

use trigrasp::backend::{BackendChoice, Engine};
use trigrasp::grasp::{DetectOptions, DetectRequest, Detection, Detector, Grasp, ImageLimits, Roi};
use trigrasp::model::Model;

fn fields(g: &Grasp) -> [u32; 6] {
    [g.x, g.y, g.theta, g.width, g.base, g.confidence].map(f32::to_bits)
}

#[test]
fn each_scale_s_grasps_are_those_of_the_region_scaled_by_s() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = Arc::new(Model::load(&root.join(trigrasp::args::SHIPPED_WEIGHTS)).unwrap());
    let base = model.config.base;
    let input_size = model.config.input_size as f32;
    let frame = root.join("../shared/data/cornell/unlabelled/pcd0251r.png");
    let image =
        image::open(&frame).unwrap_or_else(|e| panic!("{}: {e}", frame.display())).to_rgb8();
    let (w, h) = image.dimensions();
    let engine = Engine::new(model, BackendChoice::Cpu.open().unwrap()).unwrap();
    let mut detector = Detector::new(engine, ImageLimits::default());
    let options = DetectOptions { top_k: 10, min_confidence: 0.0, ..DetectOptions::default() };
    let request = DetectRequest::decoded(&image).with_options(options);
    let multi = detector.run(&request.clone().with_scales(vec![1.0, 0.67])).unwrap();
    assert_eq!(multi.scales.len(), multi.grasps.len(), "one scale per grasp");
    let region = Roi::centered_square(w, h);
    assert_eq!(multi.roi, region);
    for scale in [1.0f32, 0.67] {
        let scaled = if scale == 1.0 { region } else { region.scaled(scale, w, h) };
        let single: Detection = detector.run(&request.clone().with_roi(scaled)).unwrap();
        let from_scale: Vec<&Grasp> = multi
            .grasps
            .iter()
            .zip(&multi.scales)
            .filter(|(_, &s)| s == scale)
            .map(|(g, _)| g)
            .collect();
        assert!(
            !from_scale.is_empty(),
            "scale {scale} gave no grasp of the merged {}",
            multi.grasps.len()
        );
        for g in from_scale {
            assert!(
                single.grasps.iter().any(|s| fields(s) == fields(g)),
                "scale {scale}: {g:?} is not a grasp of the region {scaled:?} alone: {:?}",
                single.grasps
            );
            // In image pixels: inside that region, and the base the model's, scaled from its
            // input to the region's side.
            let inside =
                |v: f32, start: u32, len: u32| (start as f32..(start + len) as f32).contains(&v);
            assert!(
                inside(g.x, scaled.x, scaled.w) && inside(g.y, scaled.y, scaled.h),
                "{g:?} {scaled:?}"
            );
            let want = base * scaled.w as f32 / input_size;
            assert!(
                (g.base - want).abs() <= 1e-3 * want,
                "scale {scale}: base {} != {want}",
                g.base
            );
        }
    }
}
