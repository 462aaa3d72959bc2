//! [`Engine`]: a model bound to a backend, with one prepared plan per input shape seen.

use std::collections::HashMap;
use std::sync::Arc;

use super::{
    Backend, BackendError, Features, GraspPoints, HeadEvaluation, LoadedModel, PreparedPlan,
};
use crate::model::{MapOutputs, Model};
use crate::ops::peaks::PeakSearch;
use crate::tensor::{Shape, Tensor};

/// Plans kept per engine by default; more input shapes than this evict the oldest
/// ([`Engine::set_plan_capacity`] changes it: a batching worker keeps one per run size).
pub const DEFAULT_PLAN_CAPACITY: usize = 4;

/// A model bound to a backend, with a prepared plan per input shape seen.
pub struct Engine {
    model: Arc<Model>,
    backend: Arc<dyn Backend>,
    loaded: Box<dyn LoadedModel>,
    plans: HashMap<Shape, Box<dyn PreparedPlan>>,
    plan_order: Vec<Shape>,
    plan_capacity: usize,
    heads: HeadEvaluation,
}

impl Engine {
    /// Binds `model` to `backend` (uploads the weights for wgpu).
    pub fn new(model: Arc<Model>, backend: Arc<dyn Backend>) -> Result<Self, BackendError> {
        let loaded = backend.load(Arc::clone(&model))?;
        Ok(Self {
            model,
            backend,
            loaded,
            plans: HashMap::new(),
            plan_order: Vec::new(),
            plan_capacity: DEFAULT_PLAN_CAPACITY,
            heads: HeadEvaluation::default(),
        })
    }

    /// The same engine with another [`HeadEvaluation`].
    pub fn with_head_evaluation(mut self, heads: HeadEvaluation) -> Self {
        self.heads = heads;
        self
    }

    /// Keeps at most `capacity` prepared plans (at least 1), evicting the oldest beyond it now
    /// and later.
    pub fn set_plan_capacity(&mut self, capacity: usize) {
        self.plan_capacity = capacity.max(1);
        while self.plan_order.len() > self.plan_capacity {
            let oldest = self.plan_order.remove(0);
            self.plans.remove(&oldest);
        }
    }

    /// The most prepared plans kept.
    pub fn plan_capacity(&self) -> usize {
        self.plan_capacity
    }

    /// The input shapes with a prepared plan now, oldest first.
    pub fn planned_shapes(&self) -> &[Shape] {
        &self.plan_order
    }

    /// The model.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    /// The backend.
    pub fn backend(&self) -> &Arc<dyn Backend> {
        &self.backend
    }

    /// Runs the network on a normalised `[N, 3, H, W]` input.
    pub fn run(&mut self, input: &Tensor) -> Result<MapOutputs, BackendError> {
        self.prepared(input.shape())?.run(input)
    }

    /// Runs the network for decoding: the confidence logits, and the angle and width heads at
    /// chosen pixels of this run (computed there alone where the backend can, under
    /// [`HeadEvaluation::AtPeaks`]).
    pub fn confidence(&mut self, input: &Tensor) -> Result<Features<'_>, BackendError> {
        let heads = self.heads;
        self.prepared(input.shape())?.confidence(input, heads)
    }

    /// Runs the network and the peak search: every batch item's grasp points
    /// ([`PreparedPlan::grasp_points`]; the heads evaluated as [`Self::with_head_evaluation`] set).
    pub fn grasp_points(
        &mut self,
        input: &Tensor,
        search: &PeakSearch,
    ) -> Result<GraspPoints, BackendError> {
        let heads = self.heads;
        self.prepared(input.shape())?.grasp_points(input, search, heads)
    }

    /// The prepared plan of `shape`, made on first use (the oldest evicted past the plan
    /// capacity, [`DEFAULT_PLAN_CAPACITY`] unless [`Engine::set_plan_capacity`] changed it).
    pub fn prepared(&mut self, shape: Shape) -> Result<&mut dyn PreparedPlan, BackendError> {
        if !self.plans.contains_key(&shape) {
            let prepared = self.loaded.prepare(self.model.plan(shape)?)?;
            if self.plan_order.len() >= self.plan_capacity {
                let oldest = self.plan_order.remove(0);
                self.plans.remove(&oldest);
            }
            self.plan_order.push(shape);
            self.plans.insert(shape, prepared);
        }
        Ok(self.plans.get_mut(&shape).expect("inserted above").as_mut())
    }
}
