//! The detector's path on wgpu ([`super::plan::GpuPlan`]'s `grasp_points`): the network
//! without the dense angle and width heads, the peak search (`ops::peaks`, `peak_select`
//! writing each item's peaks into a small result buffer) and the angle and width heads at those
//! peaks (`ops::peak_heads`), all in the plan's one compute pass; then one copy of the result
//! buffer's used words into one small read-back buffer (the count, and per peak its pixel,
//! smoothed probability, angle logits and width: `4 + k + 1` words), one submit, one map.
//!
//! What does not depend on the request (the search's smoothing and candidate buffers, the heads'
//! weights) is made with the plan; the result buffer, the selection and the heads' windows are
//! sized for the largest `top_k` seen (a [`Stage`]), remade when a larger one arrives or the
//! head evaluation changes. Under [`HeadEvaluation::Dense`] the heads run densely and their
//! maps are read at the peaks on the device (still one small read-back).

use std::ops::Range;

use super::ops::conv2d::GpuConv2dWeights;
use super::ops::peak_heads::GpuPeakHeads;
use super::ops::peaks::{GpuPeakSearch, PeakRecords};
use super::weights::GpuWeights;
use super::{zeroed_words, GpuContext, GpuTensor, PreparedDispatch, WordReadback};
use crate::backend::{BackendError, GraspPoint, GraspPoints, HeadEvaluation, HeadSample};
use crate::model::graph::{HeadChain, Plan, ValueId};
use crate::ops::peaks::PeakSearch;
use crate::ops::resize::ResizeSpec;

/// The largest `top_k` searched on the device; above it the plan searches on the host (the
/// selection's rounds and the heads' windows grow with `top_k`; the detector asks for at most
/// `grasp::MAX_TOP_K`).
pub const MAX_DEVICE_TOP_K: usize = 256;

/// One head (angle or width) as the detector's path runs it.
struct Head {
    /// Its plan nodes, skipped when it runs at the peaks.
    nodes: Range<usize>,
    /// Its convolutions, in order.
    layers: Vec<GpuConv2dWeights>,
    upsample: ResizeSpec,
    /// Its whole output map, read at the peaks under dense evaluation.
    map: ValueId,
}

/// The request-sized part: result buffer and the dispatches writing into it.
struct Stage {
    records: PeakRecords,
    heads: HeadEvaluation,
    result: wgpu::Buffer,
    readback: WordReadback,
    select: PreparedDispatch,
    head_dispatches: [GpuPeakHeads; 2],
}

/// The detector's path of one plan.
pub(super) struct DetectPath {
    features: ValueId,
    /// Angle, then width.
    heads: [Head; 2],
    /// Angle logits per record (then the width).
    angle_bins: usize,
    search: GpuPeakSearch,
    stage: Option<Stage>,
}

impl DetectPath {
    /// Prepares the path of `plan`, whose `values` the plan allocated.
    pub fn new(
        ctx: &GpuContext,
        weights: &GpuWeights,
        plan: &Plan,
        values: &[GpuTensor],
    ) -> Result<Self, BackendError> {
        let head = |chain: &HeadChain, map: ValueId| Head {
            nodes: chain.nodes.clone(),
            layers: chain.layers.iter().map(|l| weights.layer(*l).clone()).collect(),
            upsample: chain.upsample,
            map,
        };
        let (h, o) = (&plan.heads, plan.outputs);
        let confidence = &values[o.confidence.0];
        for map in [o.angle, o.width] {
            let s = plan.values[map.0];
            if (s.n, s.h, s.w) != (confidence.shape.n, confidence.shape.h, confidence.shape.w) {
                return Err(BackendError::Internal(format!(
                    "a head map {s} is not the size of the confidence map {}",
                    confidence.shape
                )));
            }
        }
        if plan.values[o.width.0].c != 1 {
            return Err(BackendError::Internal("the width map has more than one channel".into()));
        }
        Ok(Self {
            features: h.features,
            heads: [head(&h.angle, o.angle), head(&h.width, o.width)],
            angle_bins: plan.values[o.angle.0].c,
            search: GpuPeakSearch::new(ctx, confidence)?,
            stage: None,
        })
    }

    /// The `top_k` the device searches for `search`, or `None` where the host must.
    pub fn device_top_k(&self, search: &PeakSearch) -> Result<Option<usize>, BackendError> {
        search.validate()?;
        // More than every pixel finds no more peaks.
        let top_k = search.top_k.min(self.search.shape().plane());
        Ok((top_k <= MAX_DEVICE_TOP_K).then_some(top_k))
    }

    /// Whether plan node `node` is left out of the network under `heads`.
    pub fn skips(&self, node: usize, heads: HeadEvaluation) -> bool {
        heads == HeadEvaluation::AtPeaks && self.heads.iter().any(|h| h.nodes.contains(&node))
    }

    /// Readies the path for a search of `top_k` peaks (from [`Self::device_top_k`]) with
    /// `heads`: grows the stage where needed and writes the search's settings.
    pub fn prepare(
        &mut self,
        ctx: &GpuContext,
        values: &[GpuTensor],
        search: &PeakSearch,
        top_k: usize,
        heads: HeadEvaluation,
    ) -> Result<(), BackendError> {
        let fits =
            self.stage.as_ref().is_some_and(|s| s.heads == heads && s.records.k_cap >= top_k);
        if !fits {
            let k_cap = self.stage.as_ref().map_or(1, |s| s.records.k_cap).max(top_k).max(1);
            self.stage = None;
            self.stage = Some(self.stage(ctx, values, k_cap, heads)?);
        }
        self.search.write_search(ctx, search, top_k)?;
        Ok(())
    }

    fn stage(
        &self,
        ctx: &GpuContext,
        values: &[GpuTensor],
        k_cap: usize,
        heads: HeadEvaluation,
    ) -> Result<Stage, BackendError> {
        let records =
            PeakRecords { batch: self.search.shape().n, k_cap, head_values: self.angle_bins + 1 };
        let result = zeroed_words(ctx, "peak records", records.words())?;
        let select = self.search.select(ctx, records, &result)?;
        let offsets = [0, self.angle_bins];
        let head_dispatch = |i: usize| -> Result<GpuPeakHeads, BackendError> {
            let head = &self.heads[i];
            Ok(match heads {
                HeadEvaluation::AtPeaks => {
                    let layers: Vec<&GpuConv2dWeights> = head.layers.iter().collect();
                    GpuPeakHeads::at_peaks(
                        ctx,
                        &layers,
                        &values[self.features.0],
                        &head.upsample,
                        records,
                        offsets[i],
                        &result,
                    )?
                }
                HeadEvaluation::Dense => {
                    GpuPeakHeads::from_map(ctx, &values[head.map.0], records, offsets[i], &result)?
                }
            })
        };
        let head_dispatches = [head_dispatch(0)?, head_dispatch(1)?];
        let readback = WordReadback::new(ctx, records.words());
        Ok(Stage { records, heads, result, readback, select, head_dispatches })
    }

    fn ready(&self) -> Result<&Stage, BackendError> {
        self.stage
            .as_ref()
            .ok_or_else(|| BackendError::Internal("the peak search is not prepared".into()))
    }

    /// Records the peak search and the heads at the peaks, after the network.
    pub fn record(&self, pass: &mut wgpu::ComputePass<'_>) -> Result<(), BackendError> {
        let stage = self.ready()?;
        self.search.record(pass);
        stage.select.record(pass);
        for h in &stage.head_dispatches {
            h.record(pass);
        }
        Ok(())
    }

    /// The dispatches one detector pass records: the network's nodes but the ones it skips
    /// under `heads`, then the search, the selection and the heads at the peaks; `None` before
    /// the first call prepared the request-sized part.
    pub fn dispatches(&self, network_nodes: usize) -> Option<usize> {
        let stage = self.stage.as_ref()?;
        let skipped = (0..network_nodes).filter(|&n| self.skips(n, stage.heads)).count();
        let heads: usize = stage.head_dispatches.iter().map(GpuPeakHeads::dispatch_count).sum();
        Some(network_nodes - skipped + self.search.dispatch_count() + 1 + heads)
    }

    /// Records the copy of what a search of `top_k` peaks wrote to the read-back buffer; the
    /// bytes it copies.
    pub fn record_copy(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        top_k: usize,
    ) -> Result<u64, BackendError> {
        let stage = self.ready()?;
        let words = stage.records.words_for(top_k);
        stage.readback.record_copy(encoder, &stage.result, words)?;
        Ok(words as u64 * 4)
    }

    /// Waits for the submission and reads every item's grasp points.
    pub fn read(&self, ctx: &GpuContext, top_k: usize) -> Result<GraspPoints, BackendError> {
        let stage = self.ready()?;
        let words = stage.readback.read(ctx, stage.records.words_for(top_k))?;
        let a = self.angle_bins;
        let items = stage
            .records
            .parse(&words, top_k)?
            .into_iter()
            .map(|item| {
                item.into_iter()
                    .map(|(peak, values)| GraspPoint {
                        peak,
                        heads: HeadSample { angle: values[..a].to_vec(), width: values[a] },
                    })
                    .collect()
            })
            .collect();
        Ok(GraspPoints { items, host_search_seconds: 0.0 })
    }
}
