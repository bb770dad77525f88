//! The allocator of every binary that trains: mimalloc, which each binary declares as its global
//! allocator (`static ALLOCATOR: dpdata_train::Allocator = dpdata_train::Allocator;` under
//! `#[global_allocator]`).
//!
//! A training step allocates its activations afresh and frees them at its end, and its kernels
//! allocate small per-sample buffers by the hundred thousand. glibc's malloc served this badly on
//! rayon's threads: with an arena per thread it unmapped each freed heap, so every step faulted its
//! buffers in again (910,000 page faults in a 120-step run on two threads); with one arena for all
//! threads, the threads queued for its lock (about 850 context switches a step, most of them waits
//! for that lock). mimalloc gives every thread a heap of its own and keeps freed memory for a
//! second before returning it: the Push-T recipe's step on two threads went from 95 to 70 ms
//! (`train/NOTES.md`, "One allocator for two threads").
//!
//! An ingest of log cameras frees decoded frames by the megabyte; kept for a second, they showed as
//! peak memory that grew with a recording's length, so it asks for them to go back after 10 ms
//! ([`return_freed_memory_soon`]).

pub use mimalloc::MiMalloc as Allocator;

/// mimalloc's `mi_option_purge_delay` (the 16th of `mi_option_e` in its `mimalloc.h`, which the
/// sys crate's constants skip): milliseconds before freed memory is returned; 1,000 by default.
const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// The purge delay [`return_freed_memory_soon`] sets, in milliseconds.
const SOON_MS: std::ffi::c_long = 10;

/// Returns freed memory to the system 10 ms after it is freed instead of mimalloc's second, unless
/// `MIMALLOC_PURGE_DELAY` is set (which then rules). For a process that frees large buffers for
/// good at a steady rate (an ingest's frames): on the camera rig of `bench/rig.py` a 4-minute
/// recording peaked at 1.28x a 1-minute one with the default and about 1.1x so, in the same time.
/// Training keeps the default (its steps free and reuse the same buffers), and so does a low-dim
/// ingest (Push-T's took a fifth longer with 10 ms).
pub fn return_freed_memory_soon() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        #[allow(unsafe_code)]
        // SAFETY: sets one of mimalloc's options, which it reads atomically.
        unsafe {
            libmimalloc_sys::mi_option_set(PURGE_DELAY, SOON_MS)
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(unsafe_code)]
    fn the_purge_delay_option_is_the_one_set() {
        // SAFETY: reads and sets mimalloc options.
        let delay = || unsafe { libmimalloc_sys::mi_option_get(PURGE_DELAY) };
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            // mimalloc's default for the purge delay, and no other option's.
            assert_eq!(delay(), 1000);
            return_freed_memory_soon();
            assert_eq!(delay(), SOON_MS);
        }
    }
}
