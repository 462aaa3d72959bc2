//! Every convolution of a plan timed alone on a backend's kernels (`Backend::conv_layer_run`),
//! with its multiply-accumulates, summed per network part.

use super::report::{ConvLayers, GemmPeak, LayerGroup, LayerTiming, ModelBenchError};
use crate::backend::{Backend, ConvLayerInput};
use crate::bench::{filled, gflops, Spread};
use crate::model::graph::Node;
use crate::model::{Model, Plan};
use crate::tensor::Tensor;

/// Times every convolution of `plan` alone on `backend`'s kernels; `None` where the backend
/// runs layers only as a whole plan.
pub(super) fn conv_layers(
    model: &Model,
    plan: &Plan,
    backend: &dyn Backend,
    runs: usize,
    peak: Option<&GemmPeak>,
) -> Result<Option<ConvLayers>, ModelBenchError> {
    let network = model.network();
    let mut layers = Vec::new();
    let mut groups: Vec<LayerGroup> = Vec::new();
    for node in &plan.nodes {
        let Node::Conv { layer, input, residual, output, offset } = node else { continue };
        let l = &network.layers[layer.0];
        let x = filled(plan.values[input.0]);
        let input_shape = x.shape();
        let tensors = ConvLayerInput {
            input: x,
            residual: residual.map(|r| filled(plan.values[r.0])),
            output: Tensor::zeros(plan.values[output.0]),
            offset: *offset,
        };
        let Some(mut call) = backend.conv_layer_run(l, tensors) else { return Ok(None) };
        call()?; // grows the scratch
        let median_ms = Spread::measure(runs, &mut call)?.median_ms;
        let macs = l.spec.macs(input_shape)?;
        let part = l.name.split('.').next().unwrap_or(&l.name);
        match groups.iter_mut().find(|g| g.name == part) {
            Some(g) => {
                g.layers += 1;
                g.macs += macs;
                g.ms += median_ms;
            }
            None => groups.push(LayerGroup {
                name: part.to_owned(),
                layers: 1,
                macs,
                ms: median_ms,
                gflops: 0.0,
            }),
        }
        layers.push(LayerTiming { name: l.name.clone(), macs, median_ms });
    }
    for g in &mut groups {
        g.gflops = gflops(2 * g.macs, g.ms);
    }
    let total_ms = groups.iter().map(|g| g.ms).sum();
    let total = gflops(2 * groups.iter().map(|g| g.macs).sum::<u64>(), total_ms);
    Ok(Some(ConvLayers {
        total_ms,
        gflops: total,
        share_of_gemm_peak: peak.map(|p| total / p.gflops),
        groups,
        layers,
    }))
}
