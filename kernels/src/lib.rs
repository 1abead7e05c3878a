//! Compute kernels of Rigel. Kernels see slices, dimensions and strides, never a tensor type; every
//! `unsafe` block and `#[target_feature]` function of the project lives in this crate (with the one
//! piece of operating-system FFI, the stop-signal handler of [`signal`]).
//!
//! Each kernel has a plain reference twin (`*_reference`) that the tests compare every SIMD path against.
//! The instruction set is chosen once at run time ([`isa::active`]) and can be forced with the
//! environment variable `RIGEL_ISA=scalar|avx2|avx512` so tests reach each path on one machine.

pub mod adamw;
pub mod attention;
pub mod cache;
pub mod elementwise;
pub mod gathered;
pub mod gemm;
pub mod isa;
pub mod norm;
pub mod par;
pub mod peak;
pub mod pool;
pub mod raster;
pub mod shade;
pub mod signal;
mod simd;
pub mod softmax;
pub mod vecmath;

pub use par::Par;
