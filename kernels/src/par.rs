//! Explicit parallelism argument. Results never depend on it: parallel kernels split work into fixed
//! chunks and reduce in a fixed order, so `Seq` and `Rayon` give bit-identical outputs.

/// How a kernel may use threads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Par {
    /// Run on the calling thread only.
    Seq,
    /// Split fixed-size chunks over the current rayon pool.
    #[default]
    Rayon,
}
