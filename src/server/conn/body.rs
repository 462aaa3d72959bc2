//! A request body under the connection layer's rules: it must arrive at the minimum rate, the
//! bytes it holds count against the memory bound over all requests, and a malformed body
//! (bad chunking) is told apart from a slow one. After the answer, whatever the handler left
//! unread is drained (bounded) so the connection stays usable, or the answer closes it.

use std::future::{poll_fn, Future};
use std::pin::Pin;
use std::sync::{Arc, Mutex, PoisonError};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::http::{header, HeaderMap, HeaderValue};
use axum::response::{IntoResponse, Response};
use http_body::{Body, Frame, SizeHint};
use hyper::body::Incoming;
use thiserror::Error;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio::time::Sleep;

use crate::server::error::ApiError;

/// Time a body may take before the rate is checked.
pub const RATE_GRACE: Duration = Duration::from_secs(1);
/// Longest time spent draining what a handler left unread.
pub const DRAIN_TIME: Duration = Duration::from_secs(5);
/// Bytes per permit of the memory bound.
const PERMIT_BYTES: usize = 1024;

/// Why a body was cut off.
#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum BodyFailure {
    /// It arrived slower than the minimum rate.
    #[error("the body arrived slower than {min_rate} bytes/s")]
    TooSlow {
        /// The minimum rate.
        min_rate: u64,
    },
    /// Holding it would pass the bound on buffered body bytes.
    #[error("the service holds too many request bytes")]
    OverBudget,
    /// The protocol layer could not decode it (bad chunk size, early end).
    #[error("the body is malformed: {0}")]
    Malformed(String),
}

impl BodyFailure {
    /// The answer that replaces the handler's, closing the connection (the rest of the body
    /// is not read). `retry_after_s` goes with the 503.
    pub fn answer(&self, retry_after_s: u64) -> Response {
        let error = match self {
            BodyFailure::TooSlow { min_rate } => ApiError::BodyTooSlow { min_rate: *min_rate },
            BodyFailure::OverBudget => ApiError::Overloaded {
                reason: "the service holds as many request bytes as it may".into(),
                retry_after_s,
            },
            BodyFailure::Malformed(reason) => ApiError::Malformed(format!("the body: {reason}")),
        };
        let mut response = error.into_response();
        close(response.headers_mut());
        response
    }
}

/// Marks an answer as the last on its connection.
pub fn close(headers: &mut HeaderMap) {
    headers.insert(header::CONNECTION, HeaderValue::from_static("close"));
}

/// The rules a body is read under.
#[derive(Clone, Debug)]
pub struct BodyRules {
    /// Slowest average rate after [`RATE_GRACE`], bytes/s (0: unchecked).
    pub min_body_rate: u64,
    /// Permits of [`PERMIT_BYTES`] over all requests' bodies.
    pub budget: Arc<Semaphore>,
    /// Most bytes drained after an answer.
    pub drain_limit: u64,
}

impl BodyRules {
    /// How many permits a bound of `bytes` has.
    pub fn permits_for(bytes: usize) -> usize {
        (bytes / PERMIT_BYTES).clamp(1, Semaphore::MAX_PERMITS)
    }

    /// The permits of a bound of `bytes`.
    pub fn budget_for(bytes: usize) -> Arc<Semaphore> {
        Arc::new(Semaphore::new(Self::permits_for(bytes)))
    }
}

struct State {
    body: Incoming,
    started: Instant,
    received: u64,
    permits: Option<OwnedSemaphorePermit>,
    held_permits: usize,
    deadline: Option<Pin<Box<Sleep>>>,
    failure: Option<BodyFailure>,
    ended: bool,
}

impl State {
    /// Time by which the next bytes must come for the average to stay at the minimum rate.
    fn rate_deadline(&self, min_rate: u64) -> tokio::time::Instant {
        let allowed = RATE_GRACE + Duration::from_secs_f64(self.received as f64 / min_rate as f64);
        tokio::time::Instant::from_std(self.started + allowed)
    }

    fn account(&mut self, rules: &BodyRules) -> Result<(), BodyFailure> {
        let needed = (self.received as usize).div_ceil(PERMIT_BYTES);
        if needed > self.held_permits {
            let more = (needed - self.held_permits) as u32;
            let permit = rules
                .budget
                .clone()
                .try_acquire_many_owned(more)
                .map_err(|_| BodyFailure::OverBudget)?;
            match &mut self.permits {
                Some(held) => held.merge(permit),
                None => self.permits = Some(permit),
            }
            self.held_permits = needed;
        }
        Ok(())
    }
}

/// The handler's view of the body.
pub struct GuardedBody {
    state: Arc<Mutex<State>>,
    rules: BodyRules,
}

/// The connection layer's hold on a request's body: it keeps the bytes' permits until the
/// answer is written and drains what the handler left.
pub struct BodyGuard {
    state: Arc<Mutex<State>>,
    rules: BodyRules,
}

/// Whether a request's body failed, for the layers of the router (a request extension).
#[derive(Clone)]
pub struct BodyStatus(Arc<Mutex<State>>);

impl BodyStatus {
    /// Why the body was cut off, if it was.
    pub fn failure(&self) -> Option<BodyFailure> {
        self.0.lock().unwrap_or_else(PoisonError::into_inner).failure.clone()
    }
}

/// The body error the handler sees.
#[derive(Debug, Error)]
#[error(transparent)]
pub struct GuardedBodyError(#[from] pub BodyFailure);

impl BodyGuard {
    /// Guards `body` under `rules`; the handler reads the returned body.
    pub fn new(body: Incoming, rules: BodyRules) -> (Self, GuardedBody) {
        let ended = body.is_end_stream();
        let state = Arc::new(Mutex::new(State {
            body,
            started: Instant::now(),
            received: 0,
            permits: None,
            held_permits: 0,
            deadline: None,
            failure: None,
            ended,
        }));
        (Self { state: state.clone(), rules: rules.clone() }, GuardedBody { state, rules })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Why the body was cut off, if it was.
    pub fn failure(&self) -> Option<BodyFailure> {
        self.lock().failure.clone()
    }

    /// A handle the router's layers use to see whether the body failed.
    pub fn status(&self) -> BodyStatus {
        BodyStatus(self.state.clone())
    }

    /// After the answer: if the body failed, the connection closes (the `body_failures` layer
    /// has made the answer); else what the handler left unread is drained (at most
    /// `drain_limit` bytes, at the minimum rate, within [`DRAIN_TIME`]), and the answer closes
    /// the connection when that does not finish.
    pub async fn finish(self, response: &mut Response, expects_continue: bool) {
        if self.failure().is_some() {
            close(response.headers_mut());
            return;
        }
        if self.lock().ended || self.lock().body.is_end_stream() {
            return;
        }
        // A client waiting for 100-continue has not sent its body: closing costs it nothing.
        if expects_continue || self.lock().body.size_hint().lower() > self.rules.drain_limit {
            close(response.headers_mut());
            return;
        }
        let drained = tokio::time::timeout(DRAIN_TIME, self.drain()).await;
        if !matches!(drained, Ok(true)) {
            close(response.headers_mut());
        }
    }

    async fn drain(&self) -> bool {
        let mut drained = 0u64;
        loop {
            let frame = poll_fn(|cx| {
                let mut state = self.lock();
                Pin::new(&mut state.body).poll_frame(cx)
            })
            .await;
            match frame {
                None => return true,
                Some(Ok(frame)) => {
                    drained += frame.data_ref().map_or(0, |d| d.len() as u64);
                    if drained > self.rules.drain_limit {
                        return false;
                    }
                }
                Some(Err(_)) => return false,
            }
        }
    }
}

impl Body for GuardedBody {
    type Data = Bytes;
    type Error = GuardedBodyError;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Self::Error>>> {
        let rules = self.rules.clone();
        let mut guard = self.state.lock().unwrap_or_else(PoisonError::into_inner);
        let state = &mut *guard;
        if let Some(failure) = &state.failure {
            return Poll::Ready(Some(Err(failure.clone().into())));
        }
        match Pin::new(&mut state.body).poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(data) = frame.data_ref() {
                    state.received += data.len() as u64;
                    if let Err(failure) = state.account(&rules) {
                        state.failure = Some(failure.clone());
                        return Poll::Ready(Some(Err(failure.into())));
                    }
                    if rules.min_body_rate > 0 {
                        let next = state.rate_deadline(rules.min_body_rate);
                        if let Some(sleep) = &mut state.deadline {
                            sleep.as_mut().reset(next);
                        }
                    }
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Ready(Some(Err(e))) => {
                let failure = BodyFailure::Malformed(e.to_string());
                state.failure = Some(failure.clone());
                Poll::Ready(Some(Err(failure.into())))
            }
            Poll::Ready(None) => {
                state.ended = true;
                Poll::Ready(None)
            }
            Poll::Pending => {
                if rules.min_body_rate > 0 {
                    let deadline = state.rate_deadline(rules.min_body_rate);
                    let sleep = state
                        .deadline
                        .get_or_insert_with(|| Box::pin(tokio::time::sleep_until(deadline)));
                    if sleep.as_mut().poll(cx).is_ready() {
                        let failure = BodyFailure::TooSlow { min_rate: rules.min_body_rate };
                        state.failure = Some(failure.clone());
                        return Poll::Ready(Some(Err(failure.into())));
                    }
                }
                Poll::Pending
            }
        }
    }

    fn is_end_stream(&self) -> bool {
        let state = self.state.lock().unwrap_or_else(PoisonError::into_inner);
        state.ended || state.body.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.state.lock().unwrap_or_else(PoisonError::into_inner).body.size_hint()
    }
}
