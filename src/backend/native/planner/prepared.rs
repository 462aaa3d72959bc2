//! The native plan behind the backend trait: [`NativePrepared`] (one plan and its model),
//! [`ItemByItem`] (a batch run as batches of one, for the bf16 channels-last layout) and the
//! heads at chosen pixels ([`PeakHeads`]).

use std::sync::Arc;

use crate::backend::native::NativeOptions;
use crate::backend::{
    BackendError, Features, HeadEvaluation, HeadSample, HeadSource, PreparedPlan,
};
use crate::model::graph::{Network, Plan};
use crate::model::{MapOutputs, Model};
use crate::tensor::Tensor;

use super::plan::NativePlan;

/// A native plan with the model and plan it runs: the backend's [`PreparedPlan`].
pub(crate) struct NativePrepared {
    model: Arc<Model>,
    plan: Plan,
    runner: NativePlan,
}

impl NativePrepared {
    pub(crate) fn new(model: Arc<Model>, plan: Plan, options: NativeOptions) -> Self {
        let runner = NativePlan::new(model.network(), &plan, options);
        Self { model, plan, runner }
    }
}

impl PreparedPlan for NativePrepared {
    fn run(&mut self, input: &Tensor) -> Result<MapOutputs, BackendError> {
        self.runner.run(self.model.network(), &self.plan, input)
    }

    /// Under [`HeadEvaluation::AtPeaks`] the angle and width heads are skipped here and run at
    /// the requested pixels only ([`crate::backend::native::layers::peak_heads`]).
    fn confidence(
        &mut self,
        input: &Tensor,
        heads: HeadEvaluation,
    ) -> Result<Features<'_>, BackendError> {
        if heads == HeadEvaluation::Dense {
            return Ok(Features::dense(self.run(input)?));
        }
        let network = self.model.network();
        let confidence = self.runner.run_confidence(network, &self.plan, input)?;
        Ok(Features::new(
            confidence,
            PeakHeads { network, plan: &self.plan, runner: &mut self.runner },
        ))
    }

    fn enable_profile(&mut self) -> bool {
        self.runner.enable_profile(&self.plan);
        true
    }

    fn profile(&self) -> Option<&[f64]> {
        self.runner.profile()
    }

    fn profile_clock(&self) -> Result<String, String> {
        Ok("wall clock around each node (a fused block counted on its first layer)".into())
    }
}

/// A batch of `n` run item by item on a batch-1 plan (bf16 on AMX: see `NativeModel::prepare`);
/// every item's answer is its batch-1 answer.
pub(crate) struct ItemByItem {
    single: NativePrepared,
    n: usize,
}

impl ItemByItem {
    pub(crate) fn new(single: NativePrepared, n: usize) -> Self {
        Self { single, n }
    }

    /// Refuses an input of another batch than the plan's.
    fn check(&self, input: &Tensor) -> Result<(), BackendError> {
        if input.shape().n != self.n {
            return Err(BackendError::Internal(format!(
                "a plan for batches of {} was given the input {}",
                self.n,
                input.shape()
            )));
        }
        Ok(())
    }

    fn item(input: &Tensor, item: usize) -> Result<Tensor, BackendError> {
        input.item(item).map_err(|e| BackendError::Internal(e.to_string()))
    }
}

impl PreparedPlan for ItemByItem {
    fn run(&mut self, input: &Tensor) -> Result<MapOutputs, BackendError> {
        self.check(input)?;
        let mut maps = Vec::with_capacity(self.n);
        for item in 0..self.n {
            maps.push(self.single.run(&Self::item(input, item)?)?);
        }
        let stack = |pick: fn(&MapOutputs) -> &Tensor| {
            Tensor::stack(&maps.iter().map(pick).collect::<Vec<_>>())
                .map_err(|e| BackendError::Internal(e.to_string()))
        };
        Ok(MapOutputs {
            confidence: stack(|m| &m.confidence)?,
            angle: stack(|m| &m.angle)?,
            width: stack(|m| &m.width)?,
        })
    }

    fn grasp_points(
        &mut self,
        input: &Tensor,
        search: &crate::ops::peaks::PeakSearch,
        heads: HeadEvaluation,
    ) -> Result<crate::backend::GraspPoints, BackendError> {
        self.check(input)?;
        let mut points = crate::backend::GraspPoints::default();
        for item in 0..self.n {
            let one = self.single.grasp_points(&Self::item(input, item)?, search, heads)?;
            points.host_search_seconds += one.host_search_seconds;
            points.items.extend(one.items);
        }
        Ok(points)
    }

    fn enable_profile(&mut self) -> bool {
        self.single.enable_profile()
    }

    fn profile(&self) -> Option<&[f64]> {
        self.single.profile()
    }

    fn profile_clock(&self) -> Result<String, String> {
        self.single.profile_clock()
    }
}

/// The heads of one [`NativePrepared::confidence`] run, evaluated at the pixels asked for.
struct PeakHeads<'a> {
    network: &'a Network,
    plan: &'a Plan,
    runner: &'a mut NativePlan,
}

impl HeadSource for PeakHeads<'_> {
    fn heads_at(
        &mut self,
        item: usize,
        points: &[(usize, usize)],
    ) -> Result<Vec<HeadSample>, BackendError> {
        // chain_at refuses items and pixels outside the features.
        self.runner.heads_at(self.network, self.plan, item, points)
    }
}
