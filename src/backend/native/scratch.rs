//! Every buffer the native kernels reuse between calls, in two kinds:
//! - [`ConvScratch`], owned by the caller of [`super::conv2d_native_into`] (one per plan, one
//!   per point the heads are evaluated at): what a planar layer fills once and its parallel
//!   tasks then share (the im2col columns, the padded input, the per-tap sums, the Winograd
//!   tiles and products);
//! - [`ThreadScratch`], one per thread: what each task (a pixel chunk, a band, a plane) fills
//!   for itself while it runs.
//!
//! Both grow to the largest layer they meet, then allocate nothing.

use std::cell::RefCell;

use super::depthwise::PlaneLayout;

/// The buffers of a planar convolution that its tasks share (im2col columns, the padded input,
/// a tap-sum tile): they grow to the largest layer once, then allocate nothing.
#[derive(Default)]
pub struct ConvScratch {
    /// The im2col matrix of the whole layer (`k x pixels`).
    pub(super) columns: Vec<f32>,
    /// The zero-padded input (the f32 per-tap and Winograd paths).
    pub(super) padded: Vec<f32>,
    /// The per-tap sums, as wide as the padded input.
    pub(super) tile: Vec<f32>,
    /// The padded input as bf16 pairs (the bf16 per-tap path).
    pub(super) pairs: Vec<u32>,
    /// Per-tap offsets into `pairs`.
    pub(super) tap_offsets: Vec<usize>,
    /// A Winograd layer's transformed input tiles, 36 rows per input channel (`winograd`).
    pub(super) winograd_tiles: Vec<f32>,
    /// A Winograd layer's products, 36 rows per output channel (`winograd`).
    pub(super) winograd_products: Vec<f32>,
}

/// Each thread's own buffers, one cell each: a kernel borrows only its own, so a task that
/// runs inside another's call on the same thread (rayon's work stealing, or one thread
/// running every task) never meets a buffer in use. Reached through [`ThreadScratch::with`].
pub(super) struct ThreadScratch {
    /// The bf16 pairs of a pixel chunk's B operand (`gemm::chunk_bf16`).
    pub(super) chunk_pairs: RefCell<Vec<u32>>,
    /// The zero-padded plane a depthwise task convolves, and the layout its border was zeroed
    /// for (`depthwise::with_padded_plane`).
    pub(super) depthwise_plane: RefCell<(Vec<f32>, Option<PlaneLayout>)>,
    /// A fused block band's expanded rows (`block`).
    pub(super) band_expanded: RefCell<Vec<f32>>,
    /// A fused block band's depthwise rows (`block`).
    pub(super) band_depthwise: RefCell<Vec<f32>>,
    /// A planar resize's input rows interpolated across, one plane's worth (`resize`).
    pub(super) across: RefCell<Vec<f32>>,
    /// The calling thread's bf16-rounded, zero-bordered copy of a channels-last layer's planar
    /// input (`channels_last::stem`).
    pub(super) planar_bordered: RefCell<Vec<f32>>,
    /// The calling thread's zero-bordered copy of a channels-last per-tap layer's input
    /// (`channels_last::per_tap`).
    pub(super) bordered: RefCell<Vec<u16>>,
    /// A channels-last task's gathered or im2col rows (its product's A operand).
    pub(super) task_rows: RefCell<Vec<u16>>,
    /// A channels-last task's product sums.
    pub(super) task_sums: RefCell<Vec<f32>>,
    /// A tap's sums before they are added onto the output (`valid_taps`).
    pub(super) tap_sums: RefCell<Vec<f32>>,
    /// One input channel's zero-padded phase planes, and the layout their zeros are for
    /// (`winograd`: tiles across and down, padding, input size).
    pub(super) winograd_phases: RefCell<(Vec<f32>, Option<[usize; 6]>)>,
    /// One output channel's outputs, before they are interleaved (`winograd`).
    pub(super) winograd_outputs: RefCell<Vec<f32>>,
}

thread_local! {
    static THREAD_SCRATCH: ThreadScratch = const { ThreadScratch::new() };
}

impl ThreadScratch {
    const fn new() -> Self {
        Self {
            chunk_pairs: RefCell::new(Vec::new()),
            depthwise_plane: RefCell::new((Vec::new(), None)),
            band_expanded: RefCell::new(Vec::new()),
            band_depthwise: RefCell::new(Vec::new()),
            across: RefCell::new(Vec::new()),
            planar_bordered: RefCell::new(Vec::new()),
            bordered: RefCell::new(Vec::new()),
            task_rows: RefCell::new(Vec::new()),
            task_sums: RefCell::new(Vec::new()),
            tap_sums: RefCell::new(Vec::new()),
            winograd_phases: RefCell::new((Vec::new(), None)),
            winograd_outputs: RefCell::new(Vec::new()),
        }
    }

    /// Runs `f` with the calling thread's buffers.
    pub(super) fn with<R>(f: impl FnOnce(&ThreadScratch) -> R) -> R {
        THREAD_SCRATCH.with(f)
    }
}
