//! A MobileNetV2 inverted-residual block (1x1 expand, depthwise, 1x1 project) run as one step,
//! in bands of output rows: each band expands only the input rows its depthwise taps read (the
//! halo rows between bands are expanded twice), so the expanded and depthwise values, six times
//! the block's channels, stay in the core's cache instead of going through memory twice each.
//! Every value is computed by the same kernels and in the same order as when the three layers
//! run apart.

use crate::backend::native::for_each_index;
use crate::backend::native::kernels::epilogue::Finish;
use crate::backend::native::kernels::gemm::finished_product;
use crate::backend::native::kernels::operands::{DstBlock, GemmShape, Matrix};
use crate::backend::native::layers::depthwise::{
    depthwise_plane, with_padded_plane, DepthwisePlane,
};
use crate::backend::native::layers::packing::PackedConv;
use crate::backend::native::runtime::scratch::PlaneLayout;
use crate::backend::native::runtime::scratch::ThreadScratch;
use crate::backend::native::{runs_in_bf16, NativeOptions};
use crate::ops::conv2d::{check_call, Conv2dSpec, Conv2dWeights};
use crate::ops::{ChannelOffset, OpError};
use crate::tensor::{Shape, Tensor};

/// One layer of a block: its weights, spec and (for bf16) packed weights.
#[derive(Clone, Copy)]
pub struct BlockLayer<'a> {
    /// Folded weights.
    pub weights: &'a Conv2dWeights,
    /// Layer shape.
    pub spec: &'a Conv2dSpec,
    /// Packed weights kept by the caller (`None`: packed for this call when bf16 runs).
    pub packed: Option<&'a PackedConv>,
}

/// The three layers of an inverted-residual block.
#[derive(Clone, Copy)]
pub struct InvertedResidual<'a> {
    /// 1x1, stride 1: channels up.
    pub expand: BlockLayer<'a>,
    /// Depthwise (3x3 in MobileNetV2), any stride and dilation.
    pub depthwise: BlockLayer<'a>,
    /// 1x1, stride 1: channels down, optionally plus the residual.
    pub project: BlockLayer<'a>,
}

/// Bytes of expanded rows one band aims at (with its depthwise rows, well inside a core's L2).
const BAND_BYTES: usize = 768 * 1024;

/// Whether three layer specs chain as a block [`InvertedResidual`] runs.
pub fn is_inverted_residual(
    expand: &Conv2dSpec,
    depthwise: &Conv2dSpec,
    project: &Conv2dSpec,
) -> bool {
    let pointwise = |s: &Conv2dSpec| {
        s.kernel == (1, 1) && s.stride == (1, 1) && s.padding == (0, 0) && s.groups == 1
    };
    pointwise(expand)
        && pointwise(project)
        && depthwise.is_depthwise()
        && depthwise.in_channels == expand.out_channels
        && project.in_channels == depthwise.out_channels
}

impl InvertedResidual<'_> {
    /// Output rows per band for an input of shape `input` on `threads` threads, or `None` where
    /// bands would be too few to share between the threads without expanding more than a quarter
    /// of the rows twice (small deep maps: their values fit the caches anyway, and the layers
    /// run apart, each parallel on its own).
    pub fn band_rows(&self, input: Shape, threads: usize) -> Option<usize> {
        let d = self.depthwise.spec;
        let out = d.output_shape(Shape::new(1, d.in_channels, input.h, input.w)).ok()?;
        let (kh, sy, dy) = (d.kernel.0, d.stride.0, d.dilation.0);
        let reach = (kh - 1) * dy + 1;
        // Expanded rows a band of `rows` output rows reads beyond `rows * sy`.
        let halo = reach.saturating_sub(sy);
        let fit = BAND_BYTES / (4 * d.in_channels * input.w).max(1);
        let by_budget = if fit > reach { (fit - reach) / sy + 1 } else { 1 };
        let bands =
            out.h.div_ceil(by_budget.max(1)).max(2).div_ceil(threads.max(1)) * threads.max(1);
        let rows = out.h.div_ceil(bands);
        (rows * sy >= 4 * halo && out.h.div_ceil(rows) >= threads.max(2)).then_some(rows)
    }

    /// The block on `input` into channels `offset..` of `out` (plus `residual` after the
    /// projection), in bands of `band_rows` output rows ([`Self::band_rows`]).
    pub fn run_into(
        &self,
        input: &Tensor,
        residual: Option<&Tensor>,
        out: &mut Tensor,
        offset: ChannelOffset,
        options: NativeOptions,
        band_rows: usize,
    ) -> Result<(), OpError> {
        let (e, d, p) = (self.expand, self.depthwise, self.project);
        let is = input.shape();
        let es = check_call(
            e.spec,
            is,
            Some(e.weights),
            None,
            e.spec.output_shape(is)?,
            ChannelOffset(0),
        )?;
        let ds = check_call(
            d.spec,
            es,
            Some(d.weights),
            None,
            d.spec.output_shape(es)?,
            ChannelOffset(0),
        )?;
        let os = check_call(
            p.spec,
            ds,
            Some(p.weights),
            residual.map(Tensor::shape),
            out.shape(),
            offset,
        )?;
        let local = [PackedConv::default(), PackedConv::default()];
        let packed_e = runs_in_bf16(e.spec, options)
            .then(|| e.packed.unwrap_or(&local[0]).whole(e.weights, es.c, is.c));
        let packed_p = runs_in_bf16(p.spec, options)
            .then(|| p.packed.unwrap_or(&local[1]).whole(p.weights, os.c, ds.c));
        let total = out.shape();
        let (plane_in, plane_out) = (is.h * is.w, os.h * os.w);
        let (kh, kw) = d.spec.kernel;
        let (sy, sx) = d.spec.stride;
        let (py, px) = d.spec.padding;
        let dy = d.spec.dilation.0;
        let wp = is.w + 2 * px;
        let phase_width = wp.div_ceil(sx);
        let bands = os.h.div_ceil(band_rows.max(1));
        for n in 0..is.n {
            let image = &input.data()[n * is.c * plane_in..][..is.c * plane_in];
            let residual = residual.map(|r| &r.data()[n * os.c * plane_out..][..os.c * plane_out]);
            let start = total.index(n, offset.0, 0, 0);
            let dst = DstBlock {
                ptr: out.data_mut()[start..start + os.c * plane_out].as_mut_ptr(),
                row_stride: plane_out,
            };
            let finish_e = Finish {
                bias: &e.weights.bias,
                residual: None,
                plane: 0,
                activation: e.spec.activation,
            };
            let finish_d = Finish {
                bias: &d.weights.bias,
                residual: None,
                plane: 0,
                activation: d.spec.activation,
            };
            let finish_p = Finish {
                bias: &p.weights.bias,
                residual,
                plane: plane_out,
                activation: p.spec.activation,
            };
            let band = |b: usize| {
                let (r0, r1) = (b * band_rows, os.h.min((b + 1) * band_rows));
                // Padded rows of the band's depthwise input: from input row r0 * sy - py on.
                let top_row = (r0 * sy) as isize - py as isize;
                let hp = (r1 - r0 - 1) * sy + (kh - 1) * dy + 1;
                let (e0, e1) =
                    (top_row.max(0) as usize, ((top_row + hp as isize) as usize).min(is.h));
                let (n_e, n_o) = ((e1 - e0) * is.w, (r1 - r0) * os.w);
                ThreadScratch::with(|scratch| {
                    let expanded = &mut *scratch.band_expanded.borrow_mut();
                    let depthwise = &mut *scratch.band_depthwise.borrow_mut();
                    expanded.resize(expanded.len().max(es.c * n_e), 0.0);
                    depthwise.resize(depthwise.len().max(ds.c * n_o), 0.0);
                    let expanded_block = DstBlock { ptr: expanded.as_mut_ptr(), row_stride: n_e };
                    // SAFETY: the block is this thread's buffer (es.c x n_e); AMX checked by
                    // runs_in_bf16.
                    unsafe {
                        finished_product(
                            e.weights,
                            packed_e,
                            GemmShape { m: es.c, n: n_e, k: is.c },
                            Matrix::rows(&image[e0 * is.w..], plane_in),
                            expanded_block,
                            &finish_e,
                            (0, e0 * is.w),
                        )
                    };
                    let layout = PlaneLayout {
                        hp,
                        row_len: sx * phase_width,
                        phase_width,
                        top: (e0 as isize - top_row) as usize,
                        left: px,
                        sx,
                        rows: e1 - e0,
                    };
                    let (band_in, band_out) =
                        (Shape::new(1, es.c, e1 - e0, is.w), Shape::new(1, ds.c, r1 - r0, os.w));
                    let band_layer =
                        DepthwisePlane { is: band_in, os: band_out, spec: d.spec, layout: &layout };
                    with_padded_plane(layout, |padded| {
                        for c in 0..ds.c {
                            let w = &d.weights.weight[c * kh * kw..][..kh * kw];
                            let values = &mut depthwise[c * n_o..][..n_o];
                            depthwise_plane(
                                &band_layer,
                                &expanded[c * n_e..][..n_e],
                                padded,
                                w,
                                values,
                            );
                            finish_d.apply(c, 0, values);
                        }
                    });
                    // SAFETY: band b writes only pixels r0 * os.w.. of each output plane, which
                    // no other band touches; `dst` covers the block's channels of `out`.
                    unsafe {
                        finished_product(
                            p.weights,
                            packed_p,
                            GemmShape { m: os.c, n: n_o, k: ds.c },
                            Matrix::rows(depthwise, n_o),
                            dst.shifted(r0 * os.w),
                            &finish_p,
                            (0, r0 * os.w),
                        )
                    };
                })
            };
            for_each_index(bands, options.threads > 1, band);
        }
        Ok(())
    }
}
