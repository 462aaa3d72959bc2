//! Where the detector's inference spends its time: a profiling plan's seconds per node
//! (`PreparedPlan::profile`), summed by stage, and the nodes' names of the per-node table.

use super::report::{ModelBenchError, StageTime, PEAKS_TIMED};
use crate::backend::{spread_pixels, Backend, Engine, HeadEvaluation};
use crate::model::graph::Node;
use crate::model::{Model, Network, Plan};
use crate::tensor::{Shape, Tensor};

/// The [`PEAKS_TIMED`] pixels, spread over the map, at which the heads are timed.
fn timed_points(input: Shape) -> Vec<(usize, usize)> {
    spread_pixels(input.w, input.h, PEAKS_TIMED)
}

/// The stage a plan node belongs to in [`detector_stages`].
fn stage_name(network: &Network, node: &Node) -> String {
    match node {
        Node::Conv { layer, .. } => {
            let l = &network.layers[layer.0];
            match l.name.split('.').next().unwrap_or(&l.name) {
                "backbone" if l.spec.is_depthwise() => "backbone depthwise convs".into(),
                "heads" => "confidence head convs".into(),
                part => format!("{part} convs"),
            }
        }
        Node::Resize { .. } => "resizes".into(),
        Node::GlobalAvgPool { .. } | Node::Broadcast { .. } => "image pooling".into(),
        Node::MaxPool { .. } => "max pool".into(),
    }
}

/// The detector's inference profiled: per stage, per node, and how it was timed.
pub(super) struct Profiled {
    pub(super) stages: Vec<StageTime>,
    pub(super) nodes: Vec<StageTime>,
    pub(super) clock: String,
}

/// Runs the detector's inference `runs` times on a profiling plan of `backend` (a plan of its
/// own: profiling stays on): mean milliseconds per stage, the heads at the peaks last; and per
/// plan node that took any time. `Err`: why `backend` cannot time its nodes.
pub(super) fn detector_stages(
    model: &std::sync::Arc<Model>,
    plan: &Plan,
    backend: &std::sync::Arc<dyn Backend>,
    input: &Tensor,
    runs: usize,
) -> Result<Result<Profiled, String>, ModelBenchError> {
    let network = model.network();
    let mut engine =
        Engine::new(model.clone(), backend.clone())?.with_head_evaluation(HeadEvaluation::AtPeaks);
    let points = timed_points(input.shape());
    engine.confidence(input)?.heads_at(0, &points)?;
    let prepared = engine.prepared(input.shape())?;
    let clock = match prepared.profile_clock() {
        Ok(clock) if prepared.enable_profile() => clock,
        Ok(clock) => return Ok(Err(format!("{clock}: could not be enabled"))),
        Err(why) => return Ok(Err(why)),
    };
    let bound = prepared.traffic().map(|t| t.bound_bytes_per_node);
    let mut heads_s = 0.0;
    for _ in 0..runs {
        let mut features = engine.confidence(input)?;
        let started = std::time::Instant::now();
        features.heads_at(0, &points)?;
        heads_s += started.elapsed().as_secs_f64();
    }
    let profile = engine.prepared(input.shape())?.profile().unwrap_or(&[]).to_vec();
    let mut stages: Vec<StageTime> = Vec::new();
    let mut nodes = Vec::new();
    for (i, (node, &s)) in plan.nodes.iter().zip(&profile).enumerate() {
        let stage = stage_name(network, node);
        let ms = 1e3 * s / runs as f64;
        if ms > 0.0 {
            let bound_bytes = bound.as_ref().and_then(|b| b.get(i).copied());
            nodes.push(StageTime { stage: node_name(network, plan, node), ms, bound_bytes });
        }
        match stages.iter_mut().find(|t| t.stage == stage) {
            Some(t) => t.ms += ms,
            None if ms > 0.0 => stages.push(StageTime { stage, ms, bound_bytes: None }),
            None => {}
        }
    }
    let heads = StageTime {
        stage: format!("angle + width heads at {PEAKS_TIMED} peaks"),
        ms: 1e3 * heads_s / runs as f64,
        bound_bytes: None,
    };
    nodes.push(heads.clone());
    stages.push(heads);
    Ok(Ok(Profiled { stages, nodes, clock }))
}

/// A plan node as the per-node table names it: the layer and its input, or the op.
fn node_name(network: &Network, plan: &Plan, node: &Node) -> String {
    match node {
        Node::Conv { layer, input, .. } => {
            format!("{} on {}", network.layers[layer.0].name, plan.values[input.0])
        }
        Node::Resize { input, output, .. } => {
            format!("resize {} -> {}", plan.values[input.0], plan.values[output.0])
        }
        Node::GlobalAvgPool { input, .. } => {
            format!("global average pool of {}", plan.values[input.0])
        }
        Node::Broadcast { output, .. } => format!("broadcast into {}", plan.values[output.0]),
        Node::MaxPool { input, .. } => format!("max pool of {}", plan.values[input.0]),
    }
}
