//! Keeps freed memory in the process between training steps.
//!
//! A training step allocates its activations afresh (hundreds of MB for `small` at batch 256,
//! gigabytes for `paper`) and frees them at its end. With glibc's defaults, buffers over its mmap
//! threshold are mapped and unmapped every step and freed heap tops are returned to the system, so
//! each step pays the kernel to fault the same pages in again and zero them (measured in
//! `train/NOTES.md`). Raising both thresholds keeps the pages.
//!
//! The thresholds hold for the main arena only in practice: a thread other than the main one
//! allocates from an arena of its own, whose heaps glibc unmaps when their top is free whatever the
//! trim threshold. Training runs on rayon's threads, so with the default arenas a `small` step at
//! batch 256 still faulted in 3,600 pages on one thread and 8,000 on two (a third of the two-thread
//! step's CPU time in the kernel). One arena for every thread keeps them: 40,000 faults in a
//! 120-step run instead of 470,000 (one thread) and 910,000 (two threads). The step's allocations are
//! few and large, so the threads hardly contend for the arena's lock.

use std::sync::Once;

/// glibc's largest mmap threshold (`HEAP_MAX_SIZE / 2` on 64-bit): buffers under 32 MiB come from
/// the heap.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD: i32 = 32 << 20;

/// Sets the allocator's thresholds once per process (glibc only; elsewhere nothing).
pub(crate) fn keep_freed_memory() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        #[allow(unsafe_code)]
        // SAFETY: mallopt only sets allocator parameters; it is safe to call at any time.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
            libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
            libc::mallopt(libc::M_ARENA_MAX, 1);
        }
    });
}
