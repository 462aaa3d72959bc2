//! The recent-latency summary of `GET /v1/latency` (the window itself: `server::latency`).

use std::collections::BTreeMap;

use serde::Serialize;

/// Percentiles of one stage over the window, in milliseconds (`null` before any sample).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StageLatencyJson {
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

/// The answer of `GET /v1/latency`.
#[derive(Clone, Debug, Serialize)]
pub struct LatencyJson {
    /// How many recent requests the window holds at most.
    pub window: usize,
    /// Per stage (`decode`, `inference`, `postprocess`, `preprocess`, `queue`, `request`: the
    /// keys in this order).
    pub stages: BTreeMap<&'static str, StageLatencyJson>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_are_keyed_by_name_in_order() {
        let empty =
            StageLatencyJson { count: 0, p50_ms: None, p90_ms: None, p99_ms: None, max_ms: None };
        let one = StageLatencyJson { count: 1, p50_ms: Some(2.5), ..empty.clone() };
        let json = LatencyJson {
            window: 8,
            stages: [("request", one), ("decode", empty)].into_iter().collect(),
        };
        assert_eq!(
            serde_json::to_string(&json).unwrap(),
            r#"{"window":8,"stages":{"decode":{"count":0,"p50_ms":null,"p90_ms":null,"p99_ms":null,"max_ms":null},"request":{"count":1,"p50_ms":2.5,"p90_ms":null,"p99_ms":null,"max_ms":null}}}"#
        );
    }
}
