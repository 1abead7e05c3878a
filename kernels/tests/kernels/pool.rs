//! The buffer pool: exact lengths, reuse of returned memory, small buffers left to the allocator.

use rigel_kernels::pool::{give, pooled_bytes, take, MIN_POOLED};

#[test]
fn returned_buffers_are_reused_at_the_asked_length_and_small_ones_are_not_kept() {
    // One test owns the process-wide pool's traffic of these sizes (others use sizes below MIN_POOLED).
    let big = take(3 * MIN_POOLED);
    assert_eq!(big.len(), 3 * MIN_POOLED);
    let address = big.as_ptr();
    give(big);
    assert!(pooled_bytes() >= 3 * MIN_POOLED * 4);
    // A shorter request within a factor 2 gets the same memory, cut to its length.
    let again = take(2 * MIN_POOLED);
    assert_eq!((again.as_ptr(), again.len()), (address, 2 * MIN_POOLED));
    // Returned at full capacity: the original length is available again.
    give(again);
    let whole = take(3 * MIN_POOLED);
    assert_eq!(whole.as_ptr(), address);
    // Far smaller requests do not tie up a large buffer; small buffers are never pooled.
    give(whole);
    let small = take(MIN_POOLED);
    assert_ne!(small.as_ptr(), address);
    let before = pooled_bytes();
    give(vec![0.0; MIN_POOLED / 2]);
    assert_eq!(pooled_bytes(), before);
}
