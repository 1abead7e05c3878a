//! A process-wide pool of large float buffers, so a training step reuses the memory of the step before
//! instead of page-faulting fresh pages for every activation and gradient (a 64 MiB output is 16384
//! faults of 4 KiB pages, each zeroed by the kernel, before the first byte of work).
//!
//! [`take`] hands out a buffer of exactly the asked length whose contents are unspecified (floats left by
//! an earlier user, or zeros): callers are kernels that write every element. [`give`] returns a buffer.
//! Only buffers of at least [`MIN_POOLED`] floats are kept (smaller ones come cheaply from the
//! allocator's own free lists), at most [`MAX_POOLED_BYTES`] in all. Contents never reach results, so
//! the pool cannot change a bit of any output.

use std::sync::Mutex;

/// Buffers shorter than this (256 KiB) are left to the allocator.
pub const MIN_POOLED: usize = 1 << 16;
/// The most memory the pool holds on to (buffers given beyond it are freed).
pub const MAX_POOLED_BYTES: usize = 2 << 30;

struct Pool {
    buffers: Vec<Vec<f32>>,
    bytes: usize,
}

static POOL: Mutex<Pool> = Mutex::new(Pool { buffers: Vec::new(), bytes: 0 });

fn lock() -> std::sync::MutexGuard<'static, Pool> {
    POOL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A buffer of `len` floats with unspecified contents: the smallest pooled one of `len` to `2 len`
/// floats, cut to `len`, or a fresh zeroed one.
pub fn take(len: usize) -> Vec<f32> {
    if len >= MIN_POOLED {
        let mut pool = lock();
        let best = (pool.buffers.iter().enumerate())
            .filter(|(_, b)| b.len() >= len && b.len() <= 2 * len)
            .min_by_key(|(_, b)| b.len())
            .map(|(i, _)| i);
        if let Some(i) = best {
            let mut buffer = pool.buffers.swap_remove(i);
            pool.bytes -= buffer.len() * 4;
            buffer.truncate(len);
            return buffer;
        }
    }
    vec![0.0; len]
}

/// Returns a buffer for reuse by [`take`] (kept at its full capacity).
pub fn give(mut buffer: Vec<f32>) {
    if buffer.capacity() < MIN_POOLED {
        return;
    }
    // Back to full capacity (the tail past a shortened length is written once, then reused as is).
    buffer.resize(buffer.capacity(), 0.0);
    let mut pool = lock();
    if pool.bytes + buffer.len() * 4 <= MAX_POOLED_BYTES {
        pool.bytes += buffer.len() * 4;
        pool.buffers.push(buffer);
    }
}

/// Bytes the pool holds now.
pub fn pooled_bytes() -> usize {
    lock().bytes
}
