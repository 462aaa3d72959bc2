//! The runtime room of the native backend: what every kernel and layer runs on, and nothing of
//! their arithmetic. The thread team (`team.rs`: workers kept for the process, scoped fork-join
//! over chunks and indices), the buffers reused between calls (`scratch.rs`: [`ConvScratch`]
//! per caller, per-thread buffers, the padded-plane layout), and how a layer's pixels split
//! into tasks (`tasks.rs`).
//!
//! May import: `std`, `crate::tensor`, `crate::ops` and external crates, never another room
//! of `backend::native` (the kernels, layers, channels-last path and planner all use this one).
//!
//! [`ConvScratch`]: scratch::ConvScratch

pub mod scratch;
pub(crate) mod tasks;
pub mod team;

/// `f((index, chunk))` for each `chunk_len`-long piece of `data`: spread over the threads where
/// `parallel` ([`team::for_each_chunk_mut`]: the team inside [`team::scope`], else rayon), else
/// in order on the calling thread.
pub(crate) fn for_each_chunk<T: Send>(
    data: &mut [T],
    chunk_len: usize,
    parallel: bool,
    f: impl Fn((usize, &mut [T])) + Sync + Send,
) {
    if parallel {
        team::for_each_chunk_mut(data, chunk_len, f);
    } else {
        data.chunks_mut(chunk_len).enumerate().for_each(f);
    }
}

/// `f(i)` for each `i < count`: spread over the threads where `parallel` (as
/// [`for_each_chunk`] spreads its pieces), else in order on the calling thread.
pub(crate) fn for_each_index(count: usize, parallel: bool, f: impl Fn(usize) + Sync + Send) {
    if parallel {
        team::for_each_index(count, f);
    } else {
        (0..count).for_each(f);
    }
}
