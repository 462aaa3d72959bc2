//! The connection layer: the service's own accept loop around hyper's HTTP/1.1 connections,
//! so that a hostile network cannot take the service down.
//!
//! - a cap on open connections (`--max-connections`, lowered to the descriptor limit, which is
//!   raised to its hard limit first); at the cap the oldest connection with no request in
//!   progress is closed for the new one, and when every one is busy the new one gets 503
//!   `overloaded` and is closed (`registry`);
//! - a header timeout (hyper's, counted from the connection's opening or its previous answer;
//!   the connection then gets a 408 `header_timeout` JSON answer as it closes) and an idle
//!   keep-alive timeout;
//! - request bodies under a minimum rate and a memory bound over all requests, drained after
//!   an answer that did not read them or else closed with `Connection: close` (`body`);
//! - the protocol layer's own empty 400 / 414 / 431 answers replaced by the error JSON (`io`);
//! - accept errors (no descriptor left) logged at most once a second, with a short pause;
//! - drain: after the stop signal no connection is accepted, every answer says
//!   `Connection: close`, idle connections get [`DRAIN_IDLE_GRACE`] to send a request already
//!   on its way, then each connection closes once its answer is out.
#![deny(clippy::undocumented_unsafe_blocks)]

pub mod body;
pub mod io;
pub mod registry;

use std::convert::Infallible;
use std::future::Future;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::Request;
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::Response;
use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio::task::JoinSet;
use tower::ServiceExt;

use self::body::{close, BodyGuard, BodyRules, BodyStatus};
use self::io::{error_answer, TrackedIo};
use self::registry::{Admission, ConnShared, Registry, Slot};
use super::metrics::ConnectionEvent;
use super::state::AppState;

/// Time idle connections keep after the stop signal, for a request already sent.
pub const DRAIN_IDLE_GRACE: Duration = Duration::from_millis(500);
/// Descriptors kept for everything but client connections (weights, logs, accept retries).
pub const RESERVED_DESCRIPTORS: u64 = 128;
/// Pause after a failed accept (no descriptor left), so the loop does not spin.
const ACCEPT_ERROR_PAUSE: Duration = Duration::from_millis(50);
/// How often a connection checks its idle time.
const IDLE_CHECK: Duration = Duration::from_millis(250);

/// Raises the soft limit on open files to the hard limit; returns the soft limit in force.
pub fn raise_descriptor_limit() -> Option<u64> {
    let mut limit = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit writes into the struct passed, which lives for the call.
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit) } != 0 {
        return None;
    }
    if limit.rlim_cur < limit.rlim_max {
        let raised = libc::rlimit { rlim_cur: limit.rlim_max, rlim_max: limit.rlim_max };
        // SAFETY: setrlimit only reads the struct passed, which lives for the call.
        if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } == 0 {
            limit.rlim_cur = limit.rlim_max;
        }
    }
    Some(limit.rlim_cur)
}

/// The connection cap in force: the configured one, or fewer if the descriptor limit
/// (`soft_limit`) leaves less room after [`RESERVED_DESCRIPTORS`].
pub fn connection_cap(configured: usize, soft_limit: Option<u64>) -> usize {
    match soft_limit {
        Some(limit) => {
            let room = limit.saturating_sub(RESERVED_DESCRIPTORS).max(1);
            configured.min(usize::try_from(room).unwrap_or(usize::MAX))
        }
        None => configured,
    }
}

/// What every connection task shares.
struct Context {
    app: Router,
    state: AppState,
    http: hyper::server::conn::http1::Builder,
    rules: BodyRules,
    /// Set once the service drains: every answer closes its connection.
    closing: AtomicBool,
}

impl Context {
    fn closing(&self) -> bool {
        self.closing.load(Ordering::Acquire) || self.state.phase() == super::Phase::Draining
    }

    async fn handle(&self, request: hyper::Request<Incoming>, conn: &Arc<ConnShared>) -> Response {
        let _active = conn.start_request();
        let expects_continue = request
            .headers()
            .get(header::EXPECT)
            .is_some_and(|v| v.as_bytes().eq_ignore_ascii_case(b"100-continue"));
        let (mut parts, body) = request.into_parts();
        let (guard, body) = BodyGuard::new(body, self.rules.clone());
        parts.extensions.insert(guard.status());
        let request = Request::from_parts(parts, axum::body::Body::new(body));
        let mut response = match self.app.clone().oneshot(request).await {
            Ok(response) => response,
            Err(never) => match never {},
        };
        guard.finish(&mut response, expects_continue).await;
        if self.closing() {
            close(response.headers_mut());
        }
        response
    }
}

/// The innermost layer: an answer made while the body failed (too slow, over the memory
/// bound, malformed) is replaced by that failure's answer, which closes the connection.
pub async fn body_failures(
    axum::extract::State(state): axum::extract::State<AppState>,
    request: Request,
    next: Next,
) -> Response {
    let status = request.extensions().get::<BodyStatus>().cloned();
    let response = next.run(request).await;
    match status.and_then(|s| s.failure()) {
        Some(failure) => failure.answer(state.config().retry_after_s),
        None => response,
    }
}

/// Serves `app` on `listener` until `stop` resolves, then drains (module doc) and returns when
/// every connection has closed.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    state: AppState,
    stop: impl Future<Output = ()>,
) -> std::io::Result<()> {
    let limits = state.config().connections.clone();
    let soft_limit = raise_descriptor_limit();
    let cap = connection_cap(limits.max_connections, soft_limit);
    if cap < limits.max_connections {
        tracing::warn!(
            configured = limits.max_connections,
            cap,
            descriptor_limit = soft_limit.unwrap_or(0),
            "connection cap lowered to fit the descriptor limit"
        );
    }
    let registry = Registry::new(cap);
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new()).header_read_timeout(limits.header_timeout).keep_alive(true);
    let rules = BodyRules {
        min_body_rate: limits.min_body_rate,
        budget: state.body_budget().clone(),
        drain_limit: state.config().max_body_bytes as u64,
    };
    let context =
        Arc::new(Context { app, state: state.clone(), http, rules, closing: false.into() });
    let (drain_tx, drain_rx) = watch::channel(false);
    let mut tasks = JoinSet::new();
    let mut last_accept_error: Option<Instant> = None;
    let lingering = Arc::new(AtomicUsize::new(0));
    tokio::pin!(stop);
    loop {
        let accepted = tokio::select! {
            biased;
            () = &mut stop => break,
            accepted = listener.accept() => accepted,
        };
        while tasks.try_join_next().is_some() {}
        let stream = match accepted {
            Ok((stream, _peer)) => stream,
            Err(e) if is_connection_error(&e) => continue,
            Err(e) => {
                state.metrics().record_accept_error();
                if last_accept_error.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
                    tracing::error!(error = %e, "accept failed (connections are closed as their timeouts pass)");
                    last_accept_error = Some(Instant::now());
                }
                tokio::time::sleep(ACCEPT_ERROR_PAUSE).await;
                continue;
            }
        };
        let (conn, slot) = match registry.admit() {
            Admission::Admitted(conn, slot) => (conn, slot),
            Admission::AdmittedByEviction(conn, slot) => {
                state.metrics().record_connection(ConnectionEvent::Evicted);
                (conn, slot)
            }
            Admission::Refused => {
                state.metrics().record_connection(ConnectionEvent::Refused);
                refuse(stream, cap, state.config().retry_after_s, &lingering);
                continue;
            }
        };
        state.metrics().record_connection(ConnectionEvent::Accepted);
        tasks.spawn(serve_connection(stream, conn, slot, context.clone(), drain_rx.clone()));
    }
    context.closing.store(true, Ordering::Release);
    // Connections the kernel has completed but the loop not yet taken would be reset with the
    // listener: take them too (their answers close them).
    // (A zero timeout polls the accept once: only what is already there.)
    while let Ok(Ok((stream, _))) = tokio::time::timeout(Duration::ZERO, listener.accept()).await {
        if let Admission::Admitted(conn, slot) | Admission::AdmittedByEviction(conn, slot) =
            registry.admit()
        {
            tasks.spawn(serve_connection(stream, conn, slot, context.clone(), drain_rx.clone()));
        }
    }
    drop(listener);
    let _ = drain_tx.send(true);
    while tasks.join_next().await.is_some() {}
    Ok(())
}

/// Errors of one connection, not of the listener.
fn is_connection_error(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::ConnectionRefused
            | std::io::ErrorKind::ConnectionAborted
            | std::io::ErrorKind::ConnectionReset
    )
}

/// Refused connections being answered at once; beyond it they are closed without waiting.
const MAX_LINGERING: usize = 64;
/// How long a refused connection is given to read its 503.
const LINGER: Duration = Duration::from_secs(1);

/// Answers a connection over the cap with 503 and closes it: the answer, then end of writing,
/// then its request read and dropped for at most [`LINGER`] (closing on unread bytes would
/// reset the connection and lose the answer); only [`MAX_LINGERING`] at once.
fn refuse(stream: TcpStream, cap: usize, retry_after_s: u64, lingering: &Arc<AtomicUsize>) {
    let answer = error_answer(
        StatusCode::SERVICE_UNAVAILABLE.as_u16(),
        "overloaded",
        format!("the service has {cap} connections open, each with a request in progress; retry after {retry_after_s} s"),
        Some(retry_after_s),
    );
    if lingering.fetch_add(1, Ordering::AcqRel) >= MAX_LINGERING {
        lingering.fetch_sub(1, Ordering::AcqRel);
        let _ = stream.try_write(&answer);
        return;
    }
    let lingering = lingering.clone();
    tokio::spawn(async move {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut stream = stream;
        let _ = tokio::time::timeout(LINGER, async {
            stream.write_all(&answer).await?;
            stream.shutdown().await?;
            let mut sink = [0u8; 4096];
            while stream.read(&mut sink).await? > 0 {}
            Ok::<_, std::io::Error>(())
        })
        .await;
        lingering.fetch_sub(1, Ordering::AcqRel);
    });
}

async fn serve_connection(
    stream: TcpStream,
    conn: Arc<ConnShared>,
    slot: Slot,
    context: Arc<Context>,
    mut drain: watch::Receiver<bool>,
) {
    let _slot = slot;
    let metrics = context.state.metrics();
    let _open = metrics.open_connection();
    let _ = stream.set_nodelay(true);
    let limits = &context.state.config().connections;
    let io = TokioIo::new(TrackedIo::new(stream, conn.clone(), limits.header_timeout.as_millis()));
    let service = {
        let (context, conn) = (context.clone(), conn.clone());
        hyper::service::service_fn(move |request| {
            let (context, conn) = (context.clone(), conn.clone());
            async move { Ok::<_, Infallible>(context.handle(request, &conn).await) }
        })
    };
    let connection = context.http.serve_connection(io, service);
    tokio::pin!(connection);
    let mut tick = tokio::time::interval(IDLE_CHECK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut drain_deadline: Option<tokio::time::Instant> = None;
    let mut shutting_down = false;
    let result = loop {
        tokio::select! {
            result = connection.as_mut() => break result,
            () = conn.evict.notified() => return,
            changed = drain.changed(), if drain_deadline.is_none() => {
                if changed.is_err() || *drain.borrow() {
                    drain_deadline = Some(tokio::time::Instant::now() + DRAIN_IDLE_GRACE);
                }
            }
            _ = tick.tick(), if !shutting_down => {
                let idle = !conn.busy() && conn.idle_for() >= limits.keep_alive_timeout;
                // Draining: a busy connection closes after its answer (which says so); an idle
                // one once it has been quiet for the grace, so a request already sent is served.
                let drained = drain_deadline.is_some_and(|d| tokio::time::Instant::now() >= d)
                    && !conn.busy()
                    && conn.idle_for() >= DRAIN_IDLE_GRACE;
                if idle && !drained {
                    metrics.record_connection(ConnectionEvent::IdleClosed);
                }
                if idle || drained {
                    // Idle: closes now.
                    connection.as_mut().graceful_shutdown();
                    shutting_down = true;
                }
            }
        }
    };
    if let Err(e) = result {
        if e.is_timeout() {
            // The IO answers 408 as it drops, right after this.
            conn.header_timed_out.store(true, Ordering::Release);
            metrics.record_connection(ConnectionEvent::HeaderTimeout);
        } else if e.is_parse() || e.is_parse_too_large() {
            metrics.record_connection(ConnectionEvent::ProtocolError);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cap_fits_the_descriptor_limit() {
        assert_eq!(connection_cap(4096, Some(1_048_576)), 4096);
        assert_eq!(connection_cap(4096, Some(1024)), 1024 - RESERVED_DESCRIPTORS as usize);
        assert_eq!(connection_cap(4096, Some(10)), 1);
        assert_eq!(connection_cap(4096, None), 4096);
    }

    #[test]
    fn the_descriptor_limit_is_raised_to_the_hard_limit() {
        let soft = raise_descriptor_limit().expect("getrlimit works on Linux");
        let mut limit = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        // SAFETY: getrlimit writes into the struct passed, which lives for the call.
        assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit) }, 0);
        assert_eq!(soft, limit.rlim_cur);
        assert!(limit.rlim_cur == limit.rlim_max || limit.rlim_max == libc::RLIM_INFINITY);
    }
}
