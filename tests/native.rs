//! The native CPU backend against the CPU twins: every convolution case of the kernel tests,
//! in f32 and in bf16.
//!
//! Tolerance: `max |native - twin| <= 1e-4 * max(1, max |twin|)` per convolution (f32 GEMM
//! sums in another order). The bf16 path is compared with the twin run on the operands it
//! multiplies (input and weights rounded to bf16), so the same tolerance holds.

mod common;

use common::{all_conv_cases, assert_close, bf16_cases};
use trigrasp::native::amx::{self, round_to_bf16};
use trigrasp::native::{conv2d_native_into, runs_in_bf16, ConvScratch, NativeOptions, Precision, PrecisionChoice, PrecisionError};
use trigrasp::ops::conv2d::{conv2d_cpu_into, Conv2dWeights};
use trigrasp::ops::ChannelOffset;
use trigrasp::tensor::Tensor;

#[test]
fn native_convolution_matches_the_twin_on_every_case() {
    let mut scratch = ConvScratch::default();
    for threads in [1, 2] {
        for (seed, case) in all_conv_cases() {
            let d = case.data(seed);
            let mut out = d.prefill.clone();
            let options = NativeOptions { threads, ..NativeOptions::default() };
            conv2d_native_into(&d.input, &d.weights, &case.spec, d.residual.as_ref(), &mut out, ChannelOffset(case.offset), &mut scratch, options, None)
                .unwrap();
            assert_close(&format!("native conv {:?} on {} ({threads} threads)", case.spec, case.input), &out, &d.expected, 1e-4);
        }
    }
}

fn rounded(t: &Tensor) -> Tensor {
    Tensor::from_vec(t.shape(), t.data().iter().map(|&v| round_to_bf16(v)).collect()).unwrap()
}

#[test]
fn bf16_convolution_matches_the_twin_on_the_operands_it_multiplies() {
    let options = NativeOptions { precision: Precision::Bf16, ..NativeOptions::default() };
    if amx::available() {
        assert_eq!(PrecisionChoice::Auto.resolve(), Ok(Precision::Bf16));
        assert!(bf16_cases().iter().all(|c| runs_in_bf16(&c.spec, options)), "every bf16 case takes the bf16 path");
    } else {
        // A host without AMX refuses bf16 when asked and keeps f32 where auto; a conv called
        // with bf16 options anyway runs f32 (checked below against the unrounded twin).
        assert_eq!(Precision::Bf16.check_supported(), Err(PrecisionError::NoAmx));
        assert_eq!(PrecisionChoice::Auto.resolve(), Ok(Precision::F32));
        assert!(bf16_cases().iter().all(|c| !runs_in_bf16(&c.spec, options)));
    }
    let mut scratch = ConvScratch::default();
    let cases = bf16_cases().into_iter().enumerate().map(|(i, c)| (1000 + i as u64, c)).chain(all_conv_cases());
    for (seed, case) in cases {
        let d = case.data(seed);
        let expected = if runs_in_bf16(&case.spec, options) {
            let weights = Conv2dWeights { weight: d.weights.weight.iter().map(|&v| round_to_bf16(v)).collect(), bias: d.weights.bias.clone() };
            let mut expected = d.prefill.clone();
            conv2d_cpu_into(&rounded(&d.input), &weights, &case.spec, d.residual.as_ref(), &mut expected, ChannelOffset(case.offset)).unwrap();
            expected
        } else {
            d.expected.clone()
        };
        for threads in [1, 2] {
            let mut out = d.prefill.clone();
            let options = NativeOptions { threads, ..options };
            conv2d_native_into(&d.input, &d.weights, &case.spec, d.residual.as_ref(), &mut out, ChannelOffset(case.offset), &mut scratch, options, None)
                .unwrap();
            assert_close(&format!("bf16 conv {:?} on {} ({threads} threads)", case.spec, case.input), &out, &expected, 1e-4);
        }
    }
}

/// The fused inverted-residual block against its three layers run one after the other, on the
/// shapes of MobileNetV2's blocks (stride 2, dilation 2, residual, an output channel offset),
/// in f32 and bf16, on one and two threads.
#[test]
fn fused_inverted_residual_block_equals_its_layers_run_apart() {
    use common::Rng;
    use trigrasp::native::block::{is_inverted_residual, BlockLayer, InvertedResidual};
    use trigrasp::ops::conv2d::Conv2dSpec;
    use trigrasp::ops::Activation;
    use trigrasp::tensor::Shape;
    let relu6 = Activation::Relu6;
    // (input, expanded channels, output channels, depthwise stride, dilation, residual, offset)
    let cases = [
        (Shape::new(1, 16, 40, 36), 96, 24, 2, 1, false, 0),
        (Shape::new(2, 24, 30, 20), 144, 24, 1, 1, true, 0),
        (Shape::new(1, 32, 24, 24), 192, 40, 1, 2, false, 3),
        (Shape::new(1, 8, 17, 13), 48, 8, 1, 1, true, 1),
    ];
    for (case, &(is, hidden, cout, stride, dilation, residual, offset)) in cases.iter().enumerate() {
        let mut rng = Rng::new(77 + case as u64);
        let specs = [
            Conv2dSpec::new(is.c, hidden, 1).activation(relu6),
            Conv2dSpec::new(hidden, hidden, 3).groups(hidden).stride(stride).dilation(dilation).padding(dilation).activation(relu6),
            Conv2dSpec::new(hidden, cout, 1),
        ];
        assert!(is_inverted_residual(&specs[0], &specs[1], &specs[2]));
        let weights: Vec<Conv2dWeights> = specs
            .iter()
            .map(|s| Conv2dWeights { weight: rng.vec(s.out_channels * s.in_per_group() * s.kernel.0 * s.kernel.1), bias: rng.vec(s.out_channels) })
            .collect();
        let input = rng.tensor(is);
        let expanded_shape = specs[0].output_shape(is).unwrap();
        let depthwise_shape = specs[1].output_shape(expanded_shape).unwrap();
        let os = specs[2].output_shape(depthwise_shape).unwrap();
        let residual = residual.then(|| rng.tensor(os));
        let prefill = rng.tensor(Shape::new(os.n, os.c + offset + 2, os.h, os.w));
        for precision in [Precision::F32, Precision::fastest()] {
            for threads in [1, 2] {
                let options = NativeOptions { threads, precision };
                let mut scratch = ConvScratch::default();
                let mut expanded = Tensor::zeros(expanded_shape);
                let mut depthwise = Tensor::zeros(depthwise_shape);
                let mut apart = prefill.clone();
                conv2d_native_into(&input, &weights[0], &specs[0], None, &mut expanded, ChannelOffset(0), &mut scratch, options, None).unwrap();
                conv2d_native_into(&expanded, &weights[1], &specs[1], None, &mut depthwise, ChannelOffset(0), &mut scratch, options, None).unwrap();
                conv2d_native_into(&depthwise, &weights[2], &specs[2], residual.as_ref(), &mut apart, ChannelOffset(offset), &mut scratch, options, None).unwrap();
                let layer = |i: usize| BlockLayer { weights: &weights[i], spec: &specs[i], packed: None };
                let block = InvertedResidual { expand: layer(0), depthwise: layer(1), project: layer(2) };
                for band_rows in [1, 3, os.h] {
                    let mut fused = prefill.clone();
                    block.run_into(&input, residual.as_ref(), &mut fused, ChannelOffset(offset), options, band_rows).unwrap();
                    let what = format!("block {case} ({precision:?}, {threads} threads, bands of {band_rows} rows)");
                    assert_close(&what, &fused, &apart, 1e-5);
                }
            }
        }
    }
}

/// The channels-last bf16 kernels (the backbone's layout on AMX hosts) against the twin run
/// on the values they see: input (and, for products, weights) rounded to bf16, the residual
/// as the bf16 image holds it. Their outputs are rounded to bf16, hence the looser tolerance
/// (2^-8 relative, plus the sums' order). Shapes: channel counts off the 32-channel tiles,
/// pixel counts off the 32-row blocks, stride 2, dilation 2, residuals, the stem's im2col.
#[test]
fn channels_last_convolutions_match_the_twin_on_the_values_they_see() {
    use common::Rng;
    use trigrasp::native::channels_last::{conv, ChannelsLast, ChannelsLastKind, ConvInput, LayerWeights};
    use trigrasp::ops::conv2d::Conv2dSpec;
    use trigrasp::ops::Activation;
    use trigrasp::tensor::Shape;
    let relu6 = Activation::Relu6;
    // (spec, input shape, residual)
    let cases = [
        (Conv2dSpec::new(16, 96, 1).activation(relu6), Shape::new(1, 16, 23, 17), false),
        (Conv2dSpec::new(96, 24, 1), Shape::new(1, 96, 9, 11), true),
        (Conv2dSpec::new(160, 40, 1).activation(Activation::Relu), Shape::new(1, 160, 5, 7), false),
        (Conv2dSpec::new(48, 48, 3).groups(48).padding(1).activation(relu6), Shape::new(1, 48, 13, 10), false),
        (Conv2dSpec::new(96, 96, 3).groups(96).stride(2).padding(1).activation(relu6), Shape::new(1, 96, 15, 16), false),
        (Conv2dSpec::new(200, 200, 3).groups(200).dilation(2).padding(2), Shape::new(1, 200, 9, 9), true),
        (Conv2dSpec::new(3, 32, 3).stride(2).padding(1).activation(relu6), Shape::new(1, 3, 33, 30), false),
        (Conv2dSpec::new(2, 20, 3).padding(1), Shape::new(1, 2, 7, 9), false),
    ];
    for (case, &(spec, is, with_residual)) in cases.iter().enumerate() {
        let kind = ChannelsLastKind::of(&spec).expect("every case has a channels-last kind");
        let mut rng = Rng::new(500 + case as u64);
        let weights = Conv2dWeights { weight: rng.vec(spec.out_channels * spec.in_per_group() * spec.kernel.0 * spec.kernel.1), bias: rng.vec(spec.out_channels) };
        let packed = LayerWeights::new(&spec, &weights).expect("packs");
        let input = rounded(&rng.tensor(is));
        let os = spec.output_shape(is).unwrap();
        let residual = with_residual.then(|| rounded(&rng.tensor(os)));
        let residual_image = residual.as_ref().map(|r| ChannelsLast::from_planar(r).unwrap());
        let image = ChannelsLast::from_planar(&input).unwrap();
        let source = if kind.reads_channels_last() { ConvInput::ChannelsLast(&image) } else { ConvInput::Planar(&input) };
        let product_weights = match kind {
            ChannelsLastKind::Depthwise => weights.clone(),
            _ => Conv2dWeights { weight: weights.weight.iter().map(|&v| round_to_bf16(v)).collect(), bias: weights.bias.clone() },
        };
        let mut expected = Tensor::zeros(os);
        conv2d_cpu_into(&input, &product_weights, &spec, residual.as_ref(), &mut expected, ChannelOffset(0)).unwrap();
        for threads in [1, 2] {
            let mut out = ChannelsLast::zeros(os);
            let result = conv(source, &spec, &packed, residual_image.as_ref(), &mut out, threads);
            if !amx::available() {
                assert!(result.is_err(), "case {case}: without AMX the channels-last kernels refuse to run");
                continue;
            }
            result.unwrap();
            let mut planar = Tensor::zeros(os);
            out.to_planar_into(&mut planar).unwrap();
            assert_close(&format!("channels-last {kind:?} case {case} ({threads} threads)"), &planar, &expected, 8e-3);
        }
    }
}

/// A planar tensor of bf16 values goes into a channels-last image and back unchanged; a
/// wrong-shaped destination is refused.
#[test]
fn channels_last_images_round_trip_bf16_values() {
    use common::Rng;
    use trigrasp::native::channels_last::ChannelsLast;
    use trigrasp::tensor::Shape;
    let tensor = rounded(&Rng::new(9).tensor(Shape::new(1, 37, 5, 6)));
    let image = ChannelsLast::from_planar(&tensor).unwrap();
    assert_eq!(image.shape(), tensor.shape());
    let mut back = Tensor::zeros(tensor.shape());
    image.to_planar_into(&mut back).unwrap();
    assert_eq!(back.data(), tensor.data());
    assert!(image.to_planar_into(&mut Tensor::zeros(Shape::new(1, 36, 5, 6))).is_err());
    assert!(ChannelsLast::from_planar(&Tensor::zeros(Shape::new(2, 3, 4, 4))).is_err());
}
