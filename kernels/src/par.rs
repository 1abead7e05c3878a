//! Explicit parallelism argument. Results never depend on it: parallel kernels split work into fixed
//! chunks and reduce in a fixed order, so `Seq` and `Rayon` give bit-identical outputs.

use rayon::prelude::*;

/// How a kernel may use threads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Par {
    /// Run on the calling thread only.
    Seq,
    /// Split fixed-size chunks over the current rayon pool.
    #[default]
    Rayon,
}

/// Runs `f(first_element, chunk)` over `out` split every `chunk` elements (fixed boundaries, whatever the
/// thread count), on the calling thread or the rayon pool.
pub(crate) fn for_each_chunk(
    par: Par,
    out: &mut [f32],
    chunk: usize,
    f: impl Fn(usize, &mut [f32]) + Sync + Send,
) {
    let chunk = chunk.max(1);
    match par {
        Par::Seq => out.chunks_mut(chunk).enumerate().for_each(|(i, c)| f(i * chunk, c)),
        Par::Rayon => out.par_chunks_mut(chunk).enumerate().for_each(|(i, c)| f(i * chunk, c)),
    }
}
