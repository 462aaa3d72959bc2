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
