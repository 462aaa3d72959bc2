//! The native CPU backend against the CPU twins: every convolution case of the kernel tests,
//! and whole GNAC variants.
//!
//! Tolerance: `max |native - twin| <= 1e-4 * max(1, max |twin|)` per convolution (f32 GEMM
//! sums in another order); 1e-3 for whole networks.

mod common;

use common::{all_conv_cases, assert_close};
use trigrasp::native::{conv2d_native_into, ConvScratch, NativeOptions};
use trigrasp::ops::ChannelOffset;

#[test]
fn native_convolution_matches_the_twin_on_every_case() {
    let mut scratch = ConvScratch::default();
    for threads in [1, 2] {
        for (seed, case) in all_conv_cases() {
            let d = case.data(seed);
            let mut out = d.prefill.clone();
            let options = NativeOptions { threads };
            conv2d_native_into(&d.input, &d.weights, &case.spec, d.residual.as_ref(), &mut out, ChannelOffset(case.offset), &mut scratch, options)
                .unwrap();
            assert_close(&format!("native conv {:?} on {} ({threads} threads)", case.spec, case.input), &out, &d.expected, 1e-4);
        }
    }
}
