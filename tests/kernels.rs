//! Every WGSL kernel against its CPU twin on random data, over shapes that break naive code.
//!
//! Tolerance: `max |gpu - cpu| <= 1e-4 * max(1, max |cpu|)` (f32, different summation order).
//! The tests fail, not skip, when no adapter can be created.

mod common;

use common::{
    assert_close, atrous_cases, dense_cases, fused_cases, gpu, grouped_cases, strided_cases,
    wide_cases, ConvCase, Rng,
};
use trigrasp::backend::reference::concat::concat_cpu;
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
use trigrasp::backend::wgpu::{submit, GpuTensor};
use trigrasp::ops::conv2d::{Conv2dSpec, Conv2dWeights};
use trigrasp::ops::pool::MaxPoolSpec;
use trigrasp::ops::resize::{CornerAlignment, ResizeSpec};
use trigrasp::ops::ChannelOffset;
use trigrasp::tensor::{Shape, Tensor};

const TOLERANCE: f32 = 1e-4;

fn run_conv_case(case: &ConvCase, seed: u64) {
    let ctx = gpu();
    let d = case.data(seed);
    let g_input = GpuTensor::upload(ctx, &d.input).unwrap();
    let g_weights = GpuConv2dWeights::new(ctx, case.spec, &d.weights).unwrap();
    let g_residual = d.residual.as_ref().map(|r| GpuTensor::upload(ctx, r).unwrap());
    let g_out = GpuTensor::upload(ctx, &d.prefill).unwrap();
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
        &format!("conv {:?} on {}", case.spec, case.input),
        &actual,
        &d.expected,
        TOLERANCE,
    );
}

fn run_all(cases: Vec<ConvCase>, seed: u64) {
    for (i, case) in cases.iter().enumerate() {
        run_conv_case(case, seed + i as u64);
    }
}

#[test]
fn conv_dense_odd_and_prime_sizes() {
    run_all(dense_cases(), 0);
}

#[test]
fn conv_atrous_rates_with_padding_smaller_equal_and_larger_than_dilation() {
    run_all(atrous_cases(), 20);
}

#[test]
fn conv_strided_including_the_resnet_stem() {
    run_all(strided_cases(), 100);
}

#[test]
fn conv_depthwise_and_grouped() {
    run_all(grouped_cases(), 200);
}

#[test]
fn conv_fused_residual_and_channel_offset() {
    run_all(fused_cases(), 300);
}

#[test]
fn conv_wide_maps_with_small_padding() {
    run_all(wide_cases(), 400);
}

#[test]
fn conv_large_enough_for_a_two_dimensional_dispatch() {
    // 17 channels x 1000 rows x 250 pixel blocks = 4.25 M invocations > 65,535 x 64.
    let spec = Conv2dSpec::new(17, 17, 3).groups(17).padding(1);
    run_conv_case(
        &ConvCase { spec, input: Shape::new(1, 17, 1000, 1000), residual: false, offset: 0 },
        400,
    );
}

fn run_resize_case(input: Shape, spec: ResizeSpec, offset: usize, seed: u64) {
    let ctx = gpu();
    let mut rng = Rng::new(seed);
    let x = rng.tensor(input);
    let result = spec.output_shape(input).unwrap();
    let prefill = rng.tensor(Shape::new(result.n, result.c + offset, result.h, result.w));
    let mut expected = prefill.clone();
    resize_bilinear_cpu_into(&x, &spec, &mut expected, ChannelOffset(offset)).unwrap();
    let g_in = GpuTensor::upload(ctx, &x).unwrap();
    let g_out = GpuTensor::upload(ctx, &prefill).unwrap();
    submit(ctx, &[&resize_bilinear_gpu(ctx, &g_in, &spec, &g_out, ChannelOffset(offset)).unwrap()])
        .unwrap();
    assert_close(
        &format!("resize {input} -> {spec:?}"),
        &g_out.download(ctx).unwrap(),
        &expected,
        TOLERANCE,
    );
}

#[test]
fn resize_bilinear_both_alignments() {
    let mut seed = 500;
    for alignment in [CornerAlignment::HalfPixel, CornerAlignment::Corners] {
        for (input, out_h, out_w, offset) in [
            (Shape::new(1, 3, 20, 20), 80, 80, 0),
            (Shape::new(2, 5, 17, 13), 5, 7, 2),
            (Shape::new(1, 4, 1, 1), 9, 9, 0),
            (Shape::new(1, 2, 9, 9), 9, 9, 1),
            (Shape::new(1, 1, 7, 3), 1, 1, 0),
        ] {
            run_resize_case(input, ResizeSpec { out_h, out_w, alignment }, offset, seed);
            seed += 1;
        }
    }
}

#[test]
fn pooling_kernels() {
    let ctx = gpu();
    let mut rng = Rng::new(600);
    for shape in [Shape::new(2, 7, 13, 7), Shape::new(1, 3, 1, 1), Shape::new(1, 5, 80, 80)] {
        let x = rng.tensor(shape);
        let expected = global_avg_pool_cpu(&x);
        let g_in = GpuTensor::upload(ctx, &x).unwrap();
        let g_out = GpuTensor::new(ctx, expected.shape()).unwrap();
        submit(ctx, &[&global_avg_pool_gpu(ctx, &g_in, &g_out).unwrap()]).unwrap();
        assert_close(
            &format!("global_avg_pool {shape}"),
            &g_out.download(ctx).unwrap(),
            &expected,
            TOLERANCE,
        );

        // Broadcast the pooled values into the middle channels of a wider tensor.
        let prefill = rng.tensor(Shape::new(shape.n, shape.c + 3, 6, 5));
        let mut expected_b = prefill.clone();
        broadcast_plane_cpu_into(&expected, &mut expected_b, ChannelOffset(2)).unwrap();
        let g_b = GpuTensor::upload(ctx, &prefill).unwrap();
        submit(ctx, &[&broadcast_plane_gpu(ctx, &g_out, &g_b, ChannelOffset(2)).unwrap()]).unwrap();
        assert_close(
            &format!("broadcast_plane {shape}"),
            &g_b.download(ctx).unwrap(),
            &expected_b,
            TOLERANCE,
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
        max_pool2d_cpu_into(&x, &spec, &mut expected, ChannelOffset(0)).unwrap();
        let g_in = GpuTensor::upload(ctx, &x).unwrap();
        let g_out = GpuTensor::new(ctx, result).unwrap();
        submit(ctx, &[&max_pool2d_gpu(ctx, &g_in, &spec, &g_out, ChannelOffset(0)).unwrap()])
            .unwrap();
        assert_close(
            &format!("max_pool2d {shape} {spec:?}"),
            &g_out.download(ctx).unwrap(),
            &expected,
            TOLERANCE,
        );
    }
}

#[test]
fn pointwise_kernels() {
    let ctx = gpu();
    let mut rng = Rng::new(700);
    for shape in [Shape::new(1, 2, 19, 23), Shape::new(2, 36, 7, 5), Shape::new(1, 1, 1, 1)] {
        let mut x = rng.tensor(shape);
        x.data_mut().iter_mut().for_each(|v| *v *= 40.0); // large logits test the max shift
        let g_in = GpuTensor::upload(ctx, &x).unwrap();
        let g_out = GpuTensor::new(ctx, shape).unwrap();
        submit(ctx, &[&softmax_channels_gpu(ctx, &g_in, &g_out).unwrap()]).unwrap();
        assert_close(
            &format!("softmax {shape}"),
            &g_out.download(ctx).unwrap(),
            &softmax_channels_cpu(&x),
            TOLERANCE,
        );
        submit(ctx, &[&sigmoid_gpu(ctx, &g_in, &g_out).unwrap()]).unwrap();
        assert_close(
            &format!("sigmoid {shape}"),
            &g_out.download(ctx).unwrap(),
            &sigmoid_cpu(&x),
            TOLERANCE,
        );
    }
    // 4.3 M elements: past 65,535 workgroups of 64 in one dimension.
    let shape = Shape::new(1, 1, 2100, 2048);
    let (a, b) = (rng.tensor(shape), rng.tensor(shape));
    let (ga, gb, gout) = (
        GpuTensor::upload(ctx, &a).unwrap(),
        GpuTensor::upload(ctx, &b).unwrap(),
        GpuTensor::new(ctx, shape).unwrap(),
    );
    submit(ctx, &[&add_gpu(ctx, &ga, &gb, &gout).unwrap()]).unwrap();
    assert_close(
        "add 2100x2048",
        &gout.download(ctx).unwrap(),
        &add_cpu(&a, &b).unwrap(),
        TOLERANCE,
    );
}

#[test]
fn concat_by_channel_copies() {
    let ctx = gpu();
    let mut rng = Rng::new(800);
    let parts = [
        rng.tensor(Shape::new(2, 3, 5, 7)),
        rng.tensor(Shape::new(2, 1, 5, 7)),
        rng.tensor(Shape::new(2, 6, 5, 7)),
    ];
    let expected = concat_cpu(&parts.iter().collect::<Vec<_>>()).unwrap();
    let g_out = GpuTensor::new(ctx, expected.shape()).unwrap();
    let g_parts: Vec<_> = parts.iter().map(|p| GpuTensor::upload(ctx, p).unwrap()).collect();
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
    assert_close("concat", &g_out.download(ctx).unwrap(), &expected, TOLERANCE);
}

#[test]
fn mismatched_shapes_are_errors_not_panics() {
    let ctx = gpu();
    let spec = Conv2dSpec::new(4, 4, 3).padding(1);
    let weights = GpuConv2dWeights::new(
        ctx,
        spec,
        &Conv2dWeights { weight: vec![0.0; spec.weight_len()], bias: vec![0.0; 4] },
    )
    .unwrap();
    let wrong_input = GpuTensor::new(ctx, Shape::new(1, 3, 8, 8)).unwrap();
    let out = GpuTensor::new(ctx, Shape::new(1, 4, 8, 8)).unwrap();
    assert!(conv2d_gpu(ctx, &wrong_input, &weights, None, &out, ChannelOffset(0)).is_err());
    let input = GpuTensor::new(ctx, Shape::new(1, 4, 8, 8)).unwrap();
    assert!(conv2d_gpu(ctx, &input, &weights, None, &out, ChannelOffset(1)).is_err());
    assert!(GpuConv2dWeights::new(
        ctx,
        spec,
        &Conv2dWeights { weight: vec![0.0; 3], bias: vec![0.0; 4] }
    )
    .is_err());
}
