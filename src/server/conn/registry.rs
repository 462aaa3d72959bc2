//! The open connections: how many, which have a request in progress, when each last moved a
//! byte. At the connection cap the oldest connection with no request in progress is asked to
//! close (a stalled or idle one), so that a flood of connections that never finish their
//! headers cannot lock out probes and clients.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use tokio::sync::Notify;

/// What one connection shares with the registry, its IO and its request handling.
#[derive(Debug)]
pub struct ConnShared {
    /// Requests being handled on it now.
    active: AtomicUsize,
    /// Milliseconds since the registry's epoch when it last read or wrote a byte, or finished
    /// a request.
    last_activity_ms: AtomicU64,
    /// Set when the registry wants it closed.
    evicted: AtomicBool,
    /// Wakes its task when evicted.
    pub evict: Notify,
    /// Set by its task when the headers did not arrive in time (its IO then answers 408).
    pub header_timed_out: AtomicBool,
    epoch: Instant,
}

impl ConnShared {
    fn new(epoch: Instant) -> Self {
        let shared = Self {
            active: AtomicUsize::new(0),
            last_activity_ms: AtomicU64::new(0),
            evicted: AtomicBool::new(false),
            evict: Notify::new(),
            header_timed_out: AtomicBool::new(false),
            epoch,
        };
        shared.touch();
        shared
    }

    /// Records that bytes moved now.
    pub fn touch(&self) {
        let ms = self.epoch.elapsed().as_millis() as u64;
        self.last_activity_ms.store(ms, Ordering::Relaxed);
    }

    /// Time since bytes last moved.
    pub fn idle_for(&self) -> Duration {
        let now = self.epoch.elapsed().as_millis() as u64;
        Duration::from_millis(now.saturating_sub(self.last_activity_ms.load(Ordering::Relaxed)))
    }

    /// Whether a request is being handled.
    pub fn busy(&self) -> bool {
        self.active.load(Ordering::Acquire) > 0
    }

    /// Counts a request as in progress until the guard drops.
    pub fn start_request(self: &Arc<Self>) -> ActiveRequest {
        self.active.fetch_add(1, Ordering::AcqRel);
        ActiveRequest(self.clone())
    }

    /// Whether the registry asked it to close.
    pub fn is_evicted(&self) -> bool {
        self.evicted.load(Ordering::Acquire)
    }

    fn evict(&self) {
        self.evicted.store(true, Ordering::Release);
        self.evict.notify_one();
    }
}

/// A request in progress on a connection.
pub struct ActiveRequest(Arc<ConnShared>);

impl Drop for ActiveRequest {
    fn drop(&mut self) {
        self.0.touch();
        self.0.active.fetch_sub(1, Ordering::AcqRel);
    }
}

/// What the registry did with a new connection.
#[derive(Debug)]
pub enum Admission {
    /// Admitted (its shared state and its slot, which frees on drop).
    Admitted(Arc<ConnShared>, Slot),
    /// Admitted after asking the oldest connection with no request in progress to close.
    AdmittedByEviction(Arc<ConnShared>, Slot),
    /// At the cap with every connection busy: refuse it.
    Refused,
}

#[derive(Debug, Default)]
struct Table {
    next_id: u64,
    open: BTreeMap<u64, Arc<ConnShared>>,
}

/// The open connections, shared by the accept loop and the connection tasks.
#[derive(Clone, Debug)]
pub struct Registry {
    table: Arc<Mutex<Table>>,
    capacity: usize,
    epoch: Instant,
}

/// A connection's place in the registry; dropping it frees the place.
#[derive(Debug)]
pub struct Slot {
    id: u64,
    table: Arc<Mutex<Table>>,
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.table.lock().unwrap_or_else(PoisonError::into_inner).open.remove(&self.id);
    }
}

impl Registry {
    /// A registry for at most `capacity` connections.
    pub fn new(capacity: usize) -> Self {
        Self { table: Arc::default(), capacity: capacity.max(1), epoch: Instant::now() }
    }

    /// Connections open now.
    pub fn open(&self) -> usize {
        self.table.lock().unwrap_or_else(PoisonError::into_inner).open.len()
    }

    /// The cap.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Admits a new connection (see [`Admission`]). Connections already asked to close still
    /// count until their task ends, so a burst cannot overshoot the cap by more than those.
    pub fn admit(&self) -> Admission {
        let mut table = self.table.lock().unwrap_or_else(PoisonError::into_inner);
        let live = table.open.values().filter(|c| !c.is_evicted()).count();
        let evicted = if live >= self.capacity {
            // Oldest first: a flood's connections are older than the probe that arrives after it.
            match table.open.values().find(|c| !c.is_evicted() && !c.busy()) {
                Some(victim) => {
                    victim.evict();
                    true
                }
                None => return Admission::Refused,
            }
        } else {
            false
        };
        let id = table.next_id;
        table.next_id += 1;
        let shared = Arc::new(ConnShared::new(self.epoch));
        table.open.insert(id, shared.clone());
        let slot = Slot { id, table: self.table.clone() };
        if evicted {
            Admission::AdmittedByEviction(shared, slot)
        } else {
            Admission::Admitted(shared, slot)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn admitted(a: Admission) -> (Arc<ConnShared>, Slot) {
        match a {
            Admission::Admitted(c, s) | Admission::AdmittedByEviction(c, s) => (c, s),
            Admission::Refused => panic!("refused"),
        }
    }

    #[test]
    fn at_the_cap_the_oldest_idle_connection_makes_room_and_busy_ones_stay() {
        let registry = Registry::new(3);
        let (first, _s1) = admitted(registry.admit());
        let (second, _s2) = admitted(registry.admit());
        let (third, _s3) = admitted(registry.admit());
        let _busy = first.start_request();
        // Full: the oldest connection without a request (the second) is asked to close.
        let (fourth, s4) = match registry.admit() {
            Admission::AdmittedByEviction(c, s) => (c, s),
            other => panic!("{other:?}"),
        };
        assert!(!first.is_evicted() && second.is_evicted() && !third.is_evicted());
        assert_eq!(registry.open(), 4, "the evicted one counts until its task ends");
        let _busy3 = third.start_request();
        let _busy4 = fourth.start_request();
        assert!(matches!(registry.admit(), Admission::Refused), "every live one is busy");
        drop(_busy4);
        assert!(matches!(registry.admit(), Admission::AdmittedByEviction(..)));
        assert!(fourth.is_evicted());
        // (That admission's slot dropped with it.) The evicted fourth's task ends:
        drop(s4);
        assert_eq!(registry.open(), 3);
    }

    #[test]
    fn slots_free_on_drop_and_requests_mark_activity() {
        let registry = Registry::new(2);
        let (conn, slot) = admitted(registry.admit());
        assert!(!conn.busy());
        let request = conn.start_request();
        assert!(conn.busy());
        drop(request);
        assert!(!conn.busy() && conn.idle_for() < Duration::from_secs(1));
        drop(slot);
        assert_eq!(registry.open(), 0);
    }
}
