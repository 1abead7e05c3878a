//! A minimal vector abstraction so each elementwise/row kernel is written once and compiled per ISA.
//!
//! A kernel is a [`SimdOp`] whose `run::<S>()` is generic over a [`Simd`] token; [`dispatch`] calls it
//! inside a `#[target_feature]` wrapper, where every `#[inline(always)]` vector method inlines to the
//! ISA's instructions. `max`/`min` follow x86 `maxps` semantics (`a > b ? a : b`), so a NaN in `b`
//! propagates identically on every path.

use crate::isa::Isa;
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Vector operations on `LANES` f32 lanes. All methods are `unsafe`: the caller guarantees the ISA.
pub(crate) trait Simd: Copy {
    const LANES: usize;
    type V: Copy;
    type M: Copy;

    unsafe fn splat(x: f32) -> Self::V;
    unsafe fn load(ptr: *const f32) -> Self::V;
    unsafe fn store(ptr: *mut f32, v: Self::V);
    unsafe fn add(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn sub(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn mul(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn div(a: Self::V, b: Self::V) -> Self::V;
    /// IEEE square root (correctly rounded on every path).
    unsafe fn sqrt(a: Self::V) -> Self::V;
    /// `a * b + c` with one rounding.
    unsafe fn fma(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    unsafe fn max(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn min(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn abs(a: Self::V) -> Self::V;
    /// `|magnitude|` with the sign of `sign`.
    unsafe fn copysign(magnitude: Self::V, sign: Self::V) -> Self::V;
    unsafe fn round(a: Self::V) -> Self::V;
    unsafe fn floor(a: Self::V) -> Self::V;
    /// `2^n` for integral `n` in `[-126, 127]`; `n = -127` gives +0 (the zero exponent field).
    unsafe fn pow2i(n: Self::V) -> Self::V;
    /// `y 2^n` rounded once, for integral `n` in `[-150, 128]` and `1/2 <= |y| < 2`: two exact power-of-two
    /// factors `2^h`, `2^(n-h)` that stay inside the normal exponent range (AVX-512 has it as one
    /// instruction, `vscalefps`, with the same single rounding).
    #[inline(always)]
    unsafe fn mul_pow2(y: Self::V, n: Self::V) -> Self::V {
        let h = Self::floor(Self::mul(n, Self::splat(0.5)));
        Self::mul(Self::mul(y, Self::pow2i(h)), Self::pow2i(Self::sub(n, h)))
    }
    /// `y 2^n` for integral `n` in `[-127, 127]`, exactly 0 at `n = -127`: one multiply by [`Simd::pow2i`]
    /// (AVX-512: a `vscalefps` masked to zero at -127), for the softmax's exp2, which counts weights under
    /// 2^-126 as none.
    #[inline(always)]
    unsafe fn mul_pow2_or_zero(y: Self::V, n: Self::V) -> Self::V {
        Self::mul(y, Self::pow2i(n))
    }
    unsafe fn lt(a: Self::V, b: Self::V) -> Self::M;
    /// Lanes of `a` where `mask`, else of `b`.
    unsafe fn select(mask: Self::M, a: Self::V, b: Self::V) -> Self::V;
    /// Lanes whose bit patterns are equal (for integers travelling through float lanes).
    unsafe fn eq_bits(a: Self::V, b: Self::V) -> Self::M;
    /// Lane i is `*base.add(index_i * stride)`, `index_i` being lane i of `indices` read as a u32. The
    /// caller guarantees every `index_i * stride` fits in an i32 and addresses a readable element.
    unsafe fn gather(base: *const f32, indices: Self::V, stride: u32) -> Self::V;
    unsafe fn reduce_add(v: Self::V) -> f32;
    unsafe fn reduce_max(v: Self::V) -> f32;

    /// Stores a whole vector past the caches (non-temporal: no read for ownership of the line), for outputs
    /// too large to stay in cache. `ptr` is aligned to the vector's size; a plain store where the ISA has
    /// no such store. Writers end with [`store_fence`] before others read what they wrote.
    #[inline(always)]
    unsafe fn store_stream(ptr: *mut f32, v: Self::V) {
        Self::store(ptr, v)
    }

    /// Loads `n <= LANES` floats (a full vector or a masked tail whose other lanes are `fill`).
    #[inline(always)]
    unsafe fn load_n(ptr: *const f32, n: usize, fill: f32) -> Self::V {
        if n == Self::LANES {
            Self::load(ptr)
        } else {
            Self::load_partial(ptr, n, fill)
        }
    }

    /// Stores the first `n <= LANES` lanes.
    #[inline(always)]
    unsafe fn store_n(ptr: *mut f32, n: usize, v: Self::V) {
        if n == Self::LANES {
            Self::store(ptr, v)
        } else {
            Self::store_partial(ptr, n, v)
        }
    }

    /// Loads `n < LANES` floats, the other lanes set to `fill` (the masked tail of a row).
    #[inline(always)]
    unsafe fn load_partial(ptr: *const f32, n: usize, fill: f32) -> Self::V {
        let mut lanes = [fill; 16];
        std::ptr::copy_nonoverlapping(ptr, lanes.as_mut_ptr(), n);
        Self::load(lanes.as_ptr())
    }

    /// Stores the first `n < LANES` lanes.
    #[inline(always)]
    unsafe fn store_partial(ptr: *mut f32, n: usize, v: Self::V) {
        let mut lanes = [0.0f32; 16];
        Self::store(lanes.as_mut_ptr(), v);
        std::ptr::copy_nonoverlapping(lanes.as_ptr(), ptr, n);
    }

    /// Stores the lanes of `v` interleaved, as `LANES` consecutive triples `[v0_i, v1_i, v2_i]` (an
    /// array of points from their coordinate vectors).
    #[inline(always)]
    unsafe fn store3(ptr: *mut f32, v: [Self::V; 3]) {
        Self::store3_partial(ptr, Self::LANES, v)
    }

    /// The first `n <= LANES` triples of [`Simd::store3`].
    #[inline(always)]
    unsafe fn store3_n(ptr: *mut f32, n: usize, v: [Self::V; 3]) {
        if n == Self::LANES {
            Self::store3(ptr, v)
        } else {
            Self::store3_partial(ptr, n, v)
        }
    }

    /// The first `n <= LANES` triples of [`Simd::store3`], through lane arrays.
    #[inline(always)]
    unsafe fn store3_partial(ptr: *mut f32, n: usize, v: [Self::V; 3]) {
        store_interleaved::<Self, 3>(ptr, n, v)
    }

    /// Stores the first `n <= LANES` lanes of `v` interleaved, as quadruples `[v0_i, v1_i, v2_i, v3_i]`.
    #[inline(always)]
    unsafe fn store4_n(ptr: *mut f32, n: usize, v: [Self::V; 4]) {
        store_interleaved::<Self, 4>(ptr, n, v)
    }

    /// Stores the first `n <= LANES` lanes of `mask` as bools.
    #[inline(always)]
    unsafe fn store_bools(ptr: *mut bool, n: usize, mask: Self::M) {
        let mut lanes = [0.0f32; 16];
        Self::store(lanes.as_mut_ptr(), Self::select(mask, Self::splat(1.0), Self::splat(0.0)));
        for (i, &lane) in lanes.iter().enumerate().take(n) {
            *ptr.add(i) = lane != 0.0;
        }
    }

    /// The first `n <= LANES` of the triples at `ptr` split by position, [`Simd::store3`]'s inverse:
    /// lane i of `out[j]` is `ptr[3 i + j]`; lanes from `n` on repeat the first triple.
    #[inline(always)]
    unsafe fn load3_n(ptr: *const f32, n: usize) -> [Self::V; 3] {
        load3_by_gather::<Self>(ptr, n)
    }

    /// Rows of three floats: lane i of `out[f]` is `*base.add(3 index_i + f)` ([`Simd::gather`]'s
    /// conditions, with stride 3).
    #[inline(always)]
    unsafe fn gather3(base: *const f32, indices: Self::V) -> [Self::V; 3] {
        [
            Self::gather(base, indices, 3),
            Self::gather(base.add(1), indices, 3),
            Self::gather(base.add(2), indices, 3),
        ]
    }

    /// Rows of four floats: lane i of `out[f]` is `*base.add(4 index_i + f)` ([`Simd::gather`]'s
    /// conditions, with stride 4).
    #[inline(always)]
    unsafe fn gather4(base: *const f32, indices: Self::V) -> [Self::V; 4] {
        [
            Self::gather(base, indices, 4),
            Self::gather(base.add(1), indices, 4),
            Self::gather(base.add(2), indices, 4),
            Self::gather(base.add(3), indices, 4),
        ]
    }

    /// Writes the transpose of a block of at most `LANES x LANES`: `dst[i dst_stride + j] = src[j src_stride
    /// + i]` for `i < rows`, `j < cols` (`rows, cols <= LANES`), reading only those elements of `src`.
    ///
    /// AVX2 keeps this plain copy: attention's packing through `transpose_8x8` measured 1.04x the
    /// forward's time on Zen 3 (median of 8 alternating runs at L = 2048).
    #[inline(always)]
    unsafe fn transpose_block(
        src: *const f32,
        src_stride: usize,
        dst: *mut f32,
        dst_stride: usize,
        (rows, cols): (usize, usize),
    ) {
        for i in 0..rows {
            for j in 0..cols {
                *dst.add(i * dst_stride + j) = *src.add(j * src_stride + i);
            }
        }
    }

    /// The register-tile loop of a small matrix product: `acc[i][v] += a[s rows + i] * b[(s cols + v)
    /// LANES ..]` for every step `s < steps`, row `i < rows` and vector `v < cols`; `a` holds `steps x
    /// rows` scalars (each broadcast), `b` holds `steps x cols` vectors. AVX-512 runs attention's two
    /// tiles in hand-scheduled assembly.
    #[inline(always)]
    unsafe fn outer_products<const R: usize, const C: usize>(
        acc: &mut [[Self::V; C]; R],
        (rows, cols): (usize, usize),
        a: *const f32,
        b: *const f32,
        steps: usize,
    ) {
        outer_products_plain::<Self, R, C>(acc, (rows, cols), a, b, steps)
    }
}

/// `dst[i dst_stride + j] = src[j src_stride + i]` for `i < rows`, `j < cols` (a matrix transpose of any
/// size), a [`Simd::transpose_block`] at a time; it reads and writes only those elements.
#[inline(always)]
pub(crate) unsafe fn transpose<S: Simd>(
    src: *const f32,
    src_stride: usize,
    dst: *mut f32,
    dst_stride: usize,
    (rows, cols): (usize, usize),
) {
    for j in (0..cols).step_by(S::LANES) {
        for i in (0..rows).step_by(S::LANES) {
            let block = (S::LANES.min(rows - i), S::LANES.min(cols - j));
            S::transpose_block(
                src.add(j * src_stride + i),
                src_stride,
                dst.add(i * dst_stride + j),
                dst_stride,
                block,
            );
        }
    }
}

/// [`transpose`] as a [`SimdOp`], for callers outside a vector kernel: the same pointer contract.
pub(crate) struct Transpose {
    pub src: *const f32,
    pub src_stride: usize,
    pub dst: *mut f32,
    pub dst_stride: usize,
    pub rows: usize,
    pub cols: usize,
}

impl SimdOp for Transpose {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        transpose::<S>(self.src, self.src_stride, self.dst, self.dst_stride, (self.rows, self.cols))
    }
}

/// Orders this thread's earlier non-temporal stores ([`Simd::store_stream`], weakly ordered) before its
/// later stores, so a task that streamed its output ends with it before other threads read the output.
#[inline(always)]
pub(crate) fn store_fence() {
    // SAFETY: SSE is baseline on x86-64; the fence only orders stores.
    #[cfg(target_arch = "x86_64")]
    unsafe {
        _mm_sfence()
    }
}

/// The length of the first vector of an output run of `n` floats at `out`: with `aligned`, the partial
/// vector up to the vector's alignment (so every whole vector after it may be stored with
/// [`Simd::store_stream`]; 0 when already aligned), else 0. Loops take `lanes = if i < head { head }
/// else { LANES.min(n - i) }` (no closure: a closure body would not inherit the ISA's target features).
#[inline(always)]
pub(crate) fn aligned_head<S: Simd>(out: *const f32, n: usize, aligned: bool) -> usize {
    let bytes = S::LANES * 4;
    if aligned {
        ((bytes - out as usize % bytes) % bytes / 4).min(n)
    } else {
        0
    }
}

/// Stores `lanes` of `v` at `ptr`: a streamed whole vector when `stream` (the address then aligned by
/// [`aligned_head`]), else a plain or masked store.
#[inline(always)]
pub(crate) unsafe fn store_out<S: Simd>(ptr: *mut f32, lanes: usize, v: S::V, stream: bool) {
    if stream && lanes == S::LANES {
        S::store_stream(ptr, v)
    } else {
        S::store_n(ptr, lanes, v)
    }
}

/// Copies `src` to the start of `dst` a vector at a time.
#[inline(always)]
pub(crate) unsafe fn copy<S: Simd>(src: &[f32], dst: &mut [f32]) {
    let dst = &mut dst[..src.len()];
    for (from, to) in src.chunks(S::LANES).zip(dst.chunks_mut(S::LANES)) {
        S::store_n(to.as_mut_ptr(), to.len(), S::load_n(from.as_ptr(), from.len(), 0.0));
    }
}

/// [`Simd::outer_products`] in intrinsics: per step, the `cols` vectors of `b`, then per row one
/// broadcast of `a` multiplied into each.
#[inline(always)]
unsafe fn outer_products_plain<S: Simd, const R: usize, const C: usize>(
    acc: &mut [[S::V; C]; R],
    (rows, cols): (usize, usize),
    a: *const f32,
    b: *const f32,
    steps: usize,
) {
    for s in 0..steps {
        let (a, b) = (a.add(s * rows), b.add(s * cols * S::LANES));
        let mut vectors = [S::splat(0.0); C];
        for (v, vector) in vectors.iter_mut().enumerate().take(cols) {
            *vector = S::load(b.add(v * S::LANES));
        }
        for (i, row) in acc.iter_mut().enumerate().take(rows) {
            let x = S::splat(*a.add(i));
            for (acc, &y) in row.iter_mut().zip(&vectors).take(cols) {
                *acc = S::fma(x, y, *acc);
            }
        }
    }
}

/// The first `n <= LANES` lanes of the `N` vectors `v` stored interleaved (`ptr[N i + j]` is lane i of
/// `v[j]`), through lane arrays.
#[inline(always)]
unsafe fn store_interleaved<S: Simd, const N: usize>(ptr: *mut f32, n: usize, v: [S::V; N]) {
    let mut lanes = [[0.0f32; 16]; N];
    for (lane, v) in lanes.iter_mut().zip(v) {
        S::store(lane.as_mut_ptr(), v);
    }
    for i in 0..n {
        for (field, lane) in lanes.iter().enumerate() {
            *ptr.add(N * i + field) = lane[i];
        }
    }
}

/// [`Simd::load3_n`] as three stride-3 gathers.
#[inline(always)]
unsafe fn load3_by_gather<S: Simd>(ptr: *const f32, n: usize) -> [S::V; 3] {
    S::gather3(ptr, S::load_n(LANE_INDICES.as_ptr().cast(), n, f32::from_bits(0)))
}

/// 0, 1, 2, ...: each lane's index.
pub(crate) static LANE_INDICES: [u32; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15];

/// A zeroed float buffer starting on a 64-byte boundary, so every whole AVX-512 vector at a multiple of
/// 16 floats loads from one cache line (a vector straddling two lines costs two loads).
pub(crate) struct AlignedFloats {
    lines: Vec<CacheLine>,
    len: usize,
}

#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct CacheLine([f32; 16]);

impl AlignedFloats {
    pub(crate) const fn new() -> Self {
        AlignedFloats { lines: Vec::new(), len: 0 }
    }

    pub(crate) fn zeroed(len: usize) -> Self {
        AlignedFloats { lines: vec![CacheLine([0.0; 16]); len.div_ceil(16)], len }
    }

    /// Sets the length to `len`, keeping the first floats as they were; floats past the old end are 0.
    pub(crate) fn resize(&mut self, len: usize) {
        self.lines.resize(len.div_ceil(16), CacheLine([0.0; 16]));
        self.len = len;
    }
}

impl Default for AlignedFloats {
    fn default() -> Self {
        AlignedFloats::new()
    }
}

impl std::ops::Deref for AlignedFloats {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        // SAFETY: the lines hold at least `len` contiguous, initialised floats.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast(), self.len) }
    }
}

impl std::ops::DerefMut for AlignedFloats {
    fn deref_mut(&mut self) -> &mut [f32] {
        // SAFETY: as for `deref`, borrowed mutably.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast(), self.len) }
    }
}

/// Asks for the cache lines of the `len` floats at `ptr` to be brought into L1. A hint: any address is
/// allowed, none faults.
#[inline(always)]
pub(crate) fn prefetch_floats(ptr: *const f32, len: usize) {
    #[cfg(target_arch = "x86_64")]
    for offset in (0..len).step_by(16) {
        // SAFETY: a prefetch never faults or reads architecturally; SSE is baseline on x86-64.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(ptr.wrapping_add(offset).cast()) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (ptr, len);
}

/// A kernel body generic over the vector type.
pub(crate) trait SimdOp {
    type Output;
    /// # Safety
    /// `S` is supported by the running CPU.
    unsafe fn run<S: Simd>(self) -> Self::Output;
}

/// Runs `op` compiled for `isa`. Panics if the CPU lacks `isa` (callers pass a checked level).
pub(crate) fn dispatch<O: SimdOp>(isa: Isa, op: O) -> O::Output {
    assert!(isa.is_supported(), "{} is not supported on this CPU", isa.name());
    // SAFETY: the level was just checked.
    unsafe {
        match isa {
            Isa::Scalar => op.run::<Scalar>(),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => run_avx2(op),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => run_avx512(op),
            #[cfg(not(target_arch = "x86_64"))]
            _ => unreachable!(),
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_avx2<O: SimdOp>(op: O) -> O::Output {
    op.run::<Avx2>()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn run_avx512<O: SimdOp>(op: O) -> O::Output {
    op.run::<Avx512>()
}

/// One lane, plain Rust.
#[derive(Clone, Copy)]
pub(crate) struct Scalar;

impl Simd for Scalar {
    const LANES: usize = 1;
    type V = f32;
    type M = bool;

    #[inline(always)]
    unsafe fn splat(x: f32) -> f32 {
        x
    }
    #[inline(always)]
    unsafe fn load(ptr: *const f32) -> f32 {
        *ptr
    }
    #[inline(always)]
    unsafe fn store(ptr: *mut f32, v: f32) {
        *ptr = v
    }
    #[inline(always)]
    unsafe fn add(a: f32, b: f32) -> f32 {
        a + b
    }
    #[inline(always)]
    unsafe fn sub(a: f32, b: f32) -> f32 {
        a - b
    }
    #[inline(always)]
    unsafe fn mul(a: f32, b: f32) -> f32 {
        a * b
    }
    #[inline(always)]
    unsafe fn div(a: f32, b: f32) -> f32 {
        a / b
    }
    #[inline(always)]
    unsafe fn sqrt(a: f32) -> f32 {
        a.sqrt()
    }
    #[inline(always)]
    unsafe fn fma(a: f32, b: f32, c: f32) -> f32 {
        a.mul_add(b, c)
    }
    #[inline(always)]
    unsafe fn max(a: f32, b: f32) -> f32 {
        if a > b {
            a
        } else {
            b
        }
    }
    #[inline(always)]
    unsafe fn min(a: f32, b: f32) -> f32 {
        if a < b {
            a
        } else {
            b
        }
    }
    #[inline(always)]
    unsafe fn abs(a: f32) -> f32 {
        a.abs()
    }
    #[inline(always)]
    unsafe fn copysign(magnitude: f32, sign: f32) -> f32 {
        magnitude.copysign(sign)
    }
    #[inline(always)]
    unsafe fn round(a: f32) -> f32 {
        a.round_ties_even()
    }
    #[inline(always)]
    unsafe fn floor(a: f32) -> f32 {
        a.floor()
    }
    #[inline(always)]
    unsafe fn pow2i(n: f32) -> f32 {
        f32::from_bits(((n as i32 + 127) as u32) << 23)
    }
    #[inline(always)]
    unsafe fn lt(a: f32, b: f32) -> bool {
        a < b
    }
    #[inline(always)]
    unsafe fn select(mask: bool, a: f32, b: f32) -> f32 {
        if mask {
            a
        } else {
            b
        }
    }
    #[inline(always)]
    unsafe fn eq_bits(a: f32, b: f32) -> bool {
        a.to_bits() == b.to_bits()
    }
    #[inline(always)]
    unsafe fn gather(base: *const f32, indices: f32, stride: u32) -> f32 {
        *base.add(indices.to_bits() as usize * stride as usize)
    }
    #[inline(always)]
    unsafe fn reduce_add(v: f32) -> f32 {
        v
    }
    #[inline(always)]
    unsafe fn reduce_max(v: f32) -> f32 {
        v
    }
}

/// Eight lanes of AVX2 + FMA.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
pub(crate) struct Avx2;

#[cfg(target_arch = "x86_64")]
impl Simd for Avx2 {
    const LANES: usize = 8;
    type V = __m256;
    type M = __m256;

    #[inline(always)]
    unsafe fn splat(x: f32) -> __m256 {
        _mm256_set1_ps(x)
    }
    #[inline(always)]
    unsafe fn load(ptr: *const f32) -> __m256 {
        _mm256_loadu_ps(ptr)
    }
    #[inline(always)]
    unsafe fn store(ptr: *mut f32, v: __m256) {
        _mm256_storeu_ps(ptr, v)
    }
    #[inline(always)]
    unsafe fn store_stream(ptr: *mut f32, v: __m256) {
        _mm256_stream_ps(ptr, v)
    }
    #[inline(always)]
    unsafe fn add(a: __m256, b: __m256) -> __m256 {
        _mm256_add_ps(a, b)
    }
    #[inline(always)]
    unsafe fn sub(a: __m256, b: __m256) -> __m256 {
        _mm256_sub_ps(a, b)
    }
    #[inline(always)]
    unsafe fn mul(a: __m256, b: __m256) -> __m256 {
        _mm256_mul_ps(a, b)
    }
    #[inline(always)]
    unsafe fn div(a: __m256, b: __m256) -> __m256 {
        _mm256_div_ps(a, b)
    }
    #[inline(always)]
    unsafe fn sqrt(a: __m256) -> __m256 {
        _mm256_sqrt_ps(a)
    }
    #[inline(always)]
    unsafe fn fma(a: __m256, b: __m256, c: __m256) -> __m256 {
        _mm256_fmadd_ps(a, b, c)
    }
    #[inline(always)]
    unsafe fn max(a: __m256, b: __m256) -> __m256 {
        _mm256_max_ps(a, b)
    }
    #[inline(always)]
    unsafe fn min(a: __m256, b: __m256) -> __m256 {
        _mm256_min_ps(a, b)
    }
    #[inline(always)]
    unsafe fn abs(a: __m256) -> __m256 {
        _mm256_andnot_ps(_mm256_set1_ps(-0.0), a)
    }
    #[inline(always)]
    unsafe fn copysign(magnitude: __m256, sign: __m256) -> __m256 {
        let sign_bit = _mm256_set1_ps(-0.0);
        _mm256_or_ps(_mm256_andnot_ps(sign_bit, magnitude), _mm256_and_ps(sign_bit, sign))
    }
    #[inline(always)]
    unsafe fn round(a: __m256) -> __m256 {
        _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a)
    }
    #[inline(always)]
    unsafe fn floor(a: __m256) -> __m256 {
        _mm256_floor_ps(a)
    }
    #[inline(always)]
    unsafe fn pow2i(n: __m256) -> __m256 {
        let bits = _mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)));
        _mm256_castsi256_ps(bits)
    }
    #[inline(always)]
    unsafe fn lt(a: __m256, b: __m256) -> __m256 {
        _mm256_cmp_ps::<_CMP_LT_OQ>(a, b)
    }
    #[inline(always)]
    unsafe fn select(mask: __m256, a: __m256, b: __m256) -> __m256 {
        _mm256_blendv_ps(b, a, mask)
    }
    #[inline(always)]
    unsafe fn eq_bits(a: __m256, b: __m256) -> __m256 {
        _mm256_castsi256_ps(_mm256_cmpeq_epi32(_mm256_castps_si256(a), _mm256_castps_si256(b)))
    }
    #[inline(always)]
    unsafe fn gather(base: *const f32, indices: __m256, stride: u32) -> __m256 {
        let offsets = _mm256_mullo_epi32(_mm256_castps_si256(indices), _mm256_set1_epi32(stride as i32));
        _mm256_i32gather_ps::<4>(base, offsets)
    }
    #[inline(always)]
    unsafe fn reduce_add(v: __m256) -> f32 {
        let half = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let quarter = _mm_add_ps(half, _mm_movehl_ps(half, half));
        _mm_cvtss_f32(_mm_add_ss(quarter, _mm_shuffle_ps::<1>(quarter, quarter)))
    }
    #[inline(always)]
    unsafe fn reduce_max(v: __m256) -> f32 {
        let half = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let quarter = _mm_max_ps(half, _mm_movehl_ps(half, half));
        _mm_cvtss_f32(_mm_max_ss(quarter, _mm_shuffle_ps::<1>(quarter, quarter)))
    }
}

/// `Avx512::store3`'s permutes: for output vector o, the indices taking its v0/v1 elements from
/// (v0, v1), then those keeping them and taking its v2 elements from (that, v2).
#[cfg(target_arch = "x86_64")]
static STORE3_PERMUTES: [[[i32; 16]; 2]; 3] = store3_permutes();

#[cfg(target_arch = "x86_64")]
const fn store3_permutes() -> [[[i32; 16]; 2]; 3] {
    let mut out = [[[0; 16]; 2]; 3];
    let mut o = 0;
    while o < 3 {
        let mut j = 0;
        while j < 16 {
            let element = 16 * o + j;
            let (point, axis) = ((element / 3) as i32, element % 3);
            out[o][0][j] = match axis {
                0 => point,
                1 => 16 + point,
                _ => 0,
            };
            out[o][1][j] = if axis == 2 { 16 + point } else { j as i32 };
            j += 1;
        }
        o += 1;
    }
    out
}

/// `Avx512::load3_n`'s permutes: for field j, the indices taking its elements below 32 from (in0, in1),
/// then those keeping them and taking the rest from (that, in2).
#[cfg(target_arch = "x86_64")]
static LOAD3_PERMUTES: [[[i32; 16]; 2]; 3] = load3_permutes();

#[cfg(target_arch = "x86_64")]
const fn load3_permutes() -> [[[i32; 16]; 2]; 3] {
    let mut out = [[[0; 16]; 2]; 3];
    let mut field = 0;
    while field < 3 {
        let mut lane = 0;
        while lane < 16 {
            let element = (3 * lane + field) as i32;
            out[field][0][lane] = if element < 32 { element } else { 0 };
            out[field][1][lane] = if element < 32 { lane as i32 } else { 16 + element - 32 };
            lane += 1;
        }
        field += 1;
    }
    out
}

/// `Avx512::gather4`'s picks of the even and odd floats of two vectors of pairs.
#[cfg(target_arch = "x86_64")]
static EVEN_ODD: [[i32; 16]; 2] = {
    let mut out = [[0; 16]; 2];
    let mut lane = 0;
    while lane < 16 {
        out[0][lane] = 2 * lane as i32;
        out[1][lane] = 2 * lane as i32 + 1;
        lane += 1;
    }
    out
};

/// Sixteen lanes of AVX-512 F.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
pub(crate) struct Avx512;

#[cfg(target_arch = "x86_64")]
impl Simd for Avx512 {
    const LANES: usize = 16;
    type V = __m512;
    type M = __mmask16;

    #[inline(always)]
    unsafe fn splat(x: f32) -> __m512 {
        _mm512_set1_ps(x)
    }
    #[inline(always)]
    unsafe fn load(ptr: *const f32) -> __m512 {
        _mm512_loadu_ps(ptr)
    }
    #[inline(always)]
    unsafe fn store(ptr: *mut f32, v: __m512) {
        _mm512_storeu_ps(ptr, v)
    }
    #[inline(always)]
    unsafe fn store_stream(ptr: *mut f32, v: __m512) {
        _mm512_stream_ps(ptr, v)
    }
    #[inline(always)]
    unsafe fn add(a: __m512, b: __m512) -> __m512 {
        _mm512_add_ps(a, b)
    }
    #[inline(always)]
    unsafe fn sub(a: __m512, b: __m512) -> __m512 {
        _mm512_sub_ps(a, b)
    }
    #[inline(always)]
    unsafe fn mul(a: __m512, b: __m512) -> __m512 {
        _mm512_mul_ps(a, b)
    }
    #[inline(always)]
    unsafe fn div(a: __m512, b: __m512) -> __m512 {
        _mm512_div_ps(a, b)
    }
    #[inline(always)]
    unsafe fn sqrt(a: __m512) -> __m512 {
        _mm512_sqrt_ps(a)
    }
    #[inline(always)]
    unsafe fn fma(a: __m512, b: __m512, c: __m512) -> __m512 {
        _mm512_fmadd_ps(a, b, c)
    }
    #[inline(always)]
    unsafe fn max(a: __m512, b: __m512) -> __m512 {
        _mm512_max_ps(a, b)
    }
    #[inline(always)]
    unsafe fn min(a: __m512, b: __m512) -> __m512 {
        _mm512_min_ps(a, b)
    }
    #[inline(always)]
    unsafe fn abs(a: __m512) -> __m512 {
        _mm512_abs_ps(a)
    }
    #[inline(always)]
    unsafe fn copysign(magnitude: __m512, sign: __m512) -> __m512 {
        let sign_bit = _mm512_set1_epi32(i32::MIN);
        let mag = _mm512_andnot_si512(sign_bit, _mm512_castps_si512(magnitude));
        _mm512_castsi512_ps(_mm512_or_si512(mag, _mm512_and_si512(sign_bit, _mm512_castps_si512(sign))))
    }
    #[inline(always)]
    unsafe fn round(a: __m512) -> __m512 {
        _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a)
    }
    #[inline(always)]
    unsafe fn floor(a: __m512) -> __m512 {
        _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(a)
    }
    #[inline(always)]
    unsafe fn pow2i(n: __m512) -> __m512 {
        let bits = _mm512_slli_epi32::<23>(_mm512_add_epi32(_mm512_cvtps_epi32(n), _mm512_set1_epi32(127)));
        _mm512_castsi512_ps(bits)
    }
    #[inline(always)]
    unsafe fn mul_pow2(y: __m512, n: __m512) -> __m512 {
        _mm512_scalef_ps(y, n)
    }
    #[inline(always)]
    unsafe fn mul_pow2_or_zero(y: __m512, n: __m512) -> __m512 {
        // Kept where n > -127 or NaN (unordered), so NaN still propagates.
        _mm512_maskz_scalef_ps(_mm512_cmp_ps_mask::<_CMP_NLE_UQ>(n, _mm512_set1_ps(-127.0)), y, n)
    }
    #[inline(always)]
    unsafe fn lt(a: __m512, b: __m512) -> __mmask16 {
        _mm512_cmp_ps_mask::<_CMP_LT_OQ>(a, b)
    }
    #[inline(always)]
    unsafe fn select(mask: __mmask16, a: __m512, b: __m512) -> __m512 {
        _mm512_mask_blend_ps(mask, b, a)
    }
    #[inline(always)]
    unsafe fn eq_bits(a: __m512, b: __m512) -> __mmask16 {
        _mm512_cmpeq_epi32_mask(_mm512_castps_si512(a), _mm512_castps_si512(b))
    }
    #[inline(always)]
    unsafe fn gather(base: *const f32, indices: __m512, stride: u32) -> __m512 {
        let offsets = _mm512_mullo_epi32(_mm512_castps_si512(indices), _mm512_set1_epi32(stride as i32));
        _mm512_i32gather_ps::<4>(offsets, base.cast())
    }
    #[inline(always)]
    unsafe fn store_bools(ptr: *mut bool, n: usize, mask: __mmask16) {
        // Lanes of 1 or 0 narrowed to bytes, the first n stored.
        let ones = _mm512_maskz_mov_epi32(mask, _mm512_set1_epi32(1));
        _mm512_mask_cvtepi32_storeu_epi8(ptr.cast(), ((1u32 << n) - 1) as __mmask16, ones);
    }
    #[inline(always)]
    unsafe fn load3_n(ptr: *const f32, n: usize) -> [__m512; 3] {
        if n < 16 {
            return load3_by_gather::<Self>(ptr, n);
        }
        // Three loads and two two-source permutes per field instead of three 16-lane gathers.
        let input = [_mm512_loadu_ps(ptr), _mm512_loadu_ps(ptr.add(16)), _mm512_loadu_ps(ptr.add(32))];
        let mut out = [_mm512_setzero_ps(); 3];
        for (field, [pick01, pick2]) in out.iter_mut().zip(&LOAD3_PERMUTES) {
            let first =
                _mm512_permutex2var_ps(input[0], _mm512_loadu_si512(pick01.as_ptr().cast()), input[1]);
            *field = _mm512_permutex2var_ps(first, _mm512_loadu_si512(pick2.as_ptr().cast()), input[2]);
        }
        out
    }
    #[inline(always)]
    unsafe fn gather4(base: *const f32, indices: __m512) -> [__m512; 4] {
        // Each row's two halves as 64-bit gathers (half the loads of four 32-bit ones), then each half
        // split into its even and odd floats. Offsets count 8-byte pairs: two per row.
        let pairs = _mm512_slli_epi32::<1>(_mm512_castps_si512(indices));
        let (low, high) = (_mm512_castsi512_si256(pairs), _mm512_extracti64x4_epi64::<1>(pairs));
        let (even, odd) = (
            _mm512_loadu_si512(EVEN_ODD[0].as_ptr().cast()),
            _mm512_loadu_si512(EVEN_ODD[1].as_ptr().cast()),
        );
        let mut out = [_mm512_setzero_ps(); 4];
        for (half, fields) in out.chunks_exact_mut(2).enumerate() {
            let half_base = base.add(2 * half).cast();
            let first = _mm512_castpd_ps(_mm512_i32gather_pd::<8>(low, half_base));
            let second = _mm512_castpd_ps(_mm512_i32gather_pd::<8>(high, half_base));
            fields[0] = _mm512_permutex2var_ps(first, even, second);
            fields[1] = _mm512_permutex2var_ps(first, odd, second);
        }
        out
    }
    #[inline(always)]
    unsafe fn transpose_block(
        src: *const f32,
        src_stride: usize,
        dst: *mut f32,
        dst_stride: usize,
        (rows, cols): (usize, usize),
    ) {
        // Source rows past `cols` and lanes past `rows` are not read (zero); destination rows past `rows`
        // and lanes past `cols` are not written.
        let lanes = |n: usize| -> __mmask16 {
            if n == 16 {
                !0
            } else {
                (1 << n) - 1
            }
        };
        let block = std::array::from_fn(|j| {
            if j < cols {
                _mm512_maskz_loadu_ps(lanes(rows), src.add(j * src_stride))
            } else {
                _mm512_setzero_ps()
            }
        });
        for (i, row) in transpose_16x16(block).iter().enumerate().take(rows) {
            _mm512_mask_storeu_ps(dst.add(i * dst_stride), lanes(cols), *row);
        }
    }
    #[inline(always)]
    unsafe fn outer_products<const R: usize, const C: usize>(
        acc: &mut [[__m512; C]; R],
        (rows, cols): (usize, usize),
        a: *const f32,
        b: *const f32,
        steps: usize,
    ) {
        // Whole two-step passes in assembly (the casts only reinterpret `acc` as the array type it already
        // is), an odd last step in intrinsics.
        let passes = steps / 2;
        match (R, C, rows, cols) {
            (9, 3, 9, 3) if passes > 0 => {
                outer_products_9x3(passes, a, b, &mut *(acc as *mut [[__m512; C]; R]).cast())
            }
            (8, 3, 8, 3) if passes > 0 => {
                outer_products_8x3(passes, a, b, &mut *(acc as *mut [[__m512; C]; R]).cast())
            }
            _ => return outer_products_plain::<Self, R, C>(acc, (rows, cols), a, b, steps),
        }
        let done = 2 * passes;
        let (a, b) = (a.add(done * rows), b.add(done * cols * Self::LANES));
        outer_products_plain::<Self, R, C>(acc, (rows, cols), a, b, steps - done)
    }
    #[inline(always)]
    unsafe fn store3(ptr: *mut f32, v: [__m512; 3]) {
        // Output vector o holds triple elements 16 o .. 16 o + 16: the v0/v1 ones picked by a first
        // two-source permute, the v2 ones by a second.
        for (o, [pick01, pick2]) in STORE3_PERMUTES.iter().enumerate() {
            let first = _mm512_permutex2var_ps(v[0], _mm512_loadu_si512(pick01.as_ptr().cast()), v[1]);
            let whole = _mm512_permutex2var_ps(first, _mm512_loadu_si512(pick2.as_ptr().cast()), v[2]);
            _mm512_storeu_ps(ptr.add(16 * o), whole);
        }
    }
    #[inline(always)]
    unsafe fn reduce_add(v: __m512) -> f32 {
        _mm512_reduce_add_ps(v)
    }
    #[inline(always)]
    unsafe fn reduce_max(v: __m512) -> f32 {
        _mm512_reduce_max_ps(v)
    }
    #[inline(always)]
    unsafe fn load_partial(ptr: *const f32, n: usize, fill: f32) -> __m512 {
        _mm512_mask_loadu_ps(_mm512_set1_ps(fill), ((1u32 << n) - 1) as __mmask16, ptr)
    }
    #[inline(always)]
    unsafe fn store_partial(ptr: *mut f32, n: usize, v: __m512) {
        _mm512_mask_storeu_ps(ptr, ((1u32 << n) - 1) as __mmask16, v)
    }
}

/// The loop of an AVX-512 attention tile, two steps per pass: per step the 3 vectors of `b` into
/// zmm29-31, then each row's 3 FMAs, the `embedded` rows taking `a` as a broadcast memory operand (one
/// fused uop per FMA, but a load each), the `broadcast` rows through zmm28. A row is (its offset in `a`
/// in bytes, the positions of its 3 accumulators among the `acc` operands).
#[cfg(target_arch = "x86_64")]
macro_rules! tile_asm {
    ($passes:ident, $a:ident, $b:ident, $step_bytes:literal, embedded [$($e:tt),*], broadcast [$($r:tt),*],
     [$($acc:expr),*]) => {
        std::arch::asm!(
            "2:",
            tile_asm!(@step 0, 0, [$($e),*], [$($r),*]),
            tile_asm!(@step $step_bytes, 192, [$($e),*], [$($r),*]),
            concat!("add {a}, 2 * ", $step_bytes),
            "add {b}, 384",
            "dec {k}",
            "jnz 2b",
            $(inout(zmm_reg) $acc,)*
            a = inout(reg) $a => _,
            b = inout(reg) $b => _,
            k = inout(reg) $passes => _,
            out("zmm28") _,
            out("zmm29") _,
            out("zmm30") _,
            out("zmm31") _,
            options(nostack, readonly),
        )
    };
    (@step $a_at:literal, $b_at:literal, [$(($eo:literal, $e0:literal, $e1:literal, $e2:literal)),*],
     [$(($ro:literal, $r0:literal, $r1:literal, $r2:literal)),*]) => {
        concat!(
            "vmovups zmm29, [{b} + ", $b_at, "]\n",
            "vmovups zmm30, [{b} + ", $b_at, " + 64]\n",
            "vmovups zmm31, [{b} + ", $b_at, " + 128]\n",
            $(
                "vfmadd231ps {", $e0, "}, zmm29, dword ptr [{a} + ", $a_at, " + ", $eo, "]{{1to16}}\n",
                "vfmadd231ps {", $e1, "}, zmm30, dword ptr [{a} + ", $a_at, " + ", $eo, "]{{1to16}}\n",
                "vfmadd231ps {", $e2, "}, zmm31, dword ptr [{a} + ", $a_at, " + ", $eo, "]{{1to16}}\n",
            )*
            $(
                "vbroadcastss zmm28, dword ptr [{a} + ", $a_at, " + ", $ro, "]\n",
                "vfmadd231ps {", $r0, "}, zmm29, zmm28\n",
                "vfmadd231ps {", $r1, "}, zmm30, zmm28\n",
                "vfmadd231ps {", $r2, "}, zmm31, zmm28\n",
            )*
        )
    };
}

/// [`Simd::outer_products`] for 9 rows x 3 vectors (attention's score tile), in `passes >= 1` loop
/// passes of two steps each ([`tile_asm!`]): rows 0-2 embedded, rows 3-8 broadcast. That split, and two
/// steps per pass, measured fastest (see the attention module header).
///
/// # Safety
/// AVX-512 F is supported; `a` holds `2 passes x 9` floats and `b` `2 passes x 48`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn outer_products_9x3(passes: usize, a: *const f32, b: *const f32, acc: &mut [[__m512; 3]; 9]) {
    tile_asm!(
        passes, a, b, 36,
        embedded [(0, 0, 1, 2), (4, 3, 4, 5), (8, 6, 7, 8)],
        broadcast [
            (12, 9, 10, 11), (16, 12, 13, 14), (20, 15, 16, 17),
            (24, 18, 19, 20), (28, 21, 22, 23), (32, 24, 25, 26)
        ],
        [
            acc[0][0], acc[0][1], acc[0][2], acc[1][0], acc[1][1], acc[1][2], acc[2][0], acc[2][1], acc[2][2],
            acc[3][0], acc[3][1], acc[3][2], acc[4][0], acc[4][1], acc[4][2], acc[5][0], acc[5][1], acc[5][2],
            acc[6][0], acc[6][1], acc[6][2], acc[7][0], acc[7][1], acc[7][2], acc[8][0], acc[8][1], acc[8][2]
        ]
    )
}

/// [`Simd::outer_products`] for 8 rows x 3 vectors (attention's value tile), as
/// [`outer_products_9x3`]: rows 0-2 embedded, rows 3-7 broadcast.
///
/// # Safety
/// AVX-512 F is supported; `a` holds `2 passes x 8` floats and `b` `2 passes x 48`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn outer_products_8x3(passes: usize, a: *const f32, b: *const f32, acc: &mut [[__m512; 3]; 8]) {
    tile_asm!(
        passes, a, b, 32,
        embedded [(0, 0, 1, 2), (4, 3, 4, 5), (8, 6, 7, 8)],
        broadcast [
            (12, 9, 10, 11), (16, 12, 13, 14), (20, 15, 16, 17),
            (24, 18, 19, 20), (28, 21, 22, 23)
        ],
        [
            acc[0][0], acc[0][1], acc[0][2], acc[1][0], acc[1][1], acc[1][2], acc[2][0], acc[2][1], acc[2][2],
            acc[3][0], acc[3][1], acc[3][2], acc[4][0], acc[4][1], acc[4][2], acc[5][0], acc[5][1], acc[5][2],
            acc[6][0], acc[6][1], acc[6][2], acc[7][0], acc[7][1], acc[7][2]
        ]
    )
}

/// `out[j]` lane `i` = `rows[i]` lane `j` for eight AVX vectors: interleaves floats, then pairs, then
/// swaps 128-bit halves.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn transpose_8x8(rows: [__m256; 8]) -> [__m256; 8] {
    // Per 128-bit half: (r0 r1) floats interleaved, then (r0 r1 r2 r3) as one column each per quarter.
    let low = |a, b| _mm256_unpacklo_ps(a, b);
    let high = |a, b| _mm256_unpackhi_ps(a, b);
    let t = [
        low(rows[0], rows[1]),
        high(rows[0], rows[1]),
        low(rows[2], rows[3]),
        high(rows[2], rows[3]),
        low(rows[4], rows[5]),
        high(rows[4], rows[5]),
        low(rows[6], rows[7]),
        high(rows[6], rows[7]),
    ];
    let quads = |a, b| [_mm256_shuffle_ps::<0x44>(a, b), _mm256_shuffle_ps::<0xee>(a, b)];
    let [c0, c1] = quads(t[0], t[2]);
    let [c2, c3] = quads(t[1], t[3]);
    let [d0, d1] = quads(t[4], t[6]);
    let [d2, d3] = quads(t[5], t[7]);
    // Column j < 4 is (c_j low half, d_j low half); column j + 4 the high halves.
    let (c, d) = ([c0, c1, c2, c3], [d0, d1, d2, d3]);
    std::array::from_fn(|j| {
        if j < 4 {
            _mm256_permute2f128_ps::<0x20>(c[j], d[j])
        } else {
            _mm256_permute2f128_ps::<0x31>(c[j - 4], d[j - 4])
        }
    })
}

/// `out[j]` lane `i` = `rows[i]` lane `j`: interleaves floats, then pairs, then 128-bit lanes twice.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn transpose_16x16(rows: [__m512; 16]) -> [__m512; 16] {
    // Per 128-bit lane L: pairs[2r] = (a0 b0 a1 b1), pairs[2r + 1] = (a2 b2 a3 b3) of rows a = 2r, b = 2r + 1.
    let pairs: [__m512; 16] = std::array::from_fn(|i| {
        let (a, b) = (rows[i & !1], rows[i | 1]);
        if i % 2 == 0 {
            _mm512_unpacklo_ps(a, b)
        } else {
            _mm512_unpackhi_ps(a, b)
        }
    });
    // quads[4g + c], lane L: rows 4g..4g + 4 at column 4L + c.
    let quads: [__m512; 16] = std::array::from_fn(|i| {
        let (g, c) = (i / 4, i % 4);
        let (a, b) = (_mm512_castps_pd(pairs[4 * g + c / 2]), _mm512_castps_pd(pairs[4 * g + c / 2 + 2]));
        _mm512_castpd_ps(if c % 2 == 0 { _mm512_unpacklo_pd(a, b) } else { _mm512_unpackhi_pd(a, b) })
    });
    // halves[8h + 2c + odd]: lanes (L, L + 2) of groups 2h and 2h + 1 at column c, L = odd.
    let halves: [__m512; 16] = std::array::from_fn(|i| {
        let (h, c, odd) = (i / 8, i % 8 / 2, i % 2);
        let (a, b) = (quads[8 * h + c], quads[8 * h + 4 + c]);
        if odd == 0 {
            _mm512_shuffle_f32x4::<0x88>(a, b)
        } else {
            _mm512_shuffle_f32x4::<0xdd>(a, b)
        }
    });
    // Column j = 4L + c: lane L of groups 0, 1, 2, 3.
    std::array::from_fn(|j| {
        let (lane, c) = (j / 4, j % 4);
        let (a, b) = (halves[2 * c + lane % 2], halves[8 + 2 * c + lane % 2]);
        if lane < 2 {
            _mm512_shuffle_f32x4::<0x88>(a, b)
        } else {
            _mm512_shuffle_f32x4::<0xdd>(a, b)
        }
    })
}
