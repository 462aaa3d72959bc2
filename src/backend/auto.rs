//! `--backend auto` with the model at hand ([`BackendChoice::open_for`]): when a hardware GPU
//! and the native CPU kernels are both usable, each runs one warm-up detection and then a
//! timed one on an input of the model's size, and the faster serves; [`decide`] is that choice
//! from the timings alone. Without a hardware GPU the CPU kernels serve, untimed, as
//! [`BackendChoice::open_with`] does.

use std::sync::Arc;
use std::time::Instant;

use super::wgpu::{AdapterPreference, GpuContext, GpuOptions, WgpuBackend, WgpuOptions};
use super::{
    native, Backend, BackendChoice, BackendError, Engine, HeadEvaluation, PrecisionChoice,
};
use crate::model::Model;
use crate::ops::peaks::PeakSearch;
use crate::tensor::{Shape, Tensor};

/// One candidate of `auto` and its timed detection.
#[derive(Clone, Debug, PartialEq)]
pub struct CandidateTiming {
    /// The backend as `--backend` names it (`gpu`, `cpu`; `software` when a test stands the
    /// software adapter in for the GPU).
    pub backend: &'static str,
    /// As the backend describes itself.
    pub description: String,
    /// Milliseconds of the timed detection (median of the timed runs), or why it failed.
    pub ms: Result<f64, String>,
}

/// What `--backend auto` chose, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct AutoChoice {
    /// The backend serving, as `--backend` names it.
    pub chosen: &'static str,
    /// Why, in words, with each candidate's time.
    pub reason: String,
    /// The candidates timed, the GPU first (none when there was no hardware GPU to time).
    pub timings: Vec<CandidateTiming>,
}

/// How [`BackendChoice::open_for`] times the candidates of `auto`.
#[derive(Clone, Copy, Debug)]
pub struct AutoOptions {
    /// Timed detections per candidate after its warm-up one (their median counts).
    pub timed_runs: usize,
    /// Pixels the heads are read at in each detection (the detector's default top-k).
    pub peaks: usize,
    /// How the heads are evaluated, as the engines that will serve do.
    pub heads: HeadEvaluation,
    /// The adapter of the GPU candidate: always [`AdapterPreference::Hardware`] for a user
    /// (auto never serves on the software adapter); tests set `Software` to time the path on a
    /// machine without a GPU.
    pub gpu_adapter: AdapterPreference,
}

impl Default for AutoOptions {
    fn default() -> Self {
        Self {
            timed_runs: 1,
            peaks: 5,
            heads: HeadEvaluation::default(),
            gpu_adapter: AdapterPreference::Hardware,
        }
    }
}

/// A backend opened for a model, with how `auto` chose it (`None` for a named backend).
pub struct OpenedBackend {
    /// The backend.
    pub backend: Arc<dyn Backend>,
    /// `auto`'s decision.
    pub auto: Option<AutoChoice>,
}

/// The faster of the candidates that ran (the earlier one on a tie: the GPU, whose use leaves
/// the CPU to decoding); `None` when none ran.
pub fn decide(timings: Vec<CandidateTiming>) -> Option<AutoChoice> {
    let best = timings
        .iter()
        .enumerate()
        .filter_map(|(i, t)| t.ms.as_ref().ok().map(|&ms| (i, ms)))
        .fold(None, |best: Option<(usize, f64)>, (i, ms)| match best {
            Some((_, b)) if b <= ms => best,
            _ => Some((i, ms)),
        })?;
    let said = timings
        .iter()
        .map(|t| match &t.ms {
            Ok(ms) => format!("{} ({}) {ms:.2} ms per detection", t.backend, t.description),
            Err(e) => format!("{} ({}) failed: {e}", t.backend, t.description),
        })
        .collect::<Vec<_>>()
        .join(", ");
    let chosen = timings[best.0].backend;
    let why = if timings.iter().filter(|t| t.ms.is_ok()).count() > 1 {
        "the faster"
    } else {
        "the only one that ran"
    };
    Some(AutoChoice { chosen, reason: format!("{said}: serving on {chosen}, {why}"), timings })
}

/// `count` pixels spread over a `width x height` map (distinct columns, rows in a stride):
/// where timing runs read the heads.
pub fn spread_pixels(width: usize, height: usize, count: usize) -> Vec<(usize, usize)> {
    (0..count).map(|i| ((2 * i + 1) * width / (2 * count), (i * 7 + 3) % height.max(1))).collect()
}

/// The peak search a timing run makes: `peaks` peaks of any confidence (so a run finds them
/// whatever the map), the decoder's default distance and smoothing.
pub fn timing_search(peaks: usize) -> PeakSearch {
    PeakSearch { top_k: peaks, min_confidence: 0.0, min_distance: 10.0, sigma: 2.0 }
}

/// Milliseconds of one detection's inference on `backend` (median of `options.timed_runs`
/// after one warm-up): [`PreparedPlan::grasp_points`](super::PreparedPlan::grasp_points) for
/// `options.peaks` peaks (the network, the peak search, the heads there), on the device where
/// the backend searches peaks there.
pub fn time_detection(
    model: &Arc<Model>,
    backend: Arc<dyn Backend>,
    options: &AutoOptions,
) -> Result<f64, BackendError> {
    let size = model.config.input_size;
    let input = Tensor::pattern(Shape::new(1, 3, size, size));
    let search = timing_search(options.peaks);
    let mut engine = Engine::new(model.clone(), backend)?.with_head_evaluation(options.heads);
    let mut detect = || -> Result<f64, BackendError> {
        let started = Instant::now();
        engine.grasp_points(&input, &search)?;
        Ok(started.elapsed().as_secs_f64() * 1e3)
    };
    detect()?; // the warm-up: prepares the plan, compiles the pipelines
    let mut times =
        (0..options.timed_runs.max(1)).map(|_| detect()).collect::<Result<Vec<_>, _>>()?;
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

impl BackendChoice {
    /// Opens the backend for `model`. `auto` times a hardware GPU against the native CPU
    /// kernels when both are usable and serves on the faster (the decision returned with it);
    /// without a hardware GPU it takes the CPU kernels, untimed, and says so. Other choices
    /// open as [`BackendChoice::open_with`] does.
    pub fn open_for(
        self,
        model: &Arc<Model>,
        precision: PrecisionChoice,
        options: &AutoOptions,
    ) -> Result<OpenedBackend, BackendError> {
        // A precision only one side runs (bf16: the CPU, f16: a GPU) leaves nothing to time.
        let timed = matches!(precision, PrecisionChoice::Auto | PrecisionChoice::F32);
        if self != Self::Auto || !timed {
            return Ok(OpenedBackend { backend: self.open_with(precision)?, auto: None });
        }
        let cpu: Arc<dyn Backend> = Arc::new(native::NativeBackend::new(native::NativeOptions {
            precision: precision.native()?,
            ..Default::default()
        }));
        let gpu_name = match options.gpu_adapter {
            AdapterPreference::Software => Self::Software.name(),
            _ => Self::Gpu.name(),
        };
        let ctx = match GpuContext::new(GpuOptions {
            adapter: options.gpu_adapter,
            ..Default::default()
        }) {
            Ok(ctx) => ctx,
            Err(e) => {
                let reason = format!(
                    "no {gpu_name} adapter to time against the CPU ({e}): serving on cpu ({}), \
                     untimed",
                    cpu.describe()
                );
                let auto = AutoChoice { chosen: Self::Cpu.name(), reason, timings: Vec::new() };
                return Ok(OpenedBackend { backend: cpu, auto: Some(auto) });
            }
        };
        let gpu_precision = precision.gpu(&ctx)?;
        let gpu: Arc<dyn Backend> = Arc::new(WgpuBackend::with_options(
            Arc::new(ctx),
            WgpuOptions { precision: gpu_precision, ..Default::default() },
        )?);
        let timed = |name, backend: &Arc<dyn Backend>| CandidateTiming {
            backend: name,
            description: backend.describe(),
            ms: time_detection(model, backend.clone(), options).map_err(|e| e.to_string()),
        };
        let timings = vec![timed(gpu_name, &gpu), timed(Self::Cpu.name(), &cpu)];
        let cpu_error = timings[1].ms.clone().err();
        let Some(auto) = decide(timings) else {
            return Err(BackendError::Unavailable(format!(
                "backend auto: neither the GPU nor the CPU could run a detection (cpu: {})",
                cpu_error.unwrap_or_default()
            )));
        };
        let backend = if auto.chosen == Self::Cpu.name() { cpu } else { gpu };
        Ok(OpenedBackend { backend, auto: Some(auto) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timing(backend: &'static str, ms: Result<f64, &str>) -> CandidateTiming {
        CandidateTiming {
            backend,
            description: format!("{backend} device"),
            ms: ms.map_err(str::to_string),
        }
    }

    #[test]
    fn the_faster_serves_and_the_reason_gives_both_times() {
        let gpu_faster = decide(vec![timing("gpu", Ok(2.5)), timing("cpu", Ok(9.75))]).unwrap();
        assert_eq!(gpu_faster.chosen, "gpu");
        assert_eq!(
            gpu_faster.reason,
            "gpu (gpu device) 2.50 ms per detection, cpu (cpu device) 9.75 ms per detection: \
             serving on gpu, the faster"
        );
        assert_eq!(gpu_faster.timings.len(), 2);
        let cpu_faster = decide(vec![timing("gpu", Ok(12.0)), timing("cpu", Ok(3.0))]).unwrap();
        assert_eq!(cpu_faster.chosen, "cpu");
        assert!(cpu_faster.reason.ends_with("serving on cpu, the faster"), "{}", cpu_faster.reason);
    }

    #[test]
    fn a_tie_goes_to_the_first_and_a_failure_to_the_other() {
        assert_eq!(
            decide(vec![timing("gpu", Ok(4.0)), timing("cpu", Ok(4.0))]).unwrap().chosen,
            "gpu"
        );
        let failed = decide(vec![timing("gpu", Err("out of memory")), timing("cpu", Ok(30.0))]);
        let failed = failed.unwrap();
        assert_eq!(failed.chosen, "cpu");
        assert!(
            failed.reason.contains("gpu (gpu device) failed: out of memory")
                && failed.reason.ends_with("serving on cpu, the only one that ran"),
            "{}",
            failed.reason
        );
        assert!(decide(vec![timing("gpu", Err("a")), timing("cpu", Err("b"))]).is_none());
        assert!(decide(Vec::new()).is_none());
    }

    #[test]
    fn spread_pixels_stay_inside_the_map() {
        let points = spread_pixels(32, 8, 5);
        assert_eq!(points.len(), 5);
        assert!(points.iter().all(|&(x, y)| x < 32 && y < 8), "{points:?}");
        let columns: std::collections::HashSet<_> = points.iter().map(|p| p.0).collect();
        assert_eq!(columns.len(), 5, "distinct columns");
    }
}
