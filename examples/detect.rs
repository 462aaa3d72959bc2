//! The library in a few lines: load the shipped weights, detect the grasps of one image, print
//! them. `cargo run --example detect --locked [IMAGE]` (default `examples/scene.png`), from the
//! repository (the weights are found as `trigrasp predict` finds them).

use std::sync::Arc;

use trigrasp::args::default_weights_path;
use trigrasp::backend::{BackendChoice, Engine};
use trigrasp::grasp::{DetectOptions, DetectRequest, Detector, ImageLimits};
use trigrasp::model::Model;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args().nth(1).unwrap_or_else(|| "examples/scene.png".into());
    let model = Arc::new(Model::load(&default_weights_path())?);
    let engine = Engine::new(model, BackendChoice::Cpu.open()?)?;
    let mut detector = Detector::new(engine, ImageLimits::default());

    let bytes = std::fs::read(&path).map_err(|e| format!("reading {path}: {e}"))?;
    let options = DetectOptions { top_k: 5, min_confidence: 0.1, ..DetectOptions::default() };
    let detection = detector.run(&DetectRequest::encoded(&bytes).with_options(options))?;

    println!(
        "{path} ({}x{}): {} grasps",
        detection.width,
        detection.height,
        detection.grasps.len()
    );
    for (rank, g) in detection.grasps.iter().enumerate() {
        println!(
            "{:>2}. x {:.1}  y {:.1}  theta {:.1} deg  w {:.1}  d {:.1}  confidence {:.3}",
            rank + 1,
            g.x,
            g.y,
            g.theta.to_degrees(),
            g.width,
            g.base,
            g.confidence
        );
    }
    Ok(())
}
