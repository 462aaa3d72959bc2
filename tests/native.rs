//! The native CPU backend against the CPU twins: every convolution case of the kernel tests,
//! in f32 and in bf16.
//!
//! Tolerance: `max |native - twin| <= 1e-4 * max(1, max |twin|)` per convolution (f32 GEMM
//! sums in another order). The bf16 path is compared with the twin run on the operands it
//! multiplies (input and weights rounded to bf16), so the same tolerance holds.

mod common;

use common::{all_conv_cases, assert_close, bf16_cases, winograd_cases};
use trigrasp::backend::native::kernels::amx::{self, round_to_bf16};
use trigrasp::backend::native::{
    conv2d_native_into, runs_in_bf16, winograd_enabled, ConvCall, ConvScratch, ConvStrategy,
    NativeOptions, Precision,
};
use trigrasp::backend::reference::conv2d::conv2d_cpu_into;
use trigrasp::backend::HardwarePath;
use trigrasp::backend::{PrecisionChoice, PrecisionError};
use trigrasp::ops::conv2d::Conv2dWeights;
use trigrasp::ops::ChannelOffset;
use trigrasp::tensor::Tensor;

/// `case` run by the native kernels on its data `d` under `options`, into a copy of `d`'s
/// prefilled output.
fn native_output(
    case: &common::ConvCase,
    d: &common::ConvData,
    scratch: &mut ConvScratch,
    options: NativeOptions,
) -> Tensor {
    let mut out = d.prefill.clone();
    let call = ConvCall {
        input: &d.input,
        weights: &d.weights,
        spec: &case.spec,
        residual: d.residual.as_ref(),
        out: &mut out,
        offset: ChannelOffset(case.offset),
    };
    conv2d_native_into(call, scratch, options, None).unwrap();
    out
}

#[test]
fn native_convolution_matches_the_twin_on_every_case() {
    let mut scratch = ConvScratch::default();
    for threads in [1, 2] {
        for (seed, case) in all_conv_cases() {
            let d = case.data(seed);
            let options = NativeOptions { threads, ..NativeOptions::default() };
            let out = native_output(&case, &d, &mut scratch, options);
            assert_close(
                &format!("native conv {:?} on {} ({threads} threads)", case.spec, case.input),
                &out,
                &d.expected,
                1e-4,
            );
        }
    }
}

/// The f32 3x3 layers Winograd's F(4x4, 3x3) runs (its transforms round differently from the
/// twin's direct sums; the same tolerance holds).
#[test]
fn winograd_convolution_matches_the_twin() {
    let mut scratch = ConvScratch::default();
    for threads in [1, 2] {
        let options = NativeOptions { threads, precision: Precision::F32 };
        for (seed, case) in winograd_cases().into_iter().enumerate() {
            let strategy = ConvStrategy::of(&case.spec, case.input, options);
            let want =
                if winograd_enabled() { ConvStrategy::Winograd } else { ConvStrategy::PerTap };
            assert!(
                strategy == want || (!winograd_enabled() && strategy == ConvStrategy::Im2col),
                "{:?} on {} runs as {strategy:?}",
                case.spec,
                case.input
            );
            let d = case.data(seed as u64 + 1000);
            let out = native_output(&case, &d, &mut scratch, options);
            assert_close(
                &format!("winograd conv {:?} on {} ({threads} threads)", case.spec, case.input),
                &out,
                &d.expected,
                1e-4,
            );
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
        assert_eq!(PrecisionChoice::Auto.native(), Ok(Precision::Bf16));
        assert!(
            bf16_cases().iter().all(|c| runs_in_bf16(&c.spec, options)),
            "every bf16 case takes the bf16 path"
        );
    } else {
        // A host without AMX refuses bf16 when asked and keeps f32 where auto; a conv called
        // with bf16 options anyway runs f32 (checked below against the unrounded twin).
        assert_eq!(PrecisionChoice::Bf16.native(), Err(PrecisionError::NoAmx));
        assert_eq!(PrecisionChoice::Auto.native(), Ok(Precision::F32));
        assert!(bf16_cases().iter().all(|c| !runs_in_bf16(&c.spec, options)));
        HardwarePath::Amx.not_run("bf16 convolutions (their f32 fallback is checked)", "no AMX");
    }
    let mut scratch = ConvScratch::default();
    let cases = bf16_cases()
        .into_iter()
        .enumerate()
        .map(|(i, c)| (1000 + i as u64, c))
        .chain(all_conv_cases());
    for (seed, case) in cases {
        let d = case.data(seed);
        let expected = if runs_in_bf16(&case.spec, options) {
            let weights = Conv2dWeights {
                weight: d.weights.weight.iter().map(|&v| round_to_bf16(v)).collect(),
                bias: d.weights.bias.clone(),
            };
            let mut expected = d.prefill.clone();
            conv2d_cpu_into(
                &rounded(&d.input),
                &weights,
                &case.spec,
                d.residual.as_ref(),
                &mut expected,
                ChannelOffset(case.offset),
            )
            .unwrap();
            expected
        } else {
            d.expected.clone()
        };
        for threads in [1, 2] {
            let options = NativeOptions { threads, ..options };
            let out = native_output(&case, &d, &mut scratch, options);
            assert_close(
                &format!("bf16 conv {:?} on {} ({threads} threads)", case.spec, case.input),
                &out,
                &expected,
                1e-4,
            );
        }
    }
}

/// The fused inverted-residual block against its three layers run one after the other, on the
/// shapes of MobileNetV2's blocks (stride 2, dilation 2, residual, an output channel offset),
/// in f32 and bf16, on one and two threads.
#[test]
fn fused_inverted_residual_block_equals_its_layers_run_apart() {
    use common::Rng;
    use trigrasp::backend::native::layers::block::{
        is_inverted_residual, BlockLayer, InvertedResidual,
    };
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
    for (case, &(is, hidden, cout, stride, dilation, residual, offset)) in cases.iter().enumerate()
    {
        let mut rng = Rng::new(77 + case as u64);
        let specs = [
            Conv2dSpec::new(is.c, hidden, 1).activation(relu6),
            Conv2dSpec::new(hidden, hidden, 3)
                .groups(hidden)
                .stride(stride)
                .dilation(dilation)
                .padding(dilation)
                .activation(relu6),
            Conv2dSpec::new(hidden, cout, 1),
        ];
        assert!(is_inverted_residual(&specs[0], &specs[1], &specs[2]));
        let weights: Vec<Conv2dWeights> = specs
            .iter()
            .map(|s| Conv2dWeights {
                weight: rng.vec(s.out_channels * s.in_per_group() * s.kernel.0 * s.kernel.1),
                bias: rng.vec(s.out_channels),
            })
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
                let call = ConvCall {
                    input: &input,
                    weights: &weights[0],
                    spec: &specs[0],
                    residual: None,
                    out: &mut expanded,
                    offset: ChannelOffset(0),
                };
                conv2d_native_into(call, &mut scratch, options, None).unwrap();
                let call = ConvCall {
                    input: &expanded,
                    weights: &weights[1],
                    spec: &specs[1],
                    residual: None,
                    out: &mut depthwise,
                    offset: ChannelOffset(0),
                };
                conv2d_native_into(call, &mut scratch, options, None).unwrap();
                let call = ConvCall {
                    input: &depthwise,
                    weights: &weights[2],
                    spec: &specs[2],
                    residual: residual.as_ref(),
                    out: &mut apart,
                    offset: ChannelOffset(offset),
                };
                conv2d_native_into(call, &mut scratch, options, None).unwrap();
                let layer =
                    |i: usize| BlockLayer { weights: &weights[i], spec: &specs[i], packed: None };
                let block =
                    InvertedResidual { expand: layer(0), depthwise: layer(1), project: layer(2) };
                for band_rows in [1, 3, os.h] {
                    let mut fused = prefill.clone();
                    block
                        .run_into(
                            &input,
                            residual.as_ref(),
                            &mut fused,
                            ChannelOffset(offset),
                            options,
                            band_rows,
                        )
                        .unwrap();
                    let what = format!("block {case} ({precision:?}, {threads} threads, bands of {band_rows} rows)");
                    assert_close(&what, &fused, &apart, 1e-5);
                }
            }
        }
    }
}

/// The channels-last bf16 kernels (the backbone's and the ASPP's layout on AMX hosts) against
/// the twin run on the values they see: input (and, for products, weights) rounded to bf16,
/// the residual as the bf16 image holds it. Their outputs are rounded to bf16, hence the looser
/// tolerance (2^-8 relative, plus the sums' order). Shapes: channel counts off the 32-channel
/// tiles, pixel counts off the 32-row blocks, stride 2, dilation 2 and 6, residuals, the stem's
/// direct planar-input kernel (two channel tiles, dilation, a residual), outputs written at a channel offset of a wider image (a concatenation) next to a
/// broadcast.
#[test]
fn channels_last_convolutions_match_the_twin_on_the_values_they_see() {
    use common::Rng;
    use trigrasp::backend::native::channels_last::{
        broadcast, conv, fits_at_offset, ChannelsLast, ChannelsLastCall, ChannelsLastKind,
        ConvInput, LayerWeights,
    };
    use trigrasp::ops::conv2d::Conv2dSpec;
    use trigrasp::ops::Activation;
    use trigrasp::tensor::Shape;
    let relu6 = Activation::Relu6;
    // (spec, input shape, input channels-last, residual, output channel offset)
    let cases = [
        (Conv2dSpec::new(16, 96, 1).activation(relu6), Shape::new(1, 16, 23, 17), true, false, 0),
        (Conv2dSpec::new(96, 24, 1), Shape::new(1, 96, 9, 11), true, true, 0),
        (
            Conv2dSpec::new(160, 40, 1).activation(Activation::Relu),
            Shape::new(1, 160, 5, 7),
            true,
            false,
            0,
        ),
        (
            Conv2dSpec::new(48, 48, 3).groups(48).padding(1).activation(relu6),
            Shape::new(1, 48, 13, 10),
            true,
            false,
            0,
        ),
        (
            Conv2dSpec::new(96, 96, 3).groups(96).stride(2).padding(1).activation(relu6),
            Shape::new(1, 96, 15, 16),
            true,
            false,
            0,
        ),
        (
            Conv2dSpec::new(200, 200, 3).groups(200).dilation(2).padding(2),
            Shape::new(1, 200, 9, 9),
            true,
            true,
            0,
        ),
        (
            Conv2dSpec::new(3, 32, 3).stride(2).padding(1).activation(relu6),
            Shape::new(1, 3, 33, 30),
            false,
            false,
            0,
        ),
        (Conv2dSpec::new(2, 20, 3).padding(1), Shape::new(1, 2, 7, 9), false, false, 0),
        (
            Conv2dSpec::new(4, 40, 3).dilation(2).padding(2).activation(Activation::Relu),
            Shape::new(1, 4, 9, 12),
            false,
            true,
            0,
        ),
        (
            Conv2dSpec::new(40, 64, 3).dilation(6).padding(6).activation(Activation::Relu),
            Shape::new(1, 40, 11, 9),
            true,
            false,
            32,
        ),
        (Conv2dSpec::new(24, 48, 1), Shape::new(1, 24, 6, 6), true, false, 64),
        (
            Conv2dSpec::new(40, 64, 3).padding(1).activation(Activation::Relu),
            Shape::new(1, 40, 13, 41),
            true,
            false,
            0,
        ),
        (
            Conv2dSpec::new(70, 20, 3).dilation(2).padding(2),
            Shape::new(1, 70, 7, 50),
            true,
            true,
            0,
        ),
        (
            Conv2dSpec::new(64, 48, 3).padding(1).activation(Activation::Relu),
            Shape::new(1, 64, 20, 10),
            true,
            true,
            32,
        ),
    ];
    for (case, &(spec, is, input_channels_last, with_residual, offset)) in cases.iter().enumerate()
    {
        let kind = ChannelsLastKind::of(&spec, is, input_channels_last)
            .expect("every case has a channels-last kind");
        let small_dense = spec.in_channels * spec.kernel.0 * spec.kernel.1 <= 64
            && spec.groups == 1
            && spec.kernel != (1, 1);
        assert_eq!(
            ChannelsLastKind::of(&spec, is, !input_channels_last).is_some(),
            small_dense,
            "case {case}: only small dense kernels read planar inputs"
        );
        let mut rng = Rng::new(500 + case as u64);
        let weights = Conv2dWeights {
            weight: rng
                .vec(spec.out_channels * spec.in_per_group() * spec.kernel.0 * spec.kernel.1),
            bias: rng.vec(spec.out_channels),
        };
        let packed = LayerWeights::new(&spec, &weights, kind);
        let input = rounded(&rng.tensor(is));
        let os = spec.output_shape(is).unwrap();
        let residual = with_residual.then(|| rounded(&rng.tensor(os)));
        let residual_image = residual.as_ref().map(|r| ChannelsLast::from_planar(r).unwrap());
        let image = ChannelsLast::from_planar(&input).unwrap();
        let source = if input_channels_last {
            ConvInput::ChannelsLast(&image)
        } else {
            ConvInput::Planar(&input)
        };
        let product_weights = match kind {
            ChannelsLastKind::Depthwise => weights.clone(),
            _ => Conv2dWeights {
                weight: weights.weight.iter().map(|&v| round_to_bf16(v)).collect(),
                bias: weights.bias.clone(),
            },
        };
        // The layer's channels at `offset` of a wider image whose first `offset` channels a
        // broadcast fills (and which the layer must leave as they are).
        let total = Shape::new(1, offset + os.c, os.h, os.w);
        assert!(fits_at_offset(offset, os.c, total.c));
        let filler = Tensor::from_vec(
            Shape::new(1, offset, 1, 1),
            (0..offset).map(|c| round_to_bf16(c as f32 * 0.25 - 3.0)).collect(),
        )
        .unwrap();
        let mut expected = Tensor::zeros(total);
        conv2d_cpu_into(
            &input,
            &product_weights,
            &spec,
            residual.as_ref(),
            &mut expected,
            ChannelOffset(offset),
        )
        .unwrap();
        let plane = os.h * os.w;
        for (c, &v) in filler.data().iter().enumerate() {
            expected.data_mut()[c * plane..(c + 1) * plane].fill(v);
        }
        for threads in [1, 2] {
            let mut out = ChannelsLast::zeros(total);
            let call = ChannelsLastCall {
                input: source,
                spec: &spec,
                weights: &packed,
                residual: residual_image.as_ref(),
                out: &mut out,
                offset,
            };
            let result = conv(call, threads);
            if !amx::available() {
                assert!(
                    result.is_err(),
                    "case {case}: without AMX the channels-last kernels refuse to run"
                );
                HardwarePath::Amx.not_run(&format!("channels-last conv case {case}"), "no AMX");
                continue;
            }
            result.unwrap();
            if offset > 0 {
                broadcast(&filler, &mut out, 0).unwrap();
            }
            let mut planar = Tensor::zeros(total);
            out.to_planar_into(&mut planar).unwrap();
            assert_close(
                &format!("channels-last {kind:?} case {case} ({threads} threads)"),
                &planar,
                &expected,
                8e-3,
            );
        }
    }
}

/// Every channels-last kind is among the cases above: 1x1, depthwise, per tap (wide maps),
/// valid regions (small atrous maps), gathered (a narrow map with little padding), the direct
/// planar-input kernel.
#[test]
fn channels_last_cases_cover_every_kind() {
    use trigrasp::backend::native::channels_last::ChannelsLastKind;
    use trigrasp::ops::conv2d::Conv2dSpec;
    use trigrasp::tensor::Shape;
    let of = |spec: Conv2dSpec, is: Shape, cl: bool| ChannelsLastKind::of(&spec, is, cl);
    assert_eq!(
        of(Conv2dSpec::new(16, 96, 1), Shape::new(1, 16, 23, 17), true),
        Some(ChannelsLastKind::Pointwise)
    );
    assert_eq!(
        of(Conv2dSpec::new(48, 48, 3).groups(48).padding(1), Shape::new(1, 48, 13, 10), true),
        Some(ChannelsLastKind::Depthwise)
    );
    assert_eq!(
        of(Conv2dSpec::new(40, 64, 3).padding(1), Shape::new(1, 40, 13, 41), true),
        Some(ChannelsLastKind::PerTap)
    );
    assert_eq!(
        of(Conv2dSpec::new(40, 64, 3).dilation(6).padding(6), Shape::new(1, 40, 11, 9), true),
        Some(ChannelsLastKind::ValidRegions)
    );
    assert_eq!(
        of(Conv2dSpec::new(64, 48, 3).padding(1), Shape::new(1, 64, 20, 10), true),
        Some(ChannelsLastKind::Dense)
    );
    assert_eq!(
        of(Conv2dSpec::new(3, 32, 3).stride(2).padding(1), Shape::new(1, 3, 33, 30), false),
        Some(ChannelsLastKind::PlanarInput)
    );
    assert_eq!(
        of(Conv2dSpec::new(304, 64, 3).padding(1), Shape::new(1, 304, 80, 80), false),
        None,
        "a big planar dense layer stays planar"
    );
}

/// The channels-last resize against the twin on bf16 inputs, written at a channel offset.
#[test]
fn channels_last_resize_matches_the_twin() {
    use common::Rng;
    use trigrasp::backend::native::channels_last::{resize_bilinear, ChannelsLast};
    use trigrasp::backend::reference::resize::resize_bilinear_cpu_into;
    use trigrasp::ops::resize::{CornerAlignment, ResizeSpec};
    use trigrasp::tensor::Shape;
    for (case, &(is, (h, w), alignment, offset, total)) in [
        (Shape::new(1, 64, 5, 5), (20, 20), CornerAlignment::HalfPixel, 0, 80),
        (Shape::new(1, 20, 7, 3), (9, 11), CornerAlignment::Corners, 32, 52),
    ]
    .iter()
    .enumerate()
    {
        let spec = ResizeSpec { out_h: h, out_w: w, alignment };
        let input = rounded(&Rng::new(70 + case as u64).tensor(is));
        let mut expected = Tensor::zeros(Shape::new(1, total, h, w));
        resize_bilinear_cpu_into(&input, &spec, &mut expected, ChannelOffset(offset)).unwrap();
        let mut out = ChannelsLast::zeros(expected.shape());
        let result =
            resize_bilinear(&ChannelsLast::from_planar(&input).unwrap(), &spec, &mut out, offset);
        if !amx::available() {
            assert!(result.is_err());
            HardwarePath::Amx.not_run(&format!("channels-last resize case {case}"), "no AMX");
            continue;
        }
        result.unwrap();
        let mut planar = Tensor::zeros(expected.shape());
        out.to_planar_into(&mut planar).unwrap();
        assert_close(&format!("channels-last resize case {case}"), &planar, &expected, 8e-3);
    }
}

/// Writes that would overlap another writer's channels, or do not fit, are refused.
#[test]
fn channels_last_writes_stay_inside_their_channels() {
    use trigrasp::backend::native::channels_last::{broadcast, fits_at_offset, ChannelsLast};
    use trigrasp::tensor::Shape;
    assert!(
        fits_at_offset(0, 256, 1280)
            && fits_at_offset(1024, 256, 1280)
            && fits_at_offset(256, 48, 304)
    );
    assert!(
        !fits_at_offset(256, 48, 320),
        "48 channels pad to 64: only the last writer may end off a tile"
    );
    assert!(!fits_at_offset(16, 32, 64) && !fits_at_offset(64, 32, 64));
    let mut image = ChannelsLast::zeros(Shape::new(1, 64, 2, 2));
    assert!(broadcast(&Tensor::zeros(Shape::new(1, 48, 1, 1)), &mut image, 32).is_err());
    assert!(broadcast(&Tensor::zeros(Shape::new(1, 32, 2, 1)), &mut image, 0).is_err());
}

/// A planar tensor of bf16 values goes into a channels-last image and back unchanged; a
/// wrong-shaped destination is refused.
#[test]
fn channels_last_images_round_trip_bf16_values() {
    use common::Rng;
    use trigrasp::backend::native::channels_last::ChannelsLast;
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

/// The separable native resize against the twin, bitwise: upsampling by 4 (the decoder), by 4
/// to the input size (the heads), odd sizes, downsampling, both corner alignments, a batch of
/// two written at a channel offset, rows whose pass across runs shuffled with a scalar tail.
#[test]
fn native_resize_equals_the_twin_bitwise() {
    use common::Rng;
    use trigrasp::backend::native::resize_bilinear_native_into;
    use trigrasp::backend::reference::resize::resize_bilinear_cpu_into;
    use trigrasp::ops::resize::{CornerAlignment, ResizeSpec};
    use trigrasp::tensor::Shape;
    let cases = [
        (Shape::new(1, 256, 20, 20), (80, 80), CornerAlignment::HalfPixel, 0),
        (Shape::new(1, 2, 80, 80), (320, 320), CornerAlignment::HalfPixel, 0),
        (Shape::new(2, 5, 7, 13), (19, 6), CornerAlignment::Corners, 3),
        (Shape::new(1, 3, 17, 17), (5, 9), CornerAlignment::HalfPixel, 1),
        (Shape::new(1, 1, 1, 4), (3, 1), CornerAlignment::Corners, 0),
        // Upsampling rows of 8 or more: the shuffled pass across, with a scalar tail (37 = 4 x 8 + 5).
        (Shape::new(1, 3, 9, 10), (27, 37), CornerAlignment::Corners, 0),
        (Shape::new(1, 2, 8, 8), (20, 30), CornerAlignment::HalfPixel, 1),
    ];
    for (case, &(is, (out_h, out_w), alignment, offset)) in cases.iter().enumerate() {
        let spec = ResizeSpec { out_h, out_w, alignment };
        let input = Rng::new(40 + case as u64).tensor(is);
        let prefill =
            Rng::new(90 + case as u64).tensor(Shape::new(is.n, is.c + offset + 1, out_h, out_w));
        let (mut native, mut twin) = (prefill.clone(), prefill);
        resize_bilinear_native_into(&input, &spec, &mut native, ChannelOffset(offset)).unwrap();
        resize_bilinear_cpu_into(&input, &spec, &mut twin, ChannelOffset(offset)).unwrap();
        assert!(
            native.data().iter().zip(twin.data()).all(|(a, b)| a.to_bits() == b.to_bits()),
            "resize case {case} differs from the twin"
        );
    }
    let spec = ResizeSpec { out_h: 4, out_w: 4, alignment: CornerAlignment::HalfPixel };
    assert!(resize_bilinear_native_into(
        &Tensor::zeros(Shape::new(1, 2, 2, 2)),
        &spec,
        &mut Tensor::zeros(Shape::new(1, 2, 4, 5)),
        ChannelOffset(0)
    )
    .is_err());
}

/// `TRIGRASP_SIMD=narrow` (the second native run of `.ci/run`) turns the AVX-512 copies of the
/// hot loops, AMX and the `gemm` crate's AVX-512 kernels off, as on an AVX2-only CPU; the other
/// tests of this file then check the narrow paths against the twin.
#[test]
fn the_simd_switch_selects_the_narrow_paths() {
    use trigrasp::backend::native::{has_wide_simd, narrow_simd_forced, SgemmKernels};
    if narrow_simd_forced() {
        assert!(!has_wide_simd(), "narrow asked for: no AVX-512 copies");
        assert!(!amx::available(), "narrow asked for: no AMX");
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            assert_eq!(
                SgemmKernels::current(),
                SgemmKernels::Avx2,
                "narrow asked for: the gemm crate's f32 products on its AVX2 kernels too"
            );
        }
        eprintln!("native kernels: narrow SIMD paths (TRIGRASP_SIMD=narrow)");
    } else {
        #[cfg(target_arch = "x86_64")]
        assert_eq!(
            has_wide_simd(),
            is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512bw")
                && is_x86_feature_detected!("avx512vl")
                && is_x86_feature_detected!("fma"),
            "without the switch the wide paths run exactly where the CPU has AVX-512"
        );
        assert_eq!(SgemmKernels::current(), SgemmKernels::Native);
        eprintln!(
            "native kernels: {} SIMD paths, AMX {}",
            if has_wide_simd() { "wide (AVX-512)" } else { "narrow" },
            amx::available()
        );
    }
}
