//! The uniform parameters of a kernel: a `#[repr(C)]` struct of 4-byte scalars on the Rust
//! side, `struct Params` in the family's WGSL file. [`wgsl_params!`] declares the Rust struct
//! and records its layout, so that a unit test per family ([`assert_matches_wgsl`]) checks the
//! two agree: the same named fields at the same 4-byte offsets, the same total size.

/// Declares a kernel's `Params` struct (Pod, `#[repr(C)]`, fields of 4-byte scalars or arrays
/// of them; names starting with `_` are padding) and, in tests, its layout.
macro_rules! wgsl_params {
    ($(#[$meta:meta])* struct $name:ident { $($field:ident: $ty:ty),* $(,)? }) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
        struct $name {
            $($field: $ty),*
        }

        #[cfg(test)]
        impl $name {
            /// Field names and their sizes in 4-byte words, in declaration order.
            fn layout() -> Vec<(&'static str, usize)> {
                vec![$((stringify!($field), std::mem::size_of::<$ty>() / 4)),*]
            }
        }
    };
}
pub(crate) use wgsl_params;

/// Panics unless `family`'s WGSL `struct Params` has the named (non-`_`) fields of `layout` at
/// the same 4-byte offsets and the same size, `size` bytes (the Rust struct's `size_of`).
#[cfg(test)]
pub(crate) fn assert_matches_wgsl(
    family: super::ShaderFamily,
    layout: &[(&str, usize)],
    size: usize,
) {
    let source = family.own_source();
    let start = source.find("struct Params {").expect("the family declares struct Params");
    let body = &source[start + "struct Params {".len()..];
    let body = &body[..body.find('}').expect("struct Params is closed")];
    let wgsl: Vec<(usize, &str)> = body
        .split(',')
        .map(str::trim)
        .filter(|f| !f.is_empty())
        .enumerate()
        .map(|(offset, field)| {
            let (name, ty) = field.split_once(':').expect("a field is name: type");
            let ty = ty.trim();
            assert!(
                matches!(ty, "u32" | "i32" | "f32"),
                "{family:?}: {name} is {ty}, not a scalar"
            );
            (offset, name.trim())
        })
        .collect();
    let mut offset = 0;
    let mut rust = Vec::new();
    for &(name, words) in layout {
        rust.push((offset, name));
        offset += words;
    }
    assert_eq!(size, 4 * offset, "{family:?}: Rust Params fields do not fill its size");
    assert_eq!(
        wgsl.len(),
        offset,
        "{family:?}: WGSL Params has {} words, Rust {offset}",
        wgsl.len()
    );
    let named = |fields: Vec<(usize, &str)>| -> Vec<(usize, String)> {
        fields
            .into_iter()
            .filter(|(_, n)| !n.starts_with('_'))
            .map(|(o, n)| (o, n.to_string()))
            .collect()
    };
    assert_eq!(named(rust), named(wgsl), "{family:?}: Params fields differ between Rust and WGSL");
}
