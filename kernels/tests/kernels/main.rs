//! The kernels crate's one test binary: every fast path the CPU supports against its reference twin.

mod support;

mod adamw;
mod attention;
mod cache;
mod elementwise;
mod gathered;
mod gemm;
mod norm;
mod peak;
mod pool;
mod raster;
mod shade;
mod signal;
mod softmax;
mod vecmath;
