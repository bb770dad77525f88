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

pub use mimalloc::MiMalloc as Allocator;
