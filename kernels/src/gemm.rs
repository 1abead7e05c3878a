//! Single-precision GEMM: `C (m x n) = A (m x k) * B (k x n)` or `C += A * B`.
//!
//! Operands are strided views, so a transpose is a swap of strides and costs no copy.
//! [`sgemm`] dispatches on [`crate::isa::active`]; [`sgemm_reference`] is the plain twin the tests
//! compare every path against.
//!
//! The fast path is BLIS-structured: `gemm/driver.rs` holds the five cache-blocking loops, `gemm/pack.rs`
//! the panel packing, and `gemm/{avx512,avx2,scalar}.rs` one register micro-kernel per instruction set
//! (AVX-512 14 x 32, AVX2+FMA 6 x 16, portable 4 x 8), each with its `MR, NR, KC, MC, NC` and its packer of
//! A panels whose rows are contiguous (AVX-512: in-register 16 x 16 transposes, AVX2 8 x 8; scalar: the plain
//! copy).
//! [`PackedB`] packs a right operand once for repeated products ([`sgemm_packed`], same bits); [`PackedA`]
//! does the same for a left operand ([`sgemm_packed_ab`]: both pre-packed, same bits again).
//!
//! Determinism: every C element sums its k terms in k order inside one register per KC block and adds the
//! KC blocks in order, whatever the thread count or tile split: 1 and 2 threads give identical bits.

mod avx2;
mod avx512;
mod driver;
mod kernel;
mod pack;
mod scalar;

use crate::isa::Isa;
use crate::par::Par;

/// A read-only strided matrix view: element `(i, j)` is `data[i * row_stride + j * col_stride]`.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub row_stride: usize,
    pub col_stride: usize,
}

/// A mutable strided matrix view with the same addressing as [`MatRef`].
#[derive(Debug)]
pub struct MatMut<'a> {
    pub data: &'a mut [f32],
    pub rows: usize,
    pub cols: usize,
    pub row_stride: usize,
    pub col_stride: usize,
}

impl<'a> MatRef<'a> {
    /// A row-major `rows x cols` view of `data`.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        MatRef { data, rows, cols, row_stride: cols, col_stride: 1 }
    }

    /// The transposed view (no copy).
    pub fn t(self) -> Self {
        MatRef {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
        }
    }

    #[inline]
    pub fn at(&self, i: usize, j: usize) -> f32 {
        self.data[i * self.row_stride + j * self.col_stride]
    }

    /// Panics unless every addressed element lies inside `data`.
    pub fn check_bounds(&self) {
        if self.rows > 0 && self.cols > 0 {
            let last = (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride;
            assert!(
                last < self.data.len(),
                "matrix view out of bounds: last index {last}, len {}",
                self.data.len()
            );
        }
    }
}

impl<'a> MatMut<'a> {
    /// A row-major `rows x cols` view of `data`.
    pub fn row_major(data: &'a mut [f32], rows: usize, cols: usize) -> Self {
        MatMut { data, rows, cols, row_stride: cols, col_stride: 1 }
    }

    /// Panics unless every addressed element lies inside `data`.
    pub fn check_bounds(&self) {
        if self.rows > 0 && self.cols > 0 {
            let last = (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride;
            assert!(
                last < self.data.len(),
                "matrix view out of bounds: last index {last}, len {}",
                self.data.len()
            );
        }
    }
}

/// Whether the product overwrites or accumulates into `C`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Accum {
    /// `C = A B`
    Replace,
    /// `C += A B`
    Add,
}

/// `C = A B` or `C += A B` with the active instruction set.
pub fn sgemm(accum: Accum, a: MatRef, b: MatRef, c: MatMut, par: Par) {
    sgemm_with(crate::isa::active(), accum, a, b, c, par)
}

/// [`sgemm`] on an explicit instruction set (tests force each path with it).
pub fn sgemm_with(isa: Isa, accum: Accum, a: MatRef, b: MatRef, c: MatMut, par: Par) {
    check_dims(&a, &b, &c);
    check_no_overlap(&c);
    assert!(isa.is_supported(), "gemm: {} is not supported on this CPU", isa.name());
    let (a, b) = (driver::ASource::View(a), driver::BSource::View(b));
    match isa {
        Isa::Scalar => driver::gemm::<scalar::ScalarKernel>(accum, a, b, c, par),
        Isa::Avx2 => driver::gemm::<avx2::Avx2Kernel>(accum, a, b, c, par),
        Isa::Avx512 => driver::gemm::<avx512::Avx512Kernel>(accum, a, b, c, par),
    }
}

/// A `B` operand packed once for one instruction set's micro-kernel, so many products against it skip
/// the packing (attention's key and value tiles; weights reused across calls).
#[derive(Clone, Debug)]
pub struct PackedB {
    isa: Isa,
    rows: usize,
    cols: usize,
    data: Vec<f32>,
}

impl PackedB {
    /// Packs `b` for `isa`'s micro-kernel.
    pub fn new(isa: Isa, b: MatRef) -> PackedB {
        b.check_bounds();
        assert!(isa.is_supported(), "gemm: {} is not supported on this CPU", isa.name());
        let data = match isa {
            Isa::Scalar => driver::pack_b_all::<scalar::ScalarKernel>(b),
            Isa::Avx2 => driver::pack_b_all::<avx2::Avx2Kernel>(b),
            Isa::Avx512 => driver::pack_b_all::<avx512::Avx512Kernel>(b),
        };
        PackedB { isa, rows: b.rows, cols: b.cols, data }
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }
}

/// `C = A B` or `C += A B` with a pre-packed `B`, on the instruction set it was packed for. Gives the
/// same bits as [`sgemm_with`] on that set.
pub fn sgemm_packed(accum: Accum, a: MatRef, b: &PackedB, c: MatMut, par: Par) {
    assert_eq!(a.cols, b.rows, "gemm: inner dimensions differ");
    assert_eq!((c.rows, c.cols), (a.rows, b.cols), "gemm: output shape differs");
    a.check_bounds();
    c.check_bounds();
    check_no_overlap(&c);
    gemm_packed(accum, driver::ASource::View(a), b, c, par)
}

/// `C (rows.len() x n) = X[rows] B`, the rows of row-major `x` (`cols` wide) gathered by the packing.
pub(crate) fn sgemm_gathered(
    accum: Accum,
    x: &[f32],
    cols: usize,
    rows: &[u32],
    b: &PackedB,
    c: MatMut,
    par: Par,
) {
    assert_eq!(cols, b.rows, "gemm: inner dimensions differ");
    assert_eq!((c.rows, c.cols), (rows.len(), b.cols), "gemm: output shape differs");
    assert!(rows.iter().all(|&r| (r as usize + 1) * cols <= x.len()), "gemm: gathered row out of range");
    c.check_bounds();
    check_no_overlap(&c);
    gemm_packed(accum, driver::ASource::Gathered { x, cols, rows }, b, c, par)
}

/// An `A` operand packed once for one instruction set's micro-kernel: KC-deep blocks, each holding all
/// MR-row panels (`gemm/pack.rs` layout). Attention packs a query tile once for all its key tiles.
#[derive(Clone, Debug)]
pub struct PackedA {
    isa: Isa,
    rows: usize,
    cols: usize,
    data: Vec<f32>,
}

impl PackedA {
    /// Packs `a` for `isa`'s micro-kernel.
    pub fn new(isa: Isa, a: MatRef) -> PackedA {
        a.check_bounds();
        assert!(isa.is_supported(), "gemm: {} is not supported on this CPU", isa.name());
        let data = match isa {
            Isa::Scalar => driver::pack_a_all::<scalar::ScalarKernel>(a),
            Isa::Avx2 => driver::pack_a_all::<avx2::Avx2Kernel>(a),
            Isa::Avx512 => driver::pack_a_all::<avx512::Avx512Kernel>(a),
        };
        PackedA { isa, rows: a.rows, cols: a.cols, data }
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }
}

/// `C = A B` or `C += A B` with both operands pre-packed for the same instruction set. Gives the same
/// bits as [`sgemm_with`] on that set.
pub fn sgemm_packed_ab(accum: Accum, a: &PackedA, b: &PackedB, c: MatMut, par: Par) {
    assert_eq!(a.isa, b.isa, "gemm: operands packed for different instruction sets");
    assert_eq!(a.cols, b.rows, "gemm: inner dimensions differ");
    assert_eq!((c.rows, c.cols), (a.rows, b.cols), "gemm: output shape differs");
    c.check_bounds();
    check_no_overlap(&c);
    let a = driver::ASource::Packed { data: &a.data, rows: a.rows, cols: a.cols };
    gemm_packed(accum, a, b, c, par)
}

/// `C = A B` or `C += A B` with a pre-packed `A` (on the instruction set it was packed for) and `B` packed
/// on the fly. Gives the same bits as [`sgemm_with`] on that set.
pub fn sgemm_packed_a(accum: Accum, a: &PackedA, b: MatRef, c: MatMut, par: Par) {
    assert_eq!(a.cols, b.rows, "gemm: inner dimensions differ");
    assert_eq!((c.rows, c.cols), (a.rows, b.cols), "gemm: output shape differs");
    b.check_bounds();
    c.check_bounds();
    check_no_overlap(&c);
    let (packed, b) =
        (driver::ASource::Packed { data: &a.data, rows: a.rows, cols: a.cols }, driver::BSource::View(b));
    match a.isa {
        Isa::Scalar => driver::gemm::<scalar::ScalarKernel>(accum, packed, b, c, par),
        Isa::Avx2 => driver::gemm::<avx2::Avx2Kernel>(accum, packed, b, c, par),
        Isa::Avx512 => driver::gemm::<avx512::Avx512Kernel>(accum, packed, b, c, par),
    }
}

fn gemm_packed(accum: Accum, a: driver::ASource, b: &PackedB, c: MatMut, par: Par) {
    let packed = driver::BSource::Packed(&b.data);
    match b.isa {
        Isa::Scalar => driver::gemm::<scalar::ScalarKernel>(accum, a, packed, c, par),
        Isa::Avx2 => driver::gemm::<avx2::Avx2Kernel>(accum, a, packed, c, par),
        Isa::Avx512 => driver::gemm::<avx512::Avx512Kernel>(accum, a, packed, c, par),
    }
}

/// Panics unless distinct `(i, j)` of `c` address distinct floats (tiles are written concurrently).
fn check_no_overlap(c: &MatMut) {
    let (r, cs, rs) = (c.rows, c.col_stride, c.row_stride);
    let row_span = c.cols.saturating_sub(1) * cs;
    let col_span = r.saturating_sub(1) * rs;
    let rows_apart = (c.cols <= 1 || cs > 0) && (r <= 1 || rs > row_span);
    let cols_apart = (r <= 1 || rs > 0) && (c.cols <= 1 || cs > col_span);
    let empty = r == 0 || c.cols == 0;
    assert!(empty || rows_apart || cols_apart, "gemm: output view has overlapping elements");
}

fn check_dims(a: &MatRef, b: &MatRef, c: &MatMut) {
    assert_eq!(a.cols, b.rows, "gemm: inner dimensions differ");
    assert_eq!((c.rows, c.cols), (a.rows, b.cols), "gemm: output shape differs");
    a.check_bounds();
    b.check_bounds();
    c.check_bounds();
}

/// Plain triple loop, accumulating in f32 in k order; the twin every fast path is tested against.
pub fn sgemm_reference(accum: Accum, a: MatRef, b: MatRef, c: MatMut) {
    check_dims(&a, &b, &c);
    for i in 0..a.rows {
        for j in 0..b.cols {
            let mut sum = 0.0f32;
            for p in 0..a.cols {
                sum += a.at(i, p) * b.at(p, j);
            }
            let slot = &mut c.data[i * c.row_stride + j * c.col_stride];
            *slot = match accum {
                Accum::Replace => sum,
                Accum::Add => *slot + sum,
            };
        }
    }
}
