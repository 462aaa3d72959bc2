//! Never called: AMX, and so every channels-last kernel that uses these lanes, exists on
//! x86-64 only. The same functions as `x86_64.rs` on x86-64, so the kernels compile.
//!
//! # Safety
//! None needed: every function panics.

use crate::ops::Activation;

pub type F32x16 = [f32; 16];

pub unsafe fn load(_: *const f32) -> F32x16 {
    unreachable!()
}
pub unsafe fn load_bf16(_: *const u16) -> F32x16 {
    unreachable!()
}
pub unsafe fn add(_: F32x16, _: F32x16) -> F32x16 {
    unreachable!()
}
pub unsafe fn mul(_: F32x16, _: F32x16) -> F32x16 {
    unreachable!()
}
pub unsafe fn splat(_: f32) -> F32x16 {
    unreachable!()
}
pub unsafe fn mul_add(_: F32x16, _: F32x16, _: F32x16) -> F32x16 {
    unreachable!()
}
pub unsafe fn activate(_: F32x16, _: Activation) -> F32x16 {
    unreachable!()
}
pub unsafe fn store_bf16x2(_: *mut u16, _: F32x16, _: F32x16) {
    unreachable!()
}
pub unsafe fn load_bf16_split(_: *const u16) -> (F32x16, F32x16) {
    unreachable!()
}
pub unsafe fn store_bf16_split(_: *mut u16, _: F32x16, _: F32x16) {
    unreachable!()
}
