//! Every WGSL kernel against its CPU twin on random data, over shapes that break naive code,
//! in both storage precisions: each test `name` runs in f32, `name_f16` in f16.
//!
//! Tolerance, `max |gpu - cpu| <= tol * max(1, max |cpu|)`:
//! - f32 storage: 1e-4 (different summation order);
//! - f16 storage: 1e-3, against the twin run on the same operands rounded to f16 (the upload
//!   rounds them to nearest, so both sides see the same values). What is left is the rounding of
//!   each stored result to f16 (2^-11 = 4.9e-4 of its magnitude) plus the f32 summation order
//!   (1e-4): the kernels accumulate in f32, which this tolerance checks (an f16 accumulation of
//!   the conv cases' up to 324 products would drift past it). What f16 storage costs a whole
//!   network against f32 is tests/model.rs's and docs/accuracy.md's subject.
//!
//! The tests fail, not skip, when no adapter can be created; on an adapter without
//! `SHADER_F16` each f16 test checks that f16 is refused and says on stderr that it did not run.

mod common;

use common::{
    assert_close, atrous_cases, dense_cases, fused_cases, gpu, gpu_shared, grouped_cases,
    strided_cases, wide_cases, ConvCase, Rng,
};
use trigrasp::backend::reference::concat::concat_cpu;
use trigrasp::backend::reference::conv2d::conv2d_cpu_into;
use trigrasp::backend::reference::pointwise::{add_cpu, sigmoid_cpu, softmax_channels_cpu};
use trigrasp::backend::reference::pool::{
    broadcast_plane_cpu_into, global_avg_pool_cpu, max_pool2d_cpu_into,
};
use trigrasp::backend::reference::resize::resize_bilinear_cpu_into;
use trigrasp::backend::wgpu::ops::concat::copy_channels_gpu;
use trigrasp::backend::wgpu::ops::conv2d::{conv2d_gpu, GpuConv2dWeights};
use trigrasp::backend::wgpu::ops::pointwise::{add_gpu, sigmoid_gpu, softmax_channels_gpu};
use trigrasp::backend::wgpu::ops::pool::{
    broadcast_plane_gpu, global_avg_pool_gpu, max_pool2d_gpu,
};
use trigrasp::backend::wgpu::ops::resize::resize_bilinear_gpu;
use trigrasp::backend::wgpu::{
    submit, ConvKernel, ConvMode, Gather, GpuError, GpuPrecision, GpuTensor, WgpuBackend,
    WgpuOptions,
};
use trigrasp::backend::{HardwarePath, PrecisionError};
use trigrasp::ops::conv2d::{Conv2dSpec, Conv2dWeights};
use trigrasp::ops::pool::MaxPoolSpec;
use trigrasp::ops::resize::{CornerAlignment, ResizeSpec};
use trigrasp::ops::{Activation, ChannelOffset};
use trigrasp::tensor::{Shape, Tensor};

/// A storage precision and its tolerance (module doc).
#[derive(Clone, Copy)]
struct Storage {
    precision: GpuPrecision,
    tolerance: f32,
}

const F32: Storage = Storage { precision: GpuPrecision::F32, tolerance: 1e-4 };
const F16: Storage = Storage { precision: GpuPrecision::F16, tolerance: 1e-3 };

impl Storage {
    /// `values` as this storage holds them (f16: rounded to nearest, as the upload does).
    fn round(self, values: &[f32]) -> Vec<f32> {
        match self.precision {
            GpuPrecision::F32 => values.to_vec(),
            GpuPrecision::F16 => values.iter().map(|&v| half::f16::from_f32(v).to_f32()).collect(),
        }
    }

    /// `t` as this storage holds it.
    fn stored(self, t: &Tensor) -> Tensor {
        Tensor::from_vec(t.shape(), self.round(t.data())).unwrap()
    }

    /// Uploads `t` in this precision.
    fn upload(self, t: &Tensor) -> GpuTensor {
        GpuTensor::upload(gpu(), t, self.precision).unwrap()
    }

    /// A new device tensor in this precision.
    fn tensor(self, shape: Shape) -> GpuTensor {
        GpuTensor::new(gpu(), shape, self.precision).unwrap()
    }
}

/// Runs `check` in f16 where the adapter has `SHADER_F16`; elsewhere checks that f16 is refused
/// and says plainly that `test` did not run.
fn in_f16(test: &str, check: fn(Storage)) {
    let ctx = gpu_shared();
    if ctx.supports(GpuPrecision::F16) {
        check(F16);
        return;
    }
    let refused = WgpuBackend::with_options(
        ctx.clone(),
        WgpuOptions { precision: F16.precision, ..Default::default() },
    );
    assert!(matches!(refused, Err(PrecisionError::NoShaderF16 { .. })), "f16 must be refused");
    let why = format!("the adapter {} lacks SHADER_F16 (refusal checked)", ctx.adapter);
    HardwarePath::F16.not_run(test, why);
}

/// One `#[test]` per storage: `name` in f32, `name_f16` in f16 (see [`in_f16`]), each running
/// `check` (a `fn(Storage)`).
macro_rules! in_both_storages {
    ($($name:ident, $name_f16:ident => $check:expr;)*) => {$(
        #[test]
        fn $name() {
            ($check)(F32);
        }

        #[test]
        fn $name_f16() {
            in_f16(stringify!($name_f16), $check);
        }
    )*};
}

fn run_conv_case(case: &ConvCase, seed: u64, s: Storage) {
    run_conv_case_on(case, seed, s, ConvMode::Direct);
}

/// `case` with its dense layer on the kernel `mode` gives it, checked to be that kernel.
fn run_conv_case_on(case: &ConvCase, seed: u64, s: Storage, mode: ConvMode) {
    let ctx = gpu();
    let d = case.data(seed);
    // The twin on the values the device holds (f32: the data as it is).
    let weights =
        Conv2dWeights { weight: s.round(&d.weights.weight), bias: s.round(&d.weights.bias) };
    let (input, prefill) = (s.stored(&d.input), s.stored(&d.prefill));
    let residual = d.residual.as_ref().map(|r| s.stored(r));
    let mut expected = prefill.clone();
    let offset = ChannelOffset(case.offset);
    conv2d_cpu_into(&input, &weights, &case.spec, residual.as_ref(), &mut expected, offset)
        .unwrap();
    let g_input = s.upload(&d.input);
    let g_weights =
        GpuConv2dWeights::with_mode(ctx, case.spec, &d.weights, s.precision, mode).unwrap();
    assert_eq!(g_weights.kernel(), ConvKernel::of(&case.spec, mode), "{:?}", case.spec);
    let g_residual = d.residual.as_ref().map(|r| s.upload(r));
    let g_out = s.upload(&d.prefill);
    let dispatch = conv2d_gpu(
        ctx,
        &g_input,
        &g_weights,
        g_residual.as_ref(),
        &g_out,
        ChannelOffset(case.offset),
    )
    .unwrap();
    submit(ctx, &[&dispatch]).unwrap();
    let actual = g_out.download(ctx).unwrap();
    assert_close(
        &format!(
            "conv {:?} on {} ({}, {} kernel, {:?})",
            case.spec,
            case.input,
            s.precision,
            g_weights.kernel().name(),
            g_weights.tiling()
        ),
        &actual,
        &expected,
        s.tolerance,
    );
}

fn run_all(cases: Vec<ConvCase>, seed: u64, s: Storage) {
    for (i, case) in cases.iter().enumerate() {
        run_conv_case(case, seed + i as u64, s);
    }
}

/// `cases` forced onto the implicit GEMM (their depthwise and grouped layers stay on their
/// own kernels); at least one of them must run as a GEMM.
fn run_all_gemm(cases: Vec<ConvCase>, seed: u64, s: Storage) {
    let mut gemm = 0;
    for (i, case) in cases.iter().enumerate() {
        run_conv_case_on(case, seed + i as u64, s, ConvMode::Gemm);
        gemm += usize::from(ConvKernel::of(&case.spec, ConvMode::Gemm) == ConvKernel::Gemm);
    }
    assert!(gemm > 0, "no case ran as a GEMM");
}

/// Shapes for the GEMM's tiles: channels, pixels and reductions that are not multiples of the
/// tiles (70 outputs over 64-wide tiles, 13 x 11 pixels over 64-tall ones, K = 37 x 9 over
/// 32-long steps), the stem (3 inputs, stride 2), 1x1 and 3x3 layers at every ASPP rate of the
/// paper's variants with their padding, a narrow head (2 outputs), a batch of 2 with residual,
/// activation and a channel offset.
fn gemm_cases() -> Vec<ConvCase> {
    let relu = Activation::Relu;
    let conv =
        |spec: Conv2dSpec, input: Shape| ConvCase { spec, input, residual: false, offset: 0 };
    let mut cases = vec![
        conv(Conv2dSpec::new(37, 70, 3).padding(1).activation(relu), Shape::new(1, 37, 13, 11)),
        conv(Conv2dSpec::new(37, 70, 3).stride(2).padding(1), Shape::new(1, 37, 13, 11)),
        conv(
            Conv2dSpec::new(3, 32, 3).stride(2).padding(1).activation(Activation::Relu6),
            Shape::new(1, 3, 33, 31),
        ),
        conv(Conv2dSpec::new(65, 33, 1), Shape::new(1, 65, 9, 7)),
        conv(Conv2dSpec::new(40, 2, 1), Shape::new(1, 40, 10, 10)),
        ConvCase {
            spec: Conv2dSpec::new(36, 20, 3).padding(1).activation(Activation::Relu6),
            input: Shape::new(2, 36, 7, 9),
            residual: true,
            offset: 0,
        },
        ConvCase {
            spec: Conv2dSpec::new(48, 24, 1).activation(relu),
            input: Shape::new(2, 48, 5, 6),
            residual: true,
            offset: 5,
        },
    ];
    for rate in [2usize, 3, 4, 6, 9, 12, 18] {
        let spec = Conv2dSpec::new(20, 36, 3).dilation(rate).padding(rate).activation(relu);
        cases.push(ConvCase { spec, input: Shape::new(1, 20, 15, 14), residual: false, offset: 7 });
    }
    cases
}

in_both_storages! {
    conv_dense_odd_and_prime_sizes, conv_dense_odd_and_prime_sizes_f16 =>
        |s| run_all(dense_cases(), 0, s);
    conv_atrous_rates_with_padding_smaller_equal_and_larger_than_dilation, conv_atrous_rates_f16 =>
        |s| run_all(atrous_cases(), 20, s);
    conv_strided_including_the_resnet_stem, conv_strided_f16 =>
        |s| run_all(strided_cases(), 100, s);
    conv_depthwise_and_grouped, conv_depthwise_and_grouped_f16 =>
        |s| run_all(grouped_cases(), 200, s);
    conv_fused_residual_and_channel_offset, conv_fused_residual_and_channel_offset_f16 =>
        |s| run_all(fused_cases(), 300, s);
    conv_wide_maps_with_small_padding, conv_wide_maps_with_small_padding_f16 =>
        |s| run_all(wide_cases(), 400, s);
    conv_large_enough_for_a_two_dimensional_dispatch,
        conv_large_enough_for_a_two_dimensional_dispatch_f16 => conv_two_dimensional;
    gemm_tile_edges_stem_atrous_and_fused_epilogue, gemm_tile_edges_f16 =>
        |s| run_all_gemm(gemm_cases(), 500, s);
    gemm_dense_odd_and_prime_sizes, gemm_dense_odd_and_prime_sizes_f16 =>
        |s| run_all_gemm(dense_cases(), 0, s);
    gemm_atrous_rates_with_padding, gemm_atrous_rates_f16 =>
        |s| run_all_gemm(atrous_cases(), 20, s);
    gemm_strided_including_the_resnet_stem, gemm_strided_f16 =>
        |s| run_all_gemm(strided_cases(), 100, s);
    gemm_fused_residual_and_channel_offset, gemm_fused_residual_and_channel_offset_f16 =>
        |s| run_all_gemm(fused_cases(), 300, s);
    gemm_wide_maps_with_small_padding, gemm_wide_maps_with_small_padding_f16 =>
        |s| run_all_gemm(wide_cases(), 400, s);
    resize_bilinear_both_alignments, resize_bilinear_both_alignments_f16 => resize_both;
    pooling_kernels, pooling_kernels_f16 => pooling;
    pointwise_kernels, pointwise_kernels_f16 => pointwise;
    concat_by_channel_copies, concat_by_channel_copies_f16 => concat;
}

fn conv_two_dimensional(s: Storage) {
    // 17 channels x 1000 rows x 250 pixel blocks = 4.25 M invocations > 65,535 x 64.
    let spec = Conv2dSpec::new(17, 17, 3).groups(17).padding(1);
    run_conv_case(
        &ConvCase { spec, input: Shape::new(1, 17, 1000, 1000), residual: false, offset: 0 },
        400,
        s,
    );
}

fn run_resize_case(input: Shape, spec: ResizeSpec, offset: usize, seed: u64, s: Storage) {
    let ctx = gpu();
    let mut rng = Rng::new(seed);
    let x = rng.tensor(input);
    let result = spec.output_shape(input).unwrap();
    let prefill = rng.tensor(Shape::new(result.n, result.c + offset, result.h, result.w));
    let mut expected = s.stored(&prefill);
    resize_bilinear_cpu_into(&s.stored(&x), &spec, &mut expected, ChannelOffset(offset)).unwrap();
    let g_in = s.upload(&x);
    let g_out = s.upload(&prefill);
    submit(ctx, &[&resize_bilinear_gpu(ctx, &g_in, &spec, &g_out, ChannelOffset(offset)).unwrap()])
        .unwrap();
    assert_close(
        &format!("resize {input} -> {spec:?} ({})", s.precision),
        &g_out.download(ctx).unwrap(),
        &expected,
        s.tolerance,
    );
}

fn resize_both(s: Storage) {
    let mut seed = 500;
    for alignment in [CornerAlignment::HalfPixel, CornerAlignment::Corners] {
        for (input, out_h, out_w, offset) in [
            (Shape::new(1, 3, 20, 20), 80, 80, 0),
            (Shape::new(2, 5, 17, 13), 5, 7, 2),
            (Shape::new(1, 4, 1, 1), 9, 9, 0),
            (Shape::new(1, 2, 9, 9), 9, 9, 1),
            (Shape::new(1, 1, 7, 3), 1, 1, 0),
        ] {
            run_resize_case(input, ResizeSpec { out_h, out_w, alignment }, offset, seed, s);
            seed += 1;
        }
    }
}

fn pooling(s: Storage) {
    let ctx = gpu();
    let mut rng = Rng::new(600);
    for shape in [Shape::new(2, 7, 13, 7), Shape::new(1, 3, 1, 1), Shape::new(1, 5, 80, 80)] {
        let x = rng.tensor(shape);
        let expected = global_avg_pool_cpu(&s.stored(&x));
        let g_in = s.upload(&x);
        let g_out = s.tensor(expected.shape());
        submit(ctx, &[&global_avg_pool_gpu(ctx, &g_in, &g_out).unwrap()]).unwrap();
        assert_close(
            &format!("global_avg_pool {shape} ({})", s.precision),
            &g_out.download(ctx).unwrap(),
            &expected,
            s.tolerance,
        );

        // Broadcast the pooled values (as stored) into the middle channels of a wider tensor.
        let prefill = rng.tensor(Shape::new(shape.n, shape.c + 3, 6, 5));
        let mut expected_b = s.stored(&prefill);
        broadcast_plane_cpu_into(&s.stored(&expected), &mut expected_b, ChannelOffset(2)).unwrap();
        let g_b = s.upload(&prefill);
        submit(ctx, &[&broadcast_plane_gpu(ctx, &g_out, &g_b, ChannelOffset(2)).unwrap()]).unwrap();
        assert_close(
            &format!("broadcast_plane {shape} ({})", s.precision),
            &g_b.download(ctx).unwrap(),
            &expected_b,
            s.tolerance,
        );
    }
    for (shape, spec) in [
        (Shape::new(1, 5, 15, 17), MaxPoolSpec { kernel: 3, stride: 2, padding: 1 }),
        (Shape::new(2, 3, 8, 9), MaxPoolSpec { kernel: 2, stride: 2, padding: 0 }),
        (Shape::new(1, 2, 1, 1), MaxPoolSpec { kernel: 3, stride: 2, padding: 1 }),
    ] {
        let x = rng.tensor(shape);
        let result = spec.output_shape(shape).unwrap();
        let mut expected = Tensor::zeros(result);
        max_pool2d_cpu_into(&s.stored(&x), &spec, &mut expected, ChannelOffset(0)).unwrap();
        let g_in = s.upload(&x);
        let g_out = s.tensor(result);
        submit(ctx, &[&max_pool2d_gpu(ctx, &g_in, &spec, &g_out, ChannelOffset(0)).unwrap()])
            .unwrap();
        assert_close(
            &format!("max_pool2d {shape} {spec:?} ({})", s.precision),
            &g_out.download(ctx).unwrap(),
            &expected,
            s.tolerance,
        );
    }
}

fn pointwise(s: Storage) {
    let ctx = gpu();
    let mut rng = Rng::new(700);
    for shape in [Shape::new(1, 2, 19, 23), Shape::new(2, 36, 7, 5), Shape::new(1, 1, 1, 1)] {
        let mut x = rng.tensor(shape);
        x.data_mut().iter_mut().for_each(|v| *v *= 40.0); // large logits test the max shift
        let g_in = s.upload(&x);
        let g_out = s.tensor(shape);
        let x = s.stored(&x);
        submit(ctx, &[&softmax_channels_gpu(ctx, &g_in, &g_out).unwrap()]).unwrap();
        assert_close(
            &format!("softmax {shape} ({})", s.precision),
            &g_out.download(ctx).unwrap(),
            &softmax_channels_cpu(&x),
            s.tolerance,
        );
        submit(ctx, &[&sigmoid_gpu(ctx, &g_in, &g_out).unwrap()]).unwrap();
        assert_close(
            &format!("sigmoid {shape} ({})", s.precision),
            &g_out.download(ctx).unwrap(),
            &sigmoid_cpu(&x),
            s.tolerance,
        );
    }
    // 4.3 M elements: past 65,535 workgroups of 64 in one dimension.
    let shape = Shape::new(1, 1, 2100, 2048);
    let (a, b) = (rng.tensor(shape), rng.tensor(shape));
    let (ga, gb, gout) = (s.upload(&a), s.upload(&b), s.tensor(shape));
    submit(ctx, &[&add_gpu(ctx, &ga, &gb, &gout).unwrap()]).unwrap();
    assert_close(
        &format!("add 2100x2048 ({})", s.precision),
        &gout.download(ctx).unwrap(),
        &add_cpu(&s.stored(&a), &s.stored(&b)).unwrap(),
        s.tolerance,
    );
}

fn concat(s: Storage) {
    let ctx = gpu();
    let mut rng = Rng::new(800);
    let parts = [
        rng.tensor(Shape::new(2, 3, 5, 7)),
        rng.tensor(Shape::new(2, 1, 5, 7)),
        rng.tensor(Shape::new(2, 6, 5, 7)),
    ];
    let stored: Vec<Tensor> = parts.iter().map(|p| s.stored(p)).collect();
    let expected = concat_cpu(&stored.iter().collect::<Vec<_>>()).unwrap();
    let g_out = s.tensor(expected.shape());
    let g_parts: Vec<_> = parts.iter().map(|p| s.upload(p)).collect();
    let mut offset = 0;
    let dispatches: Vec<_> = g_parts
        .iter()
        .map(|p| {
            let d = copy_channels_gpu(ctx, p, &g_out, ChannelOffset(offset)).unwrap();
            offset += p.shape.c;
            d
        })
        .collect();
    submit(ctx, &dispatches.iter().collect::<Vec<_>>()).unwrap();
    let what = format!("concat ({})", s.precision);
    assert_close(&what, &g_out.download(ctx).unwrap(), &expected, s.tolerance);
}

#[test]
fn mismatched_shapes_are_errors_not_panics() {
    let ctx = gpu();
    let spec = Conv2dSpec::new(4, 4, 3).padding(1);
    let zeros = Conv2dWeights { weight: vec![0.0; spec.weight_len()], bias: vec![0.0; 4] };
    let weights = GpuConv2dWeights::new(ctx, spec, &zeros, GpuPrecision::F32).unwrap();
    let wrong_input = F32.tensor(Shape::new(1, 3, 8, 8));
    let out = F32.tensor(Shape::new(1, 4, 8, 8));
    assert!(conv2d_gpu(ctx, &wrong_input, &weights, None, &out, ChannelOffset(0)).is_err());
    let input = F32.tensor(Shape::new(1, 4, 8, 8));
    assert!(conv2d_gpu(ctx, &input, &weights, None, &out, ChannelOffset(1)).is_err());
    assert!(GpuConv2dWeights::new(
        ctx,
        spec,
        &Conv2dWeights { weight: vec![0.0; 3], bias: vec![0.0; 4] },
        GpuPrecision::F32,
    )
    .is_err());
}

/// A kernel is compiled for one storage precision: tensors or weights of another are an error
/// naming the op, before any shader is compiled (so this runs on every adapter).
#[test]
fn mixed_precisions_are_errors_not_garbage() {
    let ctx = gpu();
    let spec = Conv2dSpec::new(4, 4, 3).padding(1);
    let zeros = Conv2dWeights { weight: vec![0.0; spec.weight_len()], bias: vec![0.0; 4] };
    let f16_weights = GpuConv2dWeights::new(ctx, spec, &zeros, GpuPrecision::F16).unwrap();
    let (input, out) = (F32.tensor(Shape::new(1, 4, 8, 8)), F32.tensor(Shape::new(1, 4, 8, 8)));
    match conv2d_gpu(ctx, &input, &f16_weights, None, &out, ChannelOffset(0)) {
        Err(e @ GpuError::MixedPrecision { op: "conv2d", .. }) => {
            assert!(e.to_string().contains("f32, f16, f32"), "{e}")
        }
        Err(e) => panic!("expected a precision error, got {e}"),
        Ok(_) => panic!("f16 weights with f32 tensors must be refused"),
    }
    let half = F16.tensor(Shape::new(1, 4, 8, 8));
    assert!(matches!(
        resize_bilinear_gpu(
            ctx,
            &input,
            &ResizeSpec { out_h: 8, out_w: 8, alignment: CornerAlignment::HalfPixel },
            &half,
            ChannelOffset(0)
        ),
        Err(GpuError::MixedPrecision { op: "resize_bilinear", .. })
    ));
    assert!(matches!(
        add_gpu(ctx, &input, &half, &out),
        Err(GpuError::MixedPrecision { op: "add", .. })
    ));
}

/// f16 tensors take half the bytes, come back rounded to nearest, odd lengths included, and
/// single values gathered from them (the heads at the peaks) come from the right half of their
/// 4-byte word. Buffers need no shader, so this runs on every adapter.
#[test]
fn f16_tensors_round_trip_and_single_values_gather_from_either_half() {
    let ctx = gpu();
    let shape = Shape::new(1, 3, 5, 7); // 105 values: an odd count of halves
    let x = Rng::new(900).tensor(shape);
    let (full, half) = (F32.upload(&x), F16.upload(&x));
    assert_eq!(full.download(ctx).unwrap().data(), x.data(), "f32 is exact");
    assert_eq!(half.download(ctx).unwrap().data(), F16.stored(&x).data(), "f16 rounds to nearest");
    assert!(half.buffer.size() < full.buffer.size(), "f16 buffers are smaller");

    let indices = [0, 1, 2, 3, 57, 104, 103];
    let mut gather = Gather::new(ctx, indices.len() + 1);
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    for &i in &indices {
        gather.record(&mut encoder, &half, i).unwrap();
    }
    gather.record(&mut encoder, &full, 57).unwrap();
    assert!(gather.record(&mut encoder, &full, 0).is_err(), "past the gather's capacity");
    ctx.queue.submit([encoder.finish()]);
    let values = gather.read(ctx).unwrap();
    let rounded = F16.stored(&x);
    let mut expected: Vec<f32> = indices.iter().map(|&i| rounded.data()[i]).collect();
    expected.push(x.data()[57]);
    assert_eq!(values, expected);
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    assert!(gather.record(&mut encoder, &half, shape.len()).is_err(), "past the tensor");
}

/// One GEMM shader serves every tiling through its overridable constants, so the pipeline cache
/// must key on them: two tilings are two pipelines, the same tiling again is the cached one, and
/// the same constants at another precision (where the adapter has f16) another.
#[test]
fn the_pipeline_cache_compiles_one_pipeline_per_tiling() {
    use trigrasp::backend::wgpu::{GemmTiling, GpuPrecision, PipelineCache, ShaderFamily};
    let device = &gpu().device;
    let cache = PipelineCache::default();
    let small = GemmTiling { tm: 16, tn: 16, tk: 8 }.constants();
    let large = GemmTiling { tm: 32, tn: 16, tk: 8 }.constants();
    let get = |constants: &[(&'static str, f64)], precision| {
        cache.get(device, ShaderFamily::ConvGemm, precision, "conv_gemm", constants)
    };
    let a = get(&small, GpuPrecision::F32);
    let b = get(&large, GpuPrecision::F32);
    assert_eq!(cache.len(), 2, "two tilings, two pipelines");
    assert!(!std::sync::Arc::ptr_eq(&a, &b));
    let again = get(&small, GpuPrecision::F32);
    assert!(std::sync::Arc::ptr_eq(&a, &again), "the same tiling is the cached pipeline");
    assert_eq!(cache.len(), 2);
    if gpu().supports(GpuPrecision::F16) {
        let half = get(&small, GpuPrecision::F16);
        assert!(!std::sync::Arc::ptr_eq(&a, &half));
        assert_eq!(cache.len(), 3, "the same tiling in f16 is a pipeline of its own");
    } else {
        HardwarePath::F16.not_run("the f16 pipeline key", "no SHADER_F16 on this adapter");
    }
}
