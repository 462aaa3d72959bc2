//! One log line per answered request, rate-limited: a flood of refusals (or of anything) must
//! not turn into a flood of log. At most [`LINES_PER_SECOND`] request lines are written per
//! second (with a burst of [`BURST`]); the ones left out are counted by status and error code
//! and summarised in one line per [`SUMMARY_INTERVAL`]. Server errors (500) are always written.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use axum::http::Response;
use tower_http::trace::OnResponse;

/// Request lines written per second, on average.
pub const LINES_PER_SECOND: f64 = 50.0;
/// Request lines that may be written at once after a quiet time.
pub const BURST: f64 = 200.0;
/// How often the count of lines left out is written.
pub const SUMMARY_INTERVAL: Duration = Duration::from_secs(10);

/// What an error answer says, for its log line (set by `ApiError::into_response`).
#[derive(Clone, Debug)]
pub struct ErrorNote {
    /// The error code.
    pub code: &'static str,
    /// The message.
    pub message: String,
}

#[derive(Debug)]
struct Bucket {
    tokens: f64,
    refilled: Instant,
    /// (status, code) -> lines left out since the last summary.
    left_out: BTreeMap<(u16, &'static str), u64>,
}

/// The shared limiter of request lines.
#[derive(Clone, Debug)]
pub struct RequestLog(Arc<Mutex<Bucket>>);

impl Default for RequestLog {
    fn default() -> Self {
        Self(Arc::new(Mutex::new(Bucket {
            tokens: BURST,
            refilled: Instant::now(),
            left_out: BTreeMap::new(),
        })))
    }
}

impl RequestLog {
    /// Whether a line for this answer may be written now; if not it is counted.
    pub fn admit(&self, status: u16, code: &'static str) -> bool {
        self.admit_at(status, code, Instant::now())
    }

    fn admit_at(&self, status: u16, code: &'static str, now: Instant) -> bool {
        if status == 500 {
            return true;
        }
        let mut b = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        let elapsed = now.saturating_duration_since(b.refilled).as_secs_f64();
        b.tokens = (b.tokens + elapsed * LINES_PER_SECOND).min(BURST);
        b.refilled = now;
        if b.tokens >= 1.0 {
            b.tokens -= 1.0;
            true
        } else {
            *b.left_out.entry((status, code)).or_default() += 1;
            false
        }
    }

    /// Takes the count of lines left out since the last call: `(total, "503 overloaded: 90, ...")`.
    pub fn take_left_out(&self) -> Option<(u64, String)> {
        let mut b = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        if b.left_out.is_empty() {
            return None;
        }
        let left_out = std::mem::take(&mut b.left_out);
        let total = left_out.values().sum();
        let by_kind = left_out
            .iter()
            .map(|((status, code), n)| format!("{status} {code}: {n}"))
            .collect::<Vec<_>>()
            .join(", ");
        Some((total, by_kind))
    }

    /// Writes the summary line, if lines were left out.
    pub fn summarise(&self) {
        if let Some((total, by_kind)) = self.take_left_out() {
            tracing::warn!(left_out = total, by_kind = %by_kind, "request log lines left out (rate limit)");
        }
    }
}

impl<B> OnResponse<B> for RequestLog {
    fn on_response(self, response: &Response<B>, latency: Duration, _span: &tracing::Span) {
        let status = response.status();
        let note = response.extensions().get::<ErrorNote>();
        let code = note.map_or("-", |n| n.code);
        if !self.admit(status.as_u16(), code) {
            return;
        }
        let ms = latency.as_secs_f64() * 1e3;
        let message = note.map_or("", |n| n.message.as_str());
        if status.is_server_error() && status.as_u16() == 500 {
            tracing::error!(status = status.as_u16(), code, message, ms, "request failed");
        } else if status.is_server_error() {
            tracing::warn!(status = status.as_u16(), code, message, ms, "request not served");
        } else if status.is_client_error() {
            tracing::info!(status = status.as_u16(), code, message, ms, "request refused");
        } else {
            tracing::info!(status = status.as_u16(), ms, "answered");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flood_is_cut_to_the_rate_and_counted() {
        let log = RequestLog::default();
        let t0 = Instant::now();
        let written = (0..1000).filter(|_| log.admit_at(503, "overloaded", t0)).count();
        assert_eq!(written, BURST as usize);
        assert!(!log.admit_at(404, "not_found", t0));
        // One second later the bucket has refilled by the rate.
        let later = t0 + Duration::from_secs(1);
        let refilled = (0..1000).filter(|_| log.admit_at(503, "overloaded", later)).count();
        assert_eq!(refilled, LINES_PER_SECOND as usize);
        assert!(log.admit_at(500, "internal", later), "server errors are always written");
        let (total, by_kind) = log.take_left_out().unwrap();
        assert_eq!(total, 1000 - 200 + 1 + 1000 - 50);
        assert_eq!(by_kind, "404 not_found: 1, 503 overloaded: 1750");
        assert!(log.take_left_out().is_none());
    }
}
