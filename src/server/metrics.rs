//! Prometheus metrics of the service, in the text exposition format (version 0.0.4) of
//! `GET /metrics`: request counts by route, method and status; request duration histograms by
//! route; stage duration histograms; requests in flight; queue depth and capacity; readiness;
//! model identity; the batch size each grasp request ran in. Histograms have explicit buckets
//! ([`DURATION_BUCKETS`], [`BATCH_BUCKETS`]).

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Mutex;

use super::stages::{Stage, StageSample};

/// Upper bounds (seconds) of the duration histograms' buckets.
pub const DURATION_BUCKETS: [f64; 16] = [
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.075, 0.1, 0.25, 0.5, 0.75, 1.0, 2.5, 5.0, 10.0, 30.0,
];

/// Upper bounds of the batch size histogram's buckets (the run sizes: powers of two up to
/// `--max-batch`'s largest).
pub const BATCH_BUCKETS: [f64; 6] = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0];

/// The content type of the text format.
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

/// A histogram over [`DURATION_BUCKETS`] (or other bounds: [`Histogram::observe_in`]).
#[derive(Clone, Debug, Default)]
struct Histogram {
    /// Per bucket (not cumulative); one more than the bounds, for +Inf.
    counts: Vec<u64>,
    sum: f64,
    count: u64,
}

impl Histogram {
    fn observe(&mut self, seconds: f64) {
        self.observe_in(&DURATION_BUCKETS, seconds);
    }

    /// Counts `value` in the buckets of `bounds` (the same bounds every time).
    fn observe_in(&mut self, bounds: &[f64], value: f64) {
        if self.counts.is_empty() {
            self.counts = vec![0; bounds.len() + 1];
        }
        let bucket = bounds.iter().position(|b| value <= *b).unwrap_or(bounds.len());
        self.counts[bucket] += 1;
        self.sum += value;
        self.count += 1;
    }

    /// Writes the `_bucket`, `_sum` and `_count` lines; `labels` is `k="v",...` or empty.
    fn write(&self, out: &mut String, name: &str, labels: &str) {
        self.write_in(&DURATION_BUCKETS, out, name, labels);
    }

    /// [`Histogram::write`] over `bounds`.
    fn write_in(&self, bounds: &[f64], out: &mut String, name: &str, labels: &str) {
        let sep = if labels.is_empty() { "" } else { "," };
        let mut cumulative = 0;
        for (i, bound) in
            bounds.iter().map(|b| b.to_string()).chain(["+Inf".to_string()]).enumerate()
        {
            cumulative += self.counts.get(i).copied().unwrap_or(0);
            let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"{bound}\"}} {cumulative}");
        }
        let braces = if labels.is_empty() { String::new() } else { format!("{{{labels}}}") };
        let _ = writeln!(out, "{name}_sum{braces} {}", self.sum);
        let _ = writeln!(out, "{name}_count{braces} {}", self.count);
    }
}

/// Escapes a label value (backslash, quote, newline).
fn escape(value: &str) -> String {
    value.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

fn header(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

/// Values read from the rest of the service when the metrics are rendered.
#[derive(Clone, Debug, Default)]
pub struct Gauges {
    /// Jobs waiting for a worker.
    pub queue_depth: usize,
    /// Most jobs that may wait.
    pub queue_capacity: usize,
    /// Inference workers.
    pub workers: usize,
    /// Whether `/health/ready` answers 200.
    pub ready: bool,
    /// Model id and backend, once loaded.
    pub model: Option<(String, String)>,
    /// Request-body bytes held now (rounded up to KiB per request).
    pub buffered_bytes: usize,
    /// Most request-body bytes that may be held.
    pub buffered_capacity: usize,
}

/// What happened to connections, by outcome (the labels of `trigrasp_connections_total`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum ConnectionEvent {
    /// Accepted and served.
    Accepted,
    /// Refused at the cap (every connection busy).
    Refused,
    /// Closed to make room at the cap (it had no request in progress).
    Evicted,
    /// Closed after the keep-alive timeout with no request.
    IdleClosed,
    /// Closed because its headers did not arrive within the header timeout.
    HeaderTimeout,
    /// Closed after a request head the protocol layer could not parse.
    ProtocolError,
}

impl ConnectionEvent {
    const ALL: [ConnectionEvent; 6] = [
        ConnectionEvent::Accepted,
        ConnectionEvent::Refused,
        ConnectionEvent::Evicted,
        ConnectionEvent::IdleClosed,
        ConnectionEvent::HeaderTimeout,
        ConnectionEvent::ProtocolError,
    ];

    fn label(self) -> &'static str {
        match self {
            ConnectionEvent::Accepted => "accepted",
            ConnectionEvent::Refused => "refused",
            ConnectionEvent::Evicted => "evicted",
            ConnectionEvent::IdleClosed => "idle_closed",
            ConnectionEvent::HeaderTimeout => "header_timeout",
            ConnectionEvent::ProtocolError => "protocol_error",
        }
    }
}

#[derive(Debug, Default)]
struct Counters {
    /// (route, method, status) -> count.
    requests: BTreeMap<(String, String, u16), u64>,
    /// route -> duration histogram.
    durations: BTreeMap<String, Histogram>,
    /// stage -> duration histogram.
    stages: BTreeMap<Stage, Histogram>,
    /// The batch size each served grasp request ran in.
    batch_sizes: Histogram,
    /// Requests refused because the queue was full.
    queue_full: u64,
    /// Error answers by code.
    errors: BTreeMap<&'static str, u64>,
    /// Connection outcomes.
    connections: BTreeMap<ConnectionEvent, u64>,
    /// Failed accepts (descriptor exhaustion and the like).
    accept_errors: u64,
}

/// The service's counters and histograms.
#[derive(Debug, Default)]
pub struct Metrics {
    counters: Mutex<Counters>,
    in_flight: AtomicI64,
    open_connections: AtomicI64,
}

/// An open connection, counted until dropped.
pub struct OpenConnection<'m>(&'m Metrics);

impl Drop for OpenConnection<'_> {
    fn drop(&mut self) {
        self.0.open_connections.fetch_sub(1, Ordering::Relaxed);
    }
}

/// Decrements the in-flight gauge when dropped (also when a request is cancelled).
pub struct InFlight<'m>(&'m Metrics);

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        self.0.in_flight.fetch_sub(1, Ordering::Relaxed);
    }
}

impl Metrics {
    fn counters(&self) -> std::sync::MutexGuard<'_, Counters> {
        self.counters.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Counts a request as in flight until the guard drops.
    pub fn start_request(&self) -> InFlight<'_> {
        self.in_flight.fetch_add(1, Ordering::Relaxed);
        InFlight(self)
    }

    /// Requests in flight now.
    pub fn in_flight(&self) -> i64 {
        self.in_flight.load(Ordering::Relaxed)
    }

    /// Records a finished request.
    pub fn record_request(&self, route: &str, method: &str, status: u16, seconds: f64) {
        let mut c = self.counters();
        *c.requests.entry((route.to_string(), method.to_string(), status)).or_default() += 1;
        c.durations.entry(route.to_string()).or_default().observe(seconds);
    }

    /// Records the stage times of a served grasp request.
    pub fn record_stages(&self, sample: &StageSample) {
        let mut c = self.counters();
        for (stage, ms) in sample.iter() {
            c.stages.entry(stage).or_default().observe(ms / 1e3);
        }
    }

    /// Records the batch size a served grasp request ran in.
    pub fn record_batch_size(&self, size: usize) {
        self.counters().batch_sizes.observe_in(&BATCH_BUCKETS, size as f64);
    }

    /// Counts a request refused with a full queue.
    pub fn record_queue_full(&self) {
        self.counters().queue_full += 1;
    }

    /// Counts an error answer by its code.
    pub fn record_error(&self, code: &'static str) {
        *self.counters().errors.entry(code).or_default() += 1;
    }

    /// Error answers with `code` so far.
    pub fn error_count(&self, code: &str) -> u64 {
        self.counters().errors.get(code).copied().unwrap_or(0)
    }

    /// Counts a connection outcome.
    pub fn record_connection(&self, event: ConnectionEvent) {
        *self.counters().connections.entry(event).or_default() += 1;
    }

    /// Counts a failed accept.
    pub fn record_accept_error(&self) {
        self.counters().accept_errors += 1;
    }

    /// Counts a connection as open until the guard drops.
    pub fn open_connection(&self) -> OpenConnection<'_> {
        self.open_connections.fetch_add(1, Ordering::Relaxed);
        OpenConnection(self)
    }

    /// Connections open now.
    pub fn open_connections(&self) -> i64 {
        self.open_connections.load(Ordering::Relaxed)
    }

    /// The number of requests counted for `route` with `status` (all methods).
    pub fn request_count(&self, route: &str, status: u16) -> u64 {
        self.counters()
            .requests
            .iter()
            .filter(|((r, _, s), _)| r == route && *s == status)
            .map(|(_, n)| n)
            .sum()
    }

    /// The text exposition of everything.
    pub fn render(&self, gauges: &Gauges) -> String {
        let c = self.counters();
        let mut out = String::new();
        header(
            &mut out,
            "trigrasp_http_requests_total",
            "counter",
            "HTTP requests answered, by route, method and status.",
        );
        for ((route, method, status), n) in &c.requests {
            let _ = writeln!(
                out,
                "trigrasp_http_requests_total{{route=\"{}\",method=\"{}\",status=\"{status}\"}} {n}",
                escape(route),
                escape(method)
            );
        }
        let name = "trigrasp_http_request_duration_seconds";
        header(&mut out, name, "histogram", "Time from request to response headers, by route.");
        for (route, h) in &c.durations {
            h.write(&mut out, name, &format!("route=\"{}\"", escape(route)));
        }
        let name = "trigrasp_stage_duration_seconds";
        header(&mut out, name, "histogram", "Time per stage of served grasp requests (queue, decode, preprocess, inference, postprocess, request).");
        let empty = Histogram::default();
        for stage in Stage::ALL {
            c.stages.get(&stage).unwrap_or(&empty).write(
                &mut out,
                name,
                &format!("stage=\"{}\"", stage.name()),
            );
        }
        let name = "trigrasp_batch_size";
        header(
            &mut out,
            name,
            "histogram",
            "Requests in the batch of the network each served grasp request ran in (--max-batch).",
        );
        c.batch_sizes.write_in(&BATCH_BUCKETS, &mut out, name, "");
        let gauge = |out: &mut String, name: &str, help: &str, value: String| {
            header(out, name, "gauge", help);
            let _ = writeln!(out, "{name} {value}");
        };
        header(
            &mut out,
            "trigrasp_queue_full_total",
            "counter",
            "Grasp requests refused with 503 because the queue was full.",
        );
        let _ = writeln!(out, "trigrasp_queue_full_total {}", c.queue_full);
        header(
            &mut out,
            "trigrasp_errors_total",
            "counter",
            "Error answers by error code (refusals included).",
        );
        for (code, n) in &c.errors {
            let _ = writeln!(out, "trigrasp_errors_total{{code=\"{code}\"}} {n}");
        }
        header(
            &mut out,
            "trigrasp_connections_total",
            "counter",
            "Client connections by outcome: accepted, refused at the cap, evicted at the cap, closed idle, closed for slow headers, closed after an unparsable request.",
        );
        for event in ConnectionEvent::ALL {
            let n = c.connections.get(&event).copied().unwrap_or(0);
            let _ =
                writeln!(out, "trigrasp_connections_total{{outcome=\"{}\"}} {n}", event.label());
        }
        header(
            &mut out,
            "trigrasp_accept_errors_total",
            "counter",
            "Failed accepts (for instance no file descriptor left).",
        );
        let _ = writeln!(out, "trigrasp_accept_errors_total {}", c.accept_errors);
        gauge(
            &mut out,
            "trigrasp_http_requests_in_flight",
            "Requests being served now.",
            self.in_flight().to_string(),
        );
        gauge(
            &mut out,
            "trigrasp_queue_depth",
            "Grasp jobs waiting for a worker.",
            gauges.queue_depth.to_string(),
        );
        gauge(
            &mut out,
            "trigrasp_queue_capacity",
            "Most grasp jobs that may wait.",
            gauges.queue_capacity.to_string(),
        );
        gauge(&mut out, "trigrasp_workers", "Inference workers.", gauges.workers.to_string());
        gauge(
            &mut out,
            "trigrasp_connections_open",
            "Client connections open now.",
            self.open_connections().to_string(),
        );
        gauge(
            &mut out,
            "trigrasp_buffered_body_bytes",
            "Request-body bytes held in memory now.",
            gauges.buffered_bytes.to_string(),
        );
        gauge(
            &mut out,
            "trigrasp_buffered_body_capacity_bytes",
            "Most request-body bytes that may be held (--max-buffered-bytes).",
            gauges.buffered_capacity.to_string(),
        );
        gauge(
            &mut out,
            "trigrasp_ready",
            "1 when the service is ready for traffic.",
            u8::from(gauges.ready).to_string(),
        );
        if let Some((model, backend)) = &gauges.model {
            header(&mut out, "trigrasp_model_info", "gauge", "The model served and its backend.");
            let _ = writeln!(
                out,
                "trigrasp_model_info{{model_id=\"{}\",backend=\"{}\"}} 1",
                escape(model),
                escape(backend)
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histograms_are_cumulative_and_labelled() {
        let m = Metrics::default();
        m.record_request("/v1/grasps", "POST", 200, 0.004);
        m.record_request("/v1/grasps", "POST", 200, 0.2);
        m.record_request("/v1/grasps", "POST", 415, 100.0);
        let text = m.render(&Gauges::default());
        assert!(text.contains(
            "trigrasp_http_requests_total{route=\"/v1/grasps\",method=\"POST\",status=\"200\"} 2"
        ));
        assert!(text.contains(
            "trigrasp_http_request_duration_seconds_bucket{route=\"/v1/grasps\",le=\"0.005\"} 1"
        ));
        assert!(text.contains(
            "trigrasp_http_request_duration_seconds_bucket{route=\"/v1/grasps\",le=\"0.25\"} 2"
        ));
        assert!(text.contains(
            "trigrasp_http_request_duration_seconds_bucket{route=\"/v1/grasps\",le=\"+Inf\"} 3"
        ));
        assert!(
            text.contains("trigrasp_http_request_duration_seconds_count{route=\"/v1/grasps\"} 3")
        );
        assert!(text.contains("trigrasp_stage_duration_seconds_count{stage=\"inference\"} 0"));
        assert_eq!(m.request_count("/v1/grasps", 415), 1);
    }

    #[test]
    fn batch_sizes_are_a_histogram_of_run_sizes() {
        let m = Metrics::default();
        let text = m.render(&Gauges::default());
        assert!(text.contains("# TYPE trigrasp_batch_size histogram"));
        assert!(text.contains("trigrasp_batch_size_bucket{le=\"+Inf\"} 0"));
        for size in [1, 4, 4, 3, 32] {
            m.record_batch_size(size);
        }
        let text = m.render(&Gauges::default());
        assert!(text.contains("trigrasp_batch_size_bucket{le=\"1\"} 1"), "{text}");
        assert!(text.contains("trigrasp_batch_size_bucket{le=\"2\"} 1"));
        assert!(text.contains("trigrasp_batch_size_bucket{le=\"4\"} 4"));
        assert!(text.contains("trigrasp_batch_size_bucket{le=\"16\"} 4"));
        assert!(text.contains("trigrasp_batch_size_bucket{le=\"32\"} 5"));
        assert!(text.contains("trigrasp_batch_size_sum 44"));
        assert!(text.contains("trigrasp_batch_size_count 5"));
    }

    #[test]
    fn label_values_are_escaped() {
        assert_eq!(escape("a\"b\\c\nd"), "a\\\"b\\\\c\\nd");
    }
}
