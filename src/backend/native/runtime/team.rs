//! A team of spinning threads for the native kernels' parallel loops.
//!
//! A forward pass runs some seventy layers, each one parallel loop of a few hundred
//! microseconds at most. On rayon's pool each loop wakes a sleeping worker (a futex wake, on a
//! virtual machine an interrupt between cores) and puts it back to sleep after: profiled, the
//! scheduler took about a tenth of the bf16 forward. The team's helpers instead spin after each
//! loop, watching for the next one, as OpenMP runtimes do, but only while a plan runs (inside
//! [`scope`]) and for at most [`SPIN`]: once no plan runs they sleep at once, leaving the cores
//! to what comes between inferences (decoding the next image, answering), and an idle service
//! costs no CPU.
//!
//! Loops use the team only inside [`scope`] (the bf16 channels-last plan, whose every loop is
//! one of these): elsewhere the f32 products run on the `gemm` crate's rayon threads, which a
//! spinning helper would only slow down. One caller drives the team at a time
//! ([`Team::for_each_index`] takes it with `try_lock`); another caller meanwhile, or a loop
//! nested in a team loop, runs on rayon. `TRIGRASP_CPU_POOL=rayon` sends every loop to rayon
//! (to compare the two).

use std::any::Any;
use std::cell::Cell;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, OnceLock, PoisonError};
use std::time::{Duration, Instant};

/// How long a helper keeps watching for the next loop before it sleeps.
pub const SPIN: Duration = Duration::from_millis(2);

/// The environment variable choosing the pool of the parallel loops: `team` (the default) or
/// `rayon`.
pub const POOL_ENV: &str = "TRIGRASP_CPU_POOL";

/// `mutex` locked, whether or not a panic poisoned it: every value behind the team's locks
/// stays valid across a panic (bodies' panics are caught before they reach one).
fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

/// One parallel loop: `body(i)` for every `i < count`, each index claimed once.
struct Ticket {
    /// The loop body, borrowed from the caller's frame (see [`Team::for_each_index`]'s SAFETY).
    body: *const (dyn Fn(usize) + Sync + 'static),
    count: usize,
    /// The next index to claim.
    next: AtomicUsize,
    /// Indices whose body has returned (or panicked).
    finished: AtomicUsize,
    /// The first panic of a body on a helper, rethrown by the caller.
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

impl Ticket {
    /// Claims and runs indices until none is left; the calls that panicked are caught.
    fn work(&self) {
        loop {
            let i = self.next.fetch_add(1, Ordering::Relaxed);
            if i >= self.count {
                return;
            }
            // SAFETY: an index below `count` was claimed, so the caller is still waiting for
            // it and the body it borrows lives until `finished` counts this call.
            let body = unsafe { &*self.body };
            if let Err(payload) = catch_unwind(AssertUnwindSafe(|| body(i))) {
                lock(&self.panic).get_or_insert(payload);
            }
            self.finished.fetch_add(1, Ordering::Release);
        }
    }
}

// SAFETY: the body is `Sync` and called only while its caller waits (see `work`); the rest
// is atomics and a mutex.
unsafe impl Send for Ticket {}
// SAFETY: as for `Send`.
unsafe impl Sync for Ticket {}

/// What the caller and the helpers share.
struct Shared {
    /// The current loop; replaced by each new one.
    ticket: Mutex<Option<Arc<Ticket>>>,
    /// Bumped for every new loop: helpers watch it.
    generation: AtomicUsize,
    /// Helpers asleep on `wake`.
    sleepers: AtomicUsize,
    /// Set when the team is dropped: the helpers end.
    shutdown: AtomicBool,
    /// Plan runs inside [`scope`] now: helpers spin only while there is one.
    scopes: AtomicUsize,
    sleep: Mutex<()>,
    wake: Condvar,
}

/// A caller thread plus `size - 1` spinning helper threads.
pub struct Team {
    shared: Arc<Shared>,
    /// Held by the thread driving the team.
    driver: Mutex<()>,
    size: usize,
}

thread_local! {
    /// Whether this thread is a team helper (a loop inside a loop runs on rayon).
    static IS_HELPER: Cell<bool> = const { Cell::new(false) };
    /// Whether this thread's loops may use the team (inside [`scope`]).
    static IN_SCOPE: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with this thread's parallel loops ([`for_each_index`], [`for_each_chunk_mut`]) on
/// the process's team, its helpers spinning between them.
pub fn scope<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool, Option<&'static Team>);
    impl Drop for Restore {
        fn drop(&mut self) {
            IN_SCOPE.set(self.0);
            if let Some(team) = self.1 {
                team.shared.scopes.fetch_sub(1, Ordering::SeqCst);
            }
        }
    }
    let team = Team::global();
    if let Some(team) = team {
        team.shared.scopes.fetch_add(1, Ordering::SeqCst);
    }
    let _restore = Restore(IN_SCOPE.replace(true), team);
    f()
}

/// `f()`, inside [`scope`] where `enabled` (a plan whose loops run on the team), else as it is.
pub fn scope_if<R>(enabled: bool, f: impl FnOnce() -> R) -> R {
    match enabled {
        true => scope(f),
        false => f(),
    }
}

impl Team {
    /// The process's team, sized like rayon's global pool, made on first use; `None` under
    /// `TRIGRASP_CPU_POOL=rayon` or with one thread.
    pub fn global() -> Option<&'static Team> {
        static TEAM: OnceLock<Option<Team>> = OnceLock::new();
        TEAM.get_or_init(|| {
            let rayon_chosen =
                std::env::var(POOL_ENV).is_ok_and(|v| v.eq_ignore_ascii_case("rayon"));
            let size = rayon::current_num_threads();
            (!rayon_chosen && size > 1).then(|| Team::new(size))
        })
        .as_ref()
    }

    /// A team of `size` threads: the caller and `size - 1` helpers, started now (they inherit
    /// the calling thread's priority).
    pub fn new(size: usize) -> Team {
        let shared = Arc::new(Shared {
            ticket: Mutex::new(None),
            generation: AtomicUsize::new(0),
            sleepers: AtomicUsize::new(0),
            shutdown: AtomicBool::new(false),
            scopes: AtomicUsize::new(0),
            sleep: Mutex::new(()),
            wake: Condvar::new(),
        });
        for index in 1..size.max(1) {
            let shared = Arc::clone(&shared);
            let spawned = std::thread::Builder::new()
                .name(format!("trigrasp-team-{index}"))
                .spawn(move || helper(&shared));
            // A helper that could not start only leaves its share to the others.
            drop(spawned);
        }
        Team { shared, driver: Mutex::new(()), size: size.max(1) }
    }

    /// Threads of the team, the caller included.
    pub fn size(&self) -> usize {
        self.size
    }

    /// `body(i)` for every `i < count`, spread over the team, returning once all have run; a
    /// panic of a body is rethrown here after every other call has returned. Where the team is
    /// busy (another caller, or this is a helper inside a loop) the loop runs on rayon.
    pub fn for_each_index(&self, count: usize, body: &(dyn Fn(usize) + Sync)) {
        use rayon::prelude::*;
        if count <= 1 {
            (0..count).for_each(body);
            return;
        }
        let guard = match IS_HELPER.get() {
            true => None,
            false => self.driver.try_lock().ok(),
        };
        let Some(_driving) = guard else {
            (0..count).into_par_iter().for_each(body);
            return;
        };
        // SAFETY: only the lifetime is erased. The pointer is dereferenced only by
        // `Ticket::work` for an index it claimed below `count`, and this function returns (or
        // unwinds) only after `finished` counts every such call: no call of `body` outlives this
        // frame. A helper that keeps the ticket longer finds no index left and never reads it.
        let body: *const (dyn Fn(usize) + Sync + 'static) =
            unsafe { std::mem::transmute::<*const (dyn Fn(usize) + Sync + '_), _>(body) };
        let ticket = Arc::new(Ticket {
            body,
            count,
            next: AtomicUsize::new(0),
            finished: AtomicUsize::new(0),
            panic: Mutex::new(None),
        });
        let shared = &self.shared;
        *lock(&shared.ticket) = Some(Arc::clone(&ticket));
        shared.generation.fetch_add(1, Ordering::SeqCst);
        if shared.sleepers.load(Ordering::SeqCst) > 0 {
            let _sleep = lock(&shared.sleep);
            shared.wake.notify_all();
        }
        ticket.work();
        let mut spins = 0u32;
        while ticket.finished.load(Ordering::Acquire) < count {
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(1024) {
                // A helper preempted mid-call: let it run.
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
        lock(&shared.ticket).take();
        let panicked = lock(&ticket.panic).take();
        if let Some(payload) = panicked {
            resume_unwind(payload);
        }
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        let shared = &self.shared;
        shared.shutdown.store(true, Ordering::SeqCst);
        shared.generation.fetch_add(1, Ordering::SeqCst);
        let _sleep = lock(&shared.sleep);
        shared.wake.notify_all();
    }
}

/// A helper's life: watch for new loops, work on each; sleep once no plan runs, or after
/// [`SPIN`] without a loop.
fn helper(shared: &Shared) {
    IS_HELPER.set(true);
    let mut seen = shared.generation.load(Ordering::SeqCst);
    while !shared.shutdown.load(Ordering::Acquire) {
        let started = Instant::now();
        let mut spins = 0u32;
        while shared.generation.load(Ordering::Acquire) == seen {
            spins = spins.wrapping_add(1);
            let resting = || shared.scopes.load(Ordering::Relaxed) == 0 || started.elapsed() > SPIN;
            if spins.is_multiple_of(256) && resting() {
                let mut sleep = lock(&shared.sleep);
                shared.sleepers.fetch_add(1, Ordering::SeqCst);
                while shared.generation.load(Ordering::SeqCst) == seen {
                    sleep = shared.wake.wait(sleep).unwrap_or_else(PoisonError::into_inner);
                }
                shared.sleepers.fetch_sub(1, Ordering::SeqCst);
                break;
            }
            if spins.is_multiple_of(256) {
                // Where the cores are shared with other work, let it run: a spinning helper
                // would take its time slices (and so the driver's).
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
        seen = shared.generation.load(Ordering::Acquire);
        let ticket = lock(&shared.ticket).clone();
        if let Some(ticket) = ticket {
            ticket.work();
        }
    }
}

/// The threads of the team this thread's loops run on: inside [`scope`], where the process has
/// a team and this thread may drive it; `None` where loops run on rayon.
pub fn size_here() -> Option<usize> {
    let here = IN_SCOPE.get() && !IS_HELPER.get();
    here.then(Team::global).flatten().map(Team::size)
}

/// `body(i)` for every `i < count`: on the process's team inside [`scope`] (where it has
/// one), else on rayon.
pub fn for_each_index(count: usize, body: impl Fn(usize) + Sync) {
    use rayon::prelude::*;
    match IN_SCOPE.get().then(Team::global).flatten() {
        Some(team) => team.for_each_index(count, &body),
        None => (0..count).into_par_iter().for_each(&body),
    }
}

/// `body((index, chunk))` for each `chunk_len`-long piece of `data` (the last may be shorter),
/// spread like [`for_each_index`].
pub fn for_each_chunk_mut<T: Send>(
    data: &mut [T],
    chunk_len: usize,
    body: impl Fn((usize, &mut [T])) + Sync,
) {
    let chunk_len = chunk_len.max(1);
    let (len, base) = (data.len(), SharedSlice(data.as_mut_ptr()));
    let base = &base;
    for_each_index(len.div_ceil(chunk_len), |i| {
        let start = i * chunk_len;
        let n = chunk_len.min(len - start);
        // SAFETY: each index is run once, so the pieces `start..start + n` handed out are
        // disjoint and inside `data`, which this call borrows mutably until every body returns.
        let chunk = unsafe { std::slice::from_raw_parts_mut(base.0.add(start), n) };
        body((i, chunk));
    });
}

/// A slice's base pointer shared by the bodies of one loop, each taking its own piece.
struct SharedSlice<T>(*mut T);
// SAFETY: the bodies touch disjoint pieces of the slice (see `for_each_chunk_mut`), and `T` is
// `Send`, so handing pieces to other threads is what `par_chunks_mut` does.
unsafe impl<T: Send> Sync for SharedSlice<T> {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_index_runs_once() {
        let team = Team::new(3);
        for count in [0usize, 1, 2, 7, 1000] {
            let runs: Vec<AtomicUsize> = (0..count).map(|_| AtomicUsize::new(0)).collect();
            team.for_each_index(count, &|i| {
                runs[i].fetch_add(1, Ordering::Relaxed);
            });
            assert!(runs.iter().all(|r| r.load(Ordering::Relaxed) == 1), "count {count}");
        }
    }

    #[test]
    fn inside_a_scope_loops_run_back_to_back_on_the_global_team() {
        // The global team exists wherever rayon has more than one thread (CI has two cores).
        if rayon::current_num_threads() > 1 && std::env::var(POOL_ENV).is_err() {
            assert!(Team::global().is_some());
        }
        let sum = AtomicUsize::new(0);
        scope(|| {
            assert_eq!(size_here(), Team::global().map(Team::size));
            for round in 0..2000 {
                for_each_index(3, |i| {
                    sum.fetch_add(round * 3 + i, Ordering::Relaxed);
                });
            }
        });
        assert_eq!(sum.load(Ordering::Relaxed), (0..6000).sum::<usize>());
        assert_eq!(size_here(), None, "outside a scope loops run on rayon");
    }

    #[test]
    fn loops_after_the_helpers_slept_still_finish() {
        let team = Team::new(2);
        let sum = AtomicUsize::new(0);
        team.for_each_index(64, &|i| {
            sum.fetch_add(i, Ordering::Relaxed);
        });
        std::thread::sleep(SPIN * 3);
        team.for_each_index(64, &|i| {
            sum.fetch_add(i, Ordering::Relaxed);
        });
        assert_eq!(sum.load(Ordering::Relaxed), 2 * (0..64).sum::<usize>());
    }

    #[test]
    fn a_panic_in_a_body_reaches_the_caller_after_the_loop() {
        let team = Team::new(2);
        let finished = AtomicUsize::new(0);
        let result = catch_unwind(AssertUnwindSafe(|| {
            team.for_each_index(100, &|i| {
                if i == 37 {
                    panic!("body 37");
                }
                finished.fetch_add(1, Ordering::Relaxed);
            })
        }));
        assert!(result.is_err());
        assert_eq!(finished.load(Ordering::Relaxed), 99);
        // The team still works.
        let again = AtomicUsize::new(0);
        team.for_each_index(10, &|_| {
            again.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(again.load(Ordering::Relaxed), 10);
    }

    #[test]
    fn concurrent_callers_and_nested_loops_all_finish() {
        let team = Arc::new(Team::new(2));
        let total = Arc::new(AtomicUsize::new(0));
        let callers: Vec<_> = (0..3)
            .map(|_| {
                let (team, total) = (Arc::clone(&team), Arc::clone(&total));
                std::thread::spawn(move || {
                    for _ in 0..50 {
                        team.for_each_index(8, &|_| {
                            team.for_each_index(4, &|_| {
                                total.fetch_add(1, Ordering::Relaxed);
                            });
                        });
                    }
                })
            })
            .collect();
        for caller in callers {
            caller.join().unwrap();
        }
        assert_eq!(total.load(Ordering::Relaxed), 3 * 50 * 8 * 4);
    }

    #[test]
    fn chunks_cover_the_slice_once() {
        let mut data = vec![0u32; 1003];
        for_each_chunk_mut(&mut data, 100, |(i, chunk)| {
            assert!(chunk.len() == 100 || (i == 10 && chunk.len() == 3));
            chunk.iter_mut().for_each(|v| *v += 1 + i as u32);
        });
        assert!(data.iter().enumerate().all(|(j, &v)| v == 1 + (j / 100) as u32));
    }
}
