//! Every buffer the native kernels reuse between calls, in two kinds:
//! - [`ConvScratch`], owned by the caller of [`crate::backend::native::conv2d_native_into`] (one per plan, one
//!   per point the heads are evaluated at): what a planar layer fills once and its parallel
//!   tasks then share (the im2col columns, the padded input, the per-tap sums, the Winograd
//!   tiles and products);
//! - [`ThreadScratch`], one per thread: what each task (a pixel chunk, a band, a plane) fills
//!   for itself while it runs.
//!
//! Both grow to the largest layer they meet, then allocate nothing.

use std::cell::RefCell;

/// The buffers of a planar convolution that its tasks share (im2col columns, the padded input,
/// a tap-sum tile): they grow to the largest layer once, then allocate nothing.
#[derive(Default)]
pub struct ConvScratch {
    /// The im2col matrix of the whole layer (`k x pixels`).
    pub(crate) columns: Vec<f32>,
    /// The zero-padded input (the f32 per-tap and Winograd paths).
    pub(crate) padded: Vec<f32>,
    /// The per-tap sums, as wide as the padded input.
    pub(crate) tile: Vec<f32>,
    /// The padded input as bf16 pairs (the bf16 per-tap path).
    pub(crate) pairs: Vec<u32>,
    /// Per-tap offsets into `pairs`.
    pub(crate) tap_offsets: Vec<usize>,
    /// A Winograd layer's transformed input tiles, 36 rows per input channel (`winograd`),
    /// where inputs are not kept ([`Self::keeping_inputs`]).
    pub(crate) winograd_tiles: Vec<f32>,
    /// Where inputs are kept: the last two inputs' transformed tiles, and which of the two was
    /// used last.
    pub(crate) winograd_kept: [KeptTiles; 2],
    pub(crate) winograd_recent: usize,
    /// Whether transformed inputs are kept between calls ([`Self::keeping_inputs`]).
    keep_inputs: bool,
    /// The caller's run ([`Self::next_run`]): kept tiles of another run never match.
    run: u64,
    /// A Winograd layer's products, 36 rows per output channel (`winograd`).
    pub(crate) winograd_products: Vec<f32>,
}

/// A zero-bordered buffer whose border is zeroed only when its layout `K` changes: every
/// use under one layout writes the same interior positions, so the rest stays zero.
pub(crate) struct ZeroedFor<K> {
    values: Vec<f32>,
    layout: Option<K>,
}

impl<K: Copy + PartialEq> ZeroedFor<K> {
    const fn new() -> Self {
        Self { values: Vec::new(), layout: None }
    }

    /// `len` values for `layout`: all zero when the last call's layout was another, else as
    /// that call left them.
    pub(crate) fn for_layout(&mut self, layout: K, len: usize) -> &mut [f32] {
        if self.layout != Some(layout) || self.values.len() < len {
            self.values.clear();
            self.values.resize(len, 0.0);
            self.layout = Some(layout);
        }
        &mut self.values[..len]
    }
}

/// One input's transformed Winograd tiles and what they were transformed from.
#[derive(Default)]
pub(crate) struct KeptTiles {
    pub(crate) key: Option<TilesKey>,
    pub(crate) values: Vec<f32>,
}

/// What a Winograd layer's transformed input depends on: the input's address and channels,
/// the tile layout (tiles across and down, padding, input size), and the caller's run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct TilesKey {
    pub(crate) input: usize,
    pub(crate) channels: (usize, usize),
    pub(crate) layout: [usize; 6],
    pub(crate) run: u64,
}

impl ConvScratch {
    /// A scratch that keeps the last two Winograd layers' transformed inputs, for a caller whose
    /// inputs stay unchanged between the writes that start each of its runs (a plan's arena:
    /// each value written once per run, before it is read), and which calls [`Self::next_run`]
    /// before those writes. The three heads' first layers read one input: the second and
    /// third skip its transform.
    pub fn keeping_inputs() -> Self {
        Self { keep_inputs: true, ..Self::default() }
    }

    /// Forgets every kept input: the caller's inputs are about to be rewritten.
    pub fn next_run(&mut self) {
        self.run += 1;
    }

    /// The key of a Winograd input under this scratch's run.
    pub(crate) fn tiles_key(
        &self,
        input: usize,
        channels: (usize, usize),
        layout: [usize; 6],
    ) -> TilesKey {
        TilesKey { input, channels, layout, run: self.run }
    }

    /// The buffer for the transformed tiles of `key`, and whether they must be computed (the
    /// buffer holds them already where they are kept); with the products' buffer.
    pub(crate) fn winograd_buffers(
        &mut self,
        key: TilesKey,
    ) -> (&mut Vec<f32>, bool, &mut Vec<f32>) {
        let products = &mut self.winograd_products;
        if !self.keep_inputs {
            return (&mut self.winograd_tiles, true, products);
        }
        let hit = self.winograd_kept.iter().position(|kept| kept.key == Some(key));
        let index = hit.unwrap_or(1 - self.winograd_recent);
        self.winograd_recent = index;
        let kept = &mut self.winograd_kept[index];
        kept.key = Some(key);
        (&mut kept.values, hit.is_none(), products)
    }
}

/// Each thread's own buffers, one cell each: a kernel borrows only its own, so a task that
/// runs inside another's call on the same thread (rayon's work stealing, or one thread
/// running every task) never meets a buffer in use. Reached through [`ThreadScratch::with`].
pub(crate) struct ThreadScratch {
    /// The bf16 pairs of a pixel chunk's B operand (`gemm::chunk_bf16`).
    pub(crate) chunk_pairs: RefCell<Vec<u32>>,
    /// The zero-padded plane a depthwise task convolves (`depthwise::with_padded_plane`).
    pub(crate) depthwise_plane: RefCell<ZeroedFor<PlaneLayout>>,
    /// A fused block band's expanded rows (`block`).
    pub(crate) band_expanded: RefCell<Vec<f32>>,
    /// A fused block band's depthwise rows (`block`).
    pub(crate) band_depthwise: RefCell<Vec<f32>>,
    /// A planar resize's input rows interpolated across, one plane's worth (`resize`).
    pub(crate) across: RefCell<Vec<f32>>,
    /// The calling thread's bf16-rounded, zero-bordered copy of a channels-last layer's planar
    /// input (`channels_last::stem`).
    pub(crate) planar_bordered: RefCell<Vec<f32>>,
    /// The calling thread's zero-bordered copy of a channels-last per-tap layer's input
    /// (`channels_last::per_tap`).
    pub(crate) bordered: RefCell<Vec<u16>>,
    /// A channels-last task's gathered or im2col rows (its product's A operand).
    pub(crate) task_rows: RefCell<Vec<u16>>,
    /// A channels-last task's product sums.
    pub(crate) task_sums: RefCell<Vec<f32>>,
    /// A tap's sums before they are added onto the output (`valid_taps`).
    pub(crate) tap_sums: RefCell<Vec<f32>>,
    /// One input channel's zero-padded phase planes (`winograd`; keyed by tiles across and
    /// down, padding and input size).
    pub(crate) winograd_phases: RefCell<ZeroedFor<[usize; 6]>>,
    /// One output channel's outputs, before they are interleaved (`winograd`).
    pub(crate) winograd_outputs: RefCell<Vec<f32>>,
}

/// How a depthwise plane sits in its padded buffer: `rows` input rows of the plane start at
/// padded row `top`, column `left`; `hp` padded rows of `row_len` (`sx` phases of `phase_width`).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) struct PlaneLayout {
    pub(crate) hp: usize,
    pub(crate) row_len: usize,
    pub(crate) phase_width: usize,
    pub(crate) top: usize,
    pub(crate) left: usize,
    pub(crate) sx: usize,
    pub(crate) rows: usize,
}

thread_local! {
    static THREAD_SCRATCH: ThreadScratch = const { ThreadScratch::new() };
}

impl ThreadScratch {
    const fn new() -> Self {
        Self {
            chunk_pairs: RefCell::new(Vec::new()),
            depthwise_plane: RefCell::new(ZeroedFor::new()),
            band_expanded: RefCell::new(Vec::new()),
            band_depthwise: RefCell::new(Vec::new()),
            across: RefCell::new(Vec::new()),
            planar_bordered: RefCell::new(Vec::new()),
            bordered: RefCell::new(Vec::new()),
            task_rows: RefCell::new(Vec::new()),
            task_sums: RefCell::new(Vec::new()),
            tap_sums: RefCell::new(Vec::new()),
            winograd_phases: RefCell::new(ZeroedFor::new()),
            winograd_outputs: RefCell::new(Vec::new()),
        }
    }

    /// Runs `f` with the calling thread's buffers.
    pub(crate) fn with<R>(f: impl FnOnce(&ThreadScratch) -> R) -> R {
        THREAD_SCRATCH.with(f)
    }
}
