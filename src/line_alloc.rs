//! The process's allocator: the system's, with every block of 4 KiB or more starting on a
//! 64-byte cache line. The kernels store activations 16 f32 (one line) at a time; from the
//! system allocator a large block starts 16 bytes past a page, so each such store straddles two
//! lines and the core must read both first.

use std::alloc::{GlobalAlloc, Layout, System};

/// The allocator `main` installs ([`LineAligned`]).
pub struct LineAligned;

/// Keeps large blocks in the heap, where freed ones are reused, instead of mapping each afresh
/// (call once, first thing in `main`). glibc raises its threshold for mapping a block after
/// freeing a mapped one, but not for aligned blocks, so without this every output a run
/// allocates would be mapped, faulted in page by page and unmapped again (about 900 page faults
/// a whole-map and detector run pair). Other C libraries keep their own policy.
pub fn keep_large_blocks_in_the_heap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before any other thread starts.
    unsafe {
        // glibc's largest mapping threshold (32 MiB on 64-bit), and trimming the heap's top
        // only past 128 MiB free.
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 128 << 20);
    }
}

/// Blocks from this size on are aligned to [`LINE_BYTES`].
const LARGE: usize = 4096;
/// One cache line.
const LINE_BYTES: usize = 64;

/// `layout` with its alignment raised to a cache line when it is large (the same answer for the
/// same layout, so `dealloc` and `realloc` see what `alloc` used).
fn adjusted(layout: Layout) -> Layout {
    if layout.size() >= LARGE && layout.align() < LINE_BYTES {
        // Fails only for a size within 63 bytes of isize::MAX, which then keeps its own
        // alignment (the same answer every time).
        layout.align_to(LINE_BYTES).unwrap_or(layout)
    } else {
        layout
    }
}

// SAFETY: every call forwards to `System` with the layout `adjusted` gives, which is a valid
// layout at least as strict as the caller's, and the same one for the block's later calls.
unsafe impl GlobalAlloc for LineAligned {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: as for the impl: a valid, nonzero-size layout (the caller's contract).
        unsafe { System.alloc(adjusted(layout)) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(adjusted(layout)) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `alloc` with `adjusted(layout)`.
        unsafe { System.dealloc(ptr, adjusted(layout)) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let old = adjusted(layout);
        // SAFETY: the caller's contract: `new_size` with `layout.align()` is a valid layout.
        let new = adjusted(unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) });
        if old.align() == new.align() {
            // SAFETY: `ptr` came from `System` with `old`; the alignment stays.
            return unsafe { System.realloc(ptr, old, new_size) };
        }
        // SAFETY: a fresh block of `new`, the old one's bytes copied (as many as both hold),
        // then the old one freed with the layout it was allocated with.
        unsafe {
            let fresh = System.alloc(new);
            if !fresh.is_null() {
                std::ptr::copy_nonoverlapping(ptr, fresh, old.size().min(new_size));
                System.dealloc(ptr, old);
            }
            fresh
        }
    }
}
