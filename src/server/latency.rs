//! The recent-latency window behind `GET /v1/latency`: per stage, the last N samples in a ring,
//! summarised as p50 / p90 / p99 / max (nearest-rank percentiles). Its wire form is
//! [`LatencyJson`].

use std::collections::{BTreeMap, VecDeque};
use std::sync::Mutex;

use super::stages::{Stage, StageSample};
use crate::api::{LatencyJson, StageLatencyJson};

/// The last `capacity` samples of one stage.
#[derive(Debug)]
struct Ring {
    capacity: usize,
    samples: VecDeque<f64>,
}

impl Ring {
    fn push(&mut self, value: f64) {
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back(value);
    }
}

/// Percentiles of one stage over the window, in milliseconds (`None` before any sample).
#[derive(Clone, Debug, PartialEq)]
pub struct LatencySummary {
    /// Samples in the window.
    pub count: usize,
    /// Median.
    pub p50_ms: Option<f64>,
    /// 90th percentile.
    pub p90_ms: Option<f64>,
    /// 99th percentile.
    pub p99_ms: Option<f64>,
    /// Largest.
    pub max_ms: Option<f64>,
}

impl LatencySummary {
    /// Summarises `samples` (any order).
    pub fn of(samples: impl IntoIterator<Item = f64>) -> Self {
        let mut sorted: Vec<f64> = samples.into_iter().filter(|v| v.is_finite()).collect();
        sorted.sort_by(f64::total_cmp);
        Self {
            count: sorted.len(),
            p50_ms: percentile(&sorted, 50.0),
            p90_ms: percentile(&sorted, 90.0),
            p99_ms: percentile(&sorted, 99.0),
            max_ms: sorted.last().copied(),
        }
    }
}

/// Nearest-rank percentile `p` (0-100] of sorted values.
pub fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

/// The summary of every stage over the window.
#[derive(Clone, Debug, PartialEq)]
pub struct LatencyReport {
    /// How many recent requests the window holds at most.
    pub window: usize,
    /// Per stage.
    pub stages: BTreeMap<Stage, LatencySummary>,
}

impl From<&LatencySummary> for StageLatencyJson {
    fn from(s: &LatencySummary) -> Self {
        let LatencySummary { count, p50_ms, p90_ms, p99_ms, max_ms } = *s;
        Self { count, p50_ms, p90_ms, p99_ms, max_ms }
    }
}

impl From<&LatencyReport> for LatencyJson {
    /// The wire form: stages keyed by [`Stage::name`].
    fn from(report: &LatencyReport) -> Self {
        let stages = report.stages.iter().map(|(s, summary)| (s.name(), summary.into())).collect();
        Self { window: report.window, stages }
    }
}

/// Rings of recent samples, one per stage.
#[derive(Debug)]
pub struct LatencyWindow {
    capacity: usize,
    rings: Mutex<BTreeMap<Stage, Ring>>,
}

impl LatencyWindow {
    /// A window of the last `capacity` requests (at least 1).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        let rings = Stage::ALL
            .iter()
            .map(|s| (*s, Ring { capacity, samples: VecDeque::with_capacity(capacity) }))
            .collect();
        Self { capacity, rings: Mutex::new(rings) }
    }

    /// Adds one request's stage times.
    pub fn record(&self, sample: &StageSample) {
        let mut rings = self.rings.lock().unwrap_or_else(|e| e.into_inner());
        for (stage, ms) in sample.iter() {
            if let Some(ring) = rings.get_mut(&stage) {
                ring.push(ms);
            }
        }
    }

    /// The summary of every stage.
    pub fn report(&self) -> LatencyReport {
        let rings = self.rings.lock().unwrap_or_else(|e| e.into_inner());
        let stages = rings
            .iter()
            .map(|(s, r)| (*s, LatencySummary::of(r.samples.iter().copied())))
            .collect();
        LatencyReport { window: self.capacity, stages }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let values: Vec<f64> = (1..=100).map(f64::from).collect();
        let s = LatencySummary::of(values.iter().rev().copied());
        assert_eq!(
            (s.count, s.p50_ms, s.p90_ms, s.p99_ms, s.max_ms),
            (100, Some(50.0), Some(90.0), Some(99.0), Some(100.0))
        );
        assert_eq!(LatencySummary::of([7.0]).p99_ms, Some(7.0));
        assert_eq!(LatencySummary::of([]).p50_ms, None);
    }

    #[test]
    fn the_window_keeps_only_the_last_samples() {
        let window = LatencyWindow::new(3);
        for ms in [100.0, 1.0, 2.0, 3.0] {
            window.record(&StageSample { request_ms: ms, ..StageSample::default() });
        }
        let report = window.report();
        let request = &report.stages[&Stage::Request];
        assert_eq!((request.count, request.max_ms), (3, Some(3.0)));
        assert_eq!(LatencyJson::from(&report).stages["request"].max_ms, Some(3.0));
    }
}
