//! The software rasteriser's hot loops: vertex projection ([`project`], world positions to
//! [`ProjectedVertex`], a vector of vertices at a time), triangle setup (projected corners to edge
//! functions and pixel bounds, [`setup_triangles`], a vector of triangles at a time) and scan conversion
//! into a band z-buffer ([`rasterize`], a vector of pixels at a time). Each has a plain one-at-a-time
//! twin.
//!
//! A band is `rows` image rows of `width` pixels starting at image row `y0`; its [`BandBuffer`] keeps,
//! per pixel in row-major order, the nearest fragment's inverse view depth, its triangle and its three
//! screen weights scaled by the corners' inverse depths, each as its own plane (structure of arrays).
//! The depth (`1 / inv_depth`) and the perspective-correct barycentrics (`weights * depth`) are left to
//! the caller's resolve, so drawing needs no division. Pixel (x, y) has its centre at (x + 0.5, y + 0.5).
//! A fragment replaces the stored one only when strictly nearer (larger inverse depth), so drawing
//! triangles in index order keeps ties on the lower index.
//!
//! Setup scales each corner's edge function by that corner's inverse depth, so the edge functions give
//! the depth-weighted weights directly, their sum is the inverse depth, and, inverse depths being
//! positive, their signs still tell coverage. The fast scan conversion evaluates `LANES` pixels of a row
//! at once: the three weights, coverage, the inverse depth, a compare against the stored ones and
//! blended stores. Both fast paths repeat their twin's arithmetic operation for operation (multiplies
//! and adds, no FMA; IEEE division, floor), so every path gives the same bits.

use crate::isa::{self, Isa};
use crate::simd::{dispatch, Simd, SimdOp};

/// `BandBuffer::triangle` of a pixel nothing was drawn on.
pub const NO_TRIANGLE: u32 = u32::MAX;

/// `ScreenTriangle::clipped` of a triangle drawn whole (its corners are the source triangle's).
pub const NOT_CLIPPED: u32 = u32::MAX;

/// A projected (possibly clipped) triangle ready for scan conversion (64 bytes, one cache line).
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct ScreenTriangle {
    /// Edge functions scaled to barycentrics times the corners' inverse view depths: corner i's screen
    /// weight times its inverse depth at pixel centre (x, y) is `edges[i][0] * x + (edges[i][1] * y +
    /// edges[i][2])` (the bracket is shared by a row).
    pub edges: [[f32; 3]; 3],
    /// The source triangle's index, stored in `BandBuffer::triangle`.
    pub triangle: u32,
    /// Index into the clipped-corner list when clipped, [`NOT_CLIPPED`] otherwise.
    pub clipped: u32,
    /// Inclusive pixel bounds of the pixel centres it may cover, inside the image.
    pub x_first: u16,
    pub x_last: u16,
    pub y_first: u16,
    pub y_last: u16,
}

/// A clipped triangle's corners as barycentrics of its source triangle: `corners[i][j]` is corner i's
/// weight of source vertex j.
pub type ClippedCorners = [[f32; 3]; 3];

/// One band's z-buffer planes, sized for `width * rows` pixels plus a vector of slack, so a row's last
/// vector may read and write back (unchanged) lanes past the band's end.
#[derive(Clone, Debug, Default)]
pub struct BandBuffer {
    width: usize,
    rows: usize,
    /// Inverse view depth of the nearest fragment, 0 where nothing was drawn.
    pub inv_depth: Vec<f32>,
    /// Its triangle, [`NO_TRIANGLE`] where nothing was drawn.
    pub triangle: Vec<u32>,
    /// Its screen weights times the corners' inverse depths, as weights of the source triangle's
    /// vertices (clipped triangles mapped through their corners); stale where nothing was drawn.
    pub weights: [Vec<f32>; 3],
}

/// Pixels past a band's end that a row's last vector may touch (the widest vector).
pub(crate) const SLACK: usize = 16;

impl BandBuffer {
    /// Sizes the planes for bands of `width` x `rows` pixels and clears the first `rows_used` rows.
    pub fn clear(&mut self, width: usize, rows: usize, rows_used: usize) {
        assert!(rows_used <= rows);
        let len = width * rows + SLACK;
        (self.width, self.rows) = (width, rows);
        self.inv_depth.resize(len, 0.0);
        self.triangle.resize(len, NO_TRIANGLE);
        self.weights.iter_mut().for_each(|plane| plane.resize(len, 0.0));
        let used = width * rows_used;
        self.inv_depth[..used].fill(0.0);
        self.triangle[..used].fill(NO_TRIANGLE);
    }

    /// Pixels per row.
    pub fn width(&self) -> usize {
        self.width
    }
}

/// The triangles a band draws: `triangles[i]` for each `i` of `indices`, in that order, with the
/// corners that `ScreenTriangle::clipped` indexes.
#[derive(Clone, Copy, Debug)]
pub struct Bin<'a> {
    pub triangles: &'a [ScreenTriangle],
    pub indices: &'a [u32],
    pub clipped_corners: &'a [ClippedCorners],
}

/// Draws `bin` into the band of `band_rows` rows starting at image row `y0`.
pub fn rasterize(buffer: &mut BandBuffer, y0: usize, band_rows: usize, bin: Bin) {
    rasterize_with(isa::active(), buffer, y0, band_rows, bin)
}

/// [`rasterize`] on an explicit instruction set.
pub fn rasterize_with(isa: Isa, buffer: &mut BandBuffer, y0: usize, band_rows: usize, bin: Bin) {
    check_band(buffer, band_rows);
    dispatch(isa, Rasterize { buffer, y0, band_rows, bin })
}

/// The plain twin of [`rasterize`]: one pixel at a time.
pub fn rasterize_reference(buffer: &mut BandBuffer, y0: usize, band_rows: usize, bin: Bin) {
    check_band(buffer, band_rows);
    let width = buffer.width;
    for &index in bin.indices {
        let t = &bin.triangles[index as usize];
        let corners = bin.clipped_corners.get(t.clipped as usize);
        let (y_first, y_last) = band_rows_of(t, y0, band_rows);
        for y in y_first..=y_last {
            let row = t.edges.map(|[_, ny, offset]| ny * (y as f32 + 0.5) + offset);
            for x in t.x_first as usize..=t.x_last as usize {
                let px = x as f32 + 0.5;
                let weighted = [0, 1, 2].map(|i| t.edges[i][0] * px + row[i]);
                if weighted.iter().any(|&v| v < 0.0) {
                    continue;
                }
                let inv_depth = (weighted[0] + weighted[1]) + weighted[2];
                let k = (y - y0) * width + x;
                if inv_depth > buffer.inv_depth[k] {
                    let weights = match corners {
                        None => weighted,
                        Some(c) => [0, 1, 2]
                            .map(|j| (weighted[0] * c[0][j] + weighted[1] * c[1][j]) + weighted[2] * c[2][j]),
                    };
                    buffer.inv_depth[k] = inv_depth;
                    buffer.triangle[k] = t.triangle;
                    for (plane, weight) in buffer.weights.iter_mut().zip(weights) {
                        plane[k] = weight;
                    }
                }
            }
        }
    }
}

fn check_band(buffer: &BandBuffer, band_rows: usize) {
    assert!(band_rows >= 1 && band_rows <= buffer.rows, "band has {band_rows} rows of {}", buffer.rows);
}

/// The inclusive rows of `t` inside the band.
fn band_rows_of(t: &ScreenTriangle, y0: usize, band_rows: usize) -> (usize, usize) {
    ((t.y_first as usize).max(y0), (t.y_last as usize).min(y0 + band_rows - 1))
}

struct Rasterize<'a> {
    buffer: &'a mut BandBuffer,
    y0: usize,
    band_rows: usize,
    bin: Bin<'a>,
}

/// Pixel-centre offsets of the lanes.
pub(crate) static LANE_CENTRES: [f32; 16] =
    [0.5, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5, 8.5, 9.5, 10.5, 11.5, 12.5, 13.5, 14.5, 15.5];

impl SimdOp for Rasterize<'_> {
    type Output = ();

    // No closures over vector values here or below: a closure does not inherit the ISA's target
    // features, so its intrinsics would become calls.
    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let width = self.buffer.width;
        let inv_depth_plane = self.buffer.inv_depth.as_mut_ptr();
        // Triangle indices travel through float lanes as bit patterns (only moved, never computed on).
        let triangle_plane = self.buffer.triangle.as_mut_ptr().cast::<f32>();
        let [w0, w1, w2] = &mut self.buffer.weights;
        let weight_planes = [w0.as_mut_ptr(), w1.as_mut_ptr(), w2.as_mut_ptr()];
        let centres = S::load(LANE_CENTRES.as_ptr());
        let lane_count = S::splat(S::LANES as f32);
        let zero = S::splat(0.0);
        for &index in self.bin.indices {
            let t = &self.bin.triangles[index as usize];
            // The unchecked accesses below rely on it (a cheap, always-taken branch).
            assert!((t.x_last as usize) < width, "triangle {} is wider than the band", t.triangle);
            let corners = self.bin.clipped_corners.get(t.clipped as usize);
            let (y_first, y_last) = band_rows_of(t, self.y0, self.band_rows);
            let [e0, e1, e2] = t.edges;
            let (nx0, nx1, nx2) = (S::splat(e0[0]), S::splat(e1[0]), S::splat(e2[0]));
            let id = S::splat(f32::from_bits(t.triangle));
            // A lane is in the triangle's columns when its centre is within `reach` of the columns' middle
            // (centres and bounds are halves, so `<` a quarter past the half-width is exact).
            let middle = S::splat((t.x_first as f32 + t.x_last as f32) * 0.5 + 0.5);
            let reach = S::splat((t.x_last - t.x_first) as f32 * 0.5 + 0.25);
            // Vectors start on multiples of LANES: a triangle's vector then covers exactly the pixels
            // its neighbour's did, so the stored values forward to the next load instead of stalling it.
            let (x_first, x_last) = (t.x_first as usize & !(S::LANES - 1), t.x_last as usize);
            let first_centres = S::add(S::splat(x_first as f32), centres);
            // Most triangles span one vector per row: their column mask is the same on every row.
            let one_vector = x_first + S::LANES > x_last;
            let first_columns = S::lt(S::abs(S::sub(first_centres, middle)), reach);
            for y in y_first..=y_last {
                let py = y as f32 + 0.5;
                let (row0, row1, row2) = (
                    S::splat(e0[1] * py + e0[2]),
                    S::splat(e1[1] * py + e1[2]),
                    S::splat(e2[1] * py + e2[2]),
                );
                let row = (y - self.y0) * width;
                let (mut x, mut px) = (x_first, first_centres);
                while x <= x_last {
                    let w0 = S::add(S::mul(nx0, px), row0);
                    let w1 = S::add(S::mul(nx1, px), row1);
                    let w2 = S::add(S::mul(nx2, px), row2);
                    let weighted = [w0, w1, w2];
                    let inv_depth = S::add(S::add(w0, w1), w2);
                    // Lanes outside the triangle or its columns get 0, which never passes the strict
                    // test. A NaN weight makes the inverse depth NaN, which never passes it either.
                    let outside = S::min(S::min(w0, w1), w2);
                    let candidate = S::select(S::lt(outside, zero), zero, inv_depth);
                    let columns =
                        if one_vector { first_columns } else { S::lt(S::abs(S::sub(px, middle)), reach) };
                    let candidate = S::select(columns, candidate, zero);
                    let k = row + x;
                    let stored = S::load(inv_depth_plane.add(k));
                    let nearer = S::lt(stored, candidate);
                    // `max` is that select (`candidate > stored ? candidate : stored`), written as a full
                    // store: a masked one would not forward to the next triangle's load of these pixels.
                    S::store(inv_depth_plane.add(k), S::max(candidate, stored));
                    blend_store::<S>(triangle_plane.add(k), nearer, id);
                    let weights = match corners {
                        None => weighted,
                        Some(c) => [
                            mix_corners::<S>(weighted, c, 0),
                            mix_corners::<S>(weighted, c, 1),
                            mix_corners::<S>(weighted, c, 2),
                        ],
                    };
                    blend_store::<S>(weight_planes[0].add(k), nearer, weights[0]);
                    blend_store::<S>(weight_planes[1].add(k), nearer, weights[1]);
                    blend_store::<S>(weight_planes[2].add(k), nearer, weights[2]);
                    // Whole numbers plus a half, far below 2^23: the sum is exact.
                    (x, px) = (x + S::LANES, S::add(px, lane_count));
                }
            }
        }
    }
}

/// Stores `value` in the lanes of `mask`, keeping the others.
#[inline(always)]
unsafe fn blend_store<S: Simd>(ptr: *mut f32, mask: S::M, value: S::V) {
    S::store(ptr, S::select(mask, value, S::load(ptr)));
}

/// Weight of source vertex `j`: `(weighted[0] c[0][j] + weighted[1] c[1][j]) + weighted[2] c[2][j]`.
#[inline(always)]
unsafe fn mix_corners<S: Simd>(weighted: [S::V; 3], c: &ClippedCorners, j: usize) -> S::V {
    let first = S::add(S::mul(weighted[0], S::splat(c[0][j])), S::mul(weighted[1], S::splat(c[1][j])));
    S::add(first, S::mul(weighted[2], S::splat(c[2][j])))
}

/// A vertex as setup reads it: pixel position (meaningful only in front of the near plane), 1 / view
/// depth and view depth.
pub type ProjectedVertex = [f32; 4];

/// A pinhole camera as projection reads it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    /// The view matrix's first three rows: camera coordinate i of world point p is
    /// `((rows[i][0] p.x + rows[i][1] p.y) + rows[i][2] p.z) + rows[i][3]`.
    pub rows: [[f32; 4]; 3],
    /// Focal length in pixels.
    pub focal: f32,
    /// The image centre in pixels (x right, y down).
    pub centre: [f32; 2],
}

impl Projection {
    /// Camera coordinates of world point `p` (the camera looks down its -z, +y up).
    pub fn to_camera(&self, p: [f32; 3]) -> [f32; 3] {
        self.rows.map(|r| ((r[0] * p[0] + r[1] * p[1]) + r[2] * p[2]) + r[3])
    }

    /// A camera-space point as setup reads it: with view depth `d = -c.z` and `s = focal (1 / d)`,
    /// `[centre.x + s c.x, centre.y - s c.y, 1 / d, d]`.
    // Negation as `* -1`, as the fast path does it (the two differ on a NaN's sign).
    #[allow(clippy::neg_multiply)]
    pub fn camera_point(&self, c: [f32; 3]) -> ProjectedVertex {
        let depth = c[2] * -1.0;
        let inv_depth = 1.0 / depth;
        let scale = self.focal * inv_depth;
        [self.centre[0] + scale * c[0], self.centre[1] - scale * c[1], inv_depth, depth]
    }
}

/// Projects world `positions` into `out` (the same length): `out[i]` is
/// `projection.camera_point(projection.to_camera(positions[i]))`.
pub fn project(projection: &Projection, positions: &[[f32; 3]], out: &mut [ProjectedVertex]) {
    project_with(isa::active(), projection, positions, out)
}

/// [`project`] on an explicit instruction set.
pub fn project_with(isa: Isa, projection: &Projection, positions: &[[f32; 3]], out: &mut [ProjectedVertex]) {
    assert_eq!(positions.len(), out.len(), "one projected vertex per position");
    dispatch(isa, Project { projection, positions, out })
}

/// The plain twin of [`project`]: one vertex at a time.
pub fn project_reference(projection: &Projection, positions: &[[f32; 3]], out: &mut [ProjectedVertex]) {
    assert_eq!(positions.len(), out.len(), "one projected vertex per position");
    for (v, &p) in out.iter_mut().zip(positions) {
        *v = projection.camera_point(projection.to_camera(p));
    }
}

#[inline(always)]
unsafe fn splat4<S: Simd>(v: [f32; 4]) -> [S::V; 4] {
    [S::splat(v[0]), S::splat(v[1]), S::splat(v[2]), S::splat(v[3])]
}

struct Project<'a> {
    projection: &'a Projection,
    positions: &'a [[f32; 3]],
    out: &'a mut [ProjectedVertex],
}

impl SimdOp for Project<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let Projection { rows, focal, centre } = *self.projection;
        let rows = [splat4::<S>(rows[0]), splat4::<S>(rows[1]), splat4::<S>(rows[2])];
        let (focal, centre_x, centre_y) = (S::splat(focal), S::splat(centre[0]), S::splat(centre[1]));
        let (one, minus_one) = (S::splat(1.0), S::splat(-1.0));
        let out = self.out.as_mut_ptr().cast::<f32>();
        for (block, points) in self.positions.chunks(S::LANES).enumerate() {
            let p = S::load3_n(points.as_ptr().cast(), points.len());
            let mut c = [one; 3];
            for (c, r) in c.iter_mut().zip(&rows) {
                let xy = S::add(S::mul(r[0], p[0]), S::mul(r[1], p[1]));
                *c = S::add(S::add(xy, S::mul(r[2], p[2])), r[3]);
            }
            let depth = S::mul(c[2], minus_one);
            let inv_depth = S::div(one, depth);
            let scale = S::mul(focal, inv_depth);
            let x = S::add(centre_x, S::mul(scale, c[0]));
            let y = S::sub(centre_y, S::mul(scale, c[1]));
            S::store4_n(out.add(4 * block * S::LANES), points.len(), [x, y, inv_depth, depth]);
        }
    }
}

/// Source triangles for setup: vertex indices into `vertices`, their source indices from `first_id` on.
#[derive(Clone, Copy, Debug)]
pub struct SetupBatch<'a> {
    pub vertices: &'a [ProjectedVertex],
    pub triangles: &'a [[u32; 3]],
    pub first_id: u32,
}

/// The image setup targets: its size in pixels and the camera's near-plane distance (finite).
#[derive(Clone, Copy, Debug)]
pub struct Viewport {
    pub width: u16,
    pub height: u16,
    pub near: f32,
}

/// Sets up `batch` for `viewport`: appends to `triangles` the screen triangle of each source triangle
/// wholly in front of the near plane that covers a pixel centre, in order, and calls
/// `crossing(k, triangles)` at its place in that order for each triangle `k` that crosses the near
/// plane (the caller clips it and appends the pieces). The rest (off-screen, degenerate, with a
/// non-finite corner, or wholly behind the near plane) are dropped.
pub fn setup_triangles(
    batch: SetupBatch,
    viewport: Viewport,
    triangles: &mut Vec<ScreenTriangle>,
    crossing: impl FnMut(usize, &mut Vec<ScreenTriangle>),
) {
    setup_triangles_with(isa::active(), batch, viewport, triangles, crossing)
}

/// [`setup_triangles`] on an explicit instruction set.
pub fn setup_triangles_with(
    isa: Isa,
    batch: SetupBatch,
    viewport: Viewport,
    triangles: &mut Vec<ScreenTriangle>,
    crossing: impl FnMut(usize, &mut Vec<ScreenTriangle>),
) {
    let (SetupBatch { vertices, triangles: sources, first_id }, Viewport { width, height, near }) =
        (batch, viewport);
    assert!(width >= 1 && height >= 1, "image is {width}x{height}");
    assert!(near.is_finite(), "near plane at {near}");
    // Indexing below is checked; this keeps the unchecked gathers of the fast path in bounds.
    assert!(indices_below(sources, vertices.len()), "vertex index out of range");
    // The vector gathers' offsets (vertex index times 4) are 32-bit.
    assert!(vertices.len() <= i32::MAX as usize / 4, "{} vertices are too many", vertices.len());
    let setup = SetupTriangles { vertices, sources, first_id, width, height, near, out: triangles, crossing };
    dispatch(isa, setup)
}

/// The plain twin of [`setup_triangles`]: one triangle at a time.
pub fn setup_triangles_reference(
    batch: SetupBatch,
    viewport: Viewport,
    triangles: &mut Vec<ScreenTriangle>,
    mut crossing: impl FnMut(usize, &mut Vec<ScreenTriangle>),
) {
    let (SetupBatch { vertices, triangles: sources, first_id }, Viewport { width, height, near }) =
        (batch, viewport);
    for (k, tri) in sources.iter().enumerate() {
        let v = tri.map(|i| vertices[i as usize]);
        let in_front = v.map(|v| v[3] >= near);
        if in_front == [true; 3] {
            triangles.extend(screen_triangle(v, first_id + k as u32, (width, height)));
        } else if in_front.contains(&true) {
            crossing(k, triangles);
        }
    }
}

/// Whether every vertex index of `triangles` is below `vertices` (meshes are checked once per view,
/// so this must be cheap: a branch-free maximum, compiled for the CPU's vector ISA).
pub fn indices_below(triangles: &[[u32; 3]], vertices: usize) -> bool {
    triangles.is_empty()
        || (dispatch(isa::active(), LargestIndex(triangles.as_flattened())) as usize) < vertices
}

struct LargestIndex<'a>(&'a [u32]);

impl SimdOp for LargestIndex<'_> {
    type Output = u32;

    // Plain code: inside the ISA's target-feature wrapper it vectorises to that ISA's integer maximum.
    #[inline(always)]
    unsafe fn run<S: Simd>(self) -> u32 {
        self.0.iter().fold(0, |largest, &v| largest.max(v))
    }
}

/// Edge functions and pixel bounds of a projected triangle wholly in front of the near plane (a whole
/// one, or a piece of a clipped one); `None` when it covers no pixel centre.
pub fn screen_triangle(
    v: [ProjectedVertex; 3],
    triangle: u32,
    (width, height): (u16, u16),
) -> Option<ScreenTriangle> {
    let xy = v.map(|v| [v[0], v[1]]);
    if !xy.iter().flatten().all(|c| c.is_finite()) {
        return None;
    }
    let min = |a: f32, b: f32| if a < b { a } else { b };
    let max = |a: f32, b: f32| if a > b { a } else { b };
    let lo = [0, 1].map(|i| min(min(xy[0][i], xy[1][i]), xy[2][i]));
    let hi = [0, 1].map(|i| max(max(xy[0][i], xy[1][i]), xy[2][i]));
    let (w, h) = (width as f32, height as f32);
    if hi[0] < 0.5 || hi[1] < 0.5 || lo[0] > w - 0.5 || lo[1] > h - 0.5 {
        return None;
    }
    // First pixel whose centre is at or after lo (ceil(lo - 0.5), at least 0), last at or before hi.
    let first = |v: f32| if v - 0.5 <= 0.0 { 0.0 } else { (v - 0.5).ceil() };
    let last = |v: f32, side: f32| min((v - 0.5).floor(), side - 1.0);
    let (x_first, x_last) = (first(lo[0]), last(hi[0], w));
    let (y_first, y_last) = (first(lo[1]), last(hi[1], h));
    if x_first > x_last || y_first > y_last {
        return None;
    }
    let [a, b, c] = xy;
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    if area == 0.0 || !area.is_finite() {
        return None;
    }
    let inv_area = 1.0 / area;
    // w_i(p) = ((p - q) x (r - q)) / area for the edge q -> r opposite corner i, times corner i's
    // inverse depth `d`.
    let edge = |q: [f32; 2], r: [f32; 2], d: f32| {
        let (dx, dy) = ((r[0] - q[0]) * inv_area, (r[1] - q[1]) * inv_area);
        [-dy, dx, dy * q[0] - dx * q[1]].map(|e| e * d)
    };
    // Bounds are inside the image, whose sides fit in u16.
    Some(ScreenTriangle {
        edges: [edge(b, c, v[0][2]), edge(c, a, v[1][2]), edge(a, b, v[2][2])],
        triangle,
        clipped: NOT_CLIPPED,
        x_first: x_first as u16,
        x_last: x_last as u16,
        y_first: y_first as u16,
        y_last: y_last as u16,
    })
}

struct SetupTriangles<'a, F> {
    vertices: &'a [ProjectedVertex],
    sources: &'a [[u32; 3]],
    first_id: u32,
    width: u16,
    height: u16,
    near: f32,
    out: &'a mut Vec<ScreenTriangle>,
    crossing: F,
}

/// Per-lane results of one vector of triangles, read back lane by lane.
struct Lanes {
    /// `edges[i][j]`: lane values of `ScreenTriangle::edges[i][j]`.
    edges: [[[f32; 16]; 3]; 3],
    /// Pixel bounds x_first, x_last, y_first, y_last.
    bounds: [[f32; 16]; 4],
    /// 0 hidden, 1 visible, 2 crossing.
    status: [f32; 16],
}

impl<F: FnMut(usize, &mut Vec<ScreenTriangle>)> SimdOp for SetupTriangles<'_, F> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(mut self) {
        let (w, h) = (self.width as f32, self.height as f32);
        let (zero, half, one, two) = (S::splat(0.0), S::splat(0.5), S::splat(1.0), S::splat(2.0));
        let mut lanes = Lanes { edges: [[[0.0; 16]; 3]; 3], bounds: [[0.0; 16]; 4], status: [0.0; 16] };
        let vertices = self.vertices.as_ptr().cast::<f32>();
        for (block, tris) in self.sources.chunks(S::LANES).enumerate() {
            // Gather the corners into lanes (spare lanes repeat the block's first triangle and are
            // ignored). Vertex indices travel through float lanes as bit patterns.
            let [a_vertex, b_vertex, c_vertex] = S::load3_n(tris.as_ptr().cast(), tris.len());
            let a = S::gather4(vertices, a_vertex);
            let b = S::gather4(vertices, b_vertex);
            let c = S::gather4(vertices, c_vertex);
            let front_count = S::add(
                S::add(in_front::<S>(a[3], self.near), in_front::<S>(b[3], self.near)),
                in_front::<S>(c[3], self.near),
            );
            // The whole-triangle tests of `screen_triangle` as selects: 1 in the lanes they hide.
            let mut hidden = zero;
            for v in [a[0], a[1], b[0], b[1], c[0], c[1]] {
                hidden = S::select(is_finite::<S>(v), hidden, one);
            }
            let lo = [S::min(S::min(a[0], b[0]), c[0]), S::min(S::min(a[1], b[1]), c[1])];
            let hi = [S::max(S::max(a[0], b[0]), c[0]), S::max(S::max(a[1], b[1]), c[1])];
            hidden = S::select(S::lt(hi[0], half), one, hidden);
            hidden = S::select(S::lt(hi[1], half), one, hidden);
            hidden = S::select(S::lt(S::splat(w - 0.5), lo[0]), one, hidden);
            hidden = S::select(S::lt(S::splat(h - 0.5), lo[1]), one, hidden);
            let bounds = [
                first_pixel::<S>(lo[0]),
                last_pixel::<S>(hi[0], w),
                first_pixel::<S>(lo[1]),
                last_pixel::<S>(hi[1], h),
            ];
            hidden = S::select(S::lt(bounds[1], bounds[0]), one, hidden);
            hidden = S::select(S::lt(bounds[3], bounds[2]), one, hidden);
            let area = S::sub(
                S::mul(S::sub(b[0], a[0]), S::sub(c[1], a[1])),
                S::mul(S::sub(b[1], a[1]), S::sub(c[0], a[0])),
            );
            hidden = S::select(S::lt(zero, S::abs(area)), hidden, one);
            hidden = S::select(is_finite::<S>(area), hidden, one);
            let inv_area = S::div(one, area);
            store_fields::<S, 3>(&mut lanes.edges[0], edge::<S>(&b, &c, inv_area, a[2]));
            store_fields::<S, 3>(&mut lanes.edges[1], edge::<S>(&c, &a, inv_area, b[2]));
            store_fields::<S, 3>(&mut lanes.edges[2], edge::<S>(&a, &b, inv_area, c[2]));
            // Visible when all three corners are in front and nothing hid it; crossing with 1 or 2.
            let partly = S::select(S::lt(front_count, half), zero, two);
            let status = S::select(S::lt(S::splat(2.5), front_count), S::sub(one, hidden), partly);
            // Every lane's bounds are converted below: those of lanes not drawn (perhaps not finite)
            // become 0.
            let visible = S::eq_bits(status, one);
            let drawn_bounds = [
                S::select(visible, bounds[0], zero),
                S::select(visible, bounds[1], zero),
                S::select(visible, bounds[2], zero),
                S::select(visible, bounds[3], zero),
            ];
            store_fields::<S, 4>(&mut lanes.bounds, drawn_bounds);
            S::store(lanes.status.as_mut_ptr(), status);
            // Every lane's triangle is written past the end and kept only when visible: how many are
            // hidden follows the mesh, not a pattern a branch predictor could learn.
            self.out.reserve(S::LANES);
            let mut len = self.out.len();
            for lane in 0..tris.len() {
                let k = block * S::LANES + lane;
                // Statuses and bounds are small whole numbers, so the unchecked conversions are exact.
                let status = lanes.status[lane].to_int_unchecked::<u8>();
                self.out.as_mut_ptr().add(len).write(ScreenTriangle {
                    edges: [
                        lane_of(&lanes.edges[0], lane),
                        lane_of(&lanes.edges[1], lane),
                        lane_of(&lanes.edges[2], lane),
                    ],
                    triangle: self.first_id + k as u32,
                    clipped: NOT_CLIPPED,
                    x_first: lanes.bounds[0][lane].to_int_unchecked(),
                    x_last: lanes.bounds[1][lane].to_int_unchecked(),
                    y_first: lanes.bounds[2][lane].to_int_unchecked(),
                    y_last: lanes.bounds[3][lane].to_int_unchecked(),
                });
                len += (status == 1) as usize;
                if status == 2 {
                    self.out.set_len(len);
                    (self.crossing)(k, self.out);
                    self.out.reserve(S::LANES);
                    len = self.out.len();
                }
            }
            self.out.set_len(len);
        }
    }
}

/// One lane of each field (a plain loop: `array::map` here was left as a call).
#[inline(always)]
fn lane_of<const N: usize>(fields: &[[f32; 16]; N], lane: usize) -> [f32; N] {
    let mut out = [0.0; N];
    for (value, field) in out.iter_mut().zip(fields) {
        *value = field[lane];
    }
    out
}

#[inline(always)]
unsafe fn store_fields<S: Simd, const N: usize>(fields: &mut [[f32; 16]; N], values: [S::V; N]) {
    for (field, v) in fields.iter_mut().zip(values) {
        S::store(field.as_mut_ptr(), v);
    }
}

/// 1 where `depth >= near`, else 0 (also for a NaN depth, which is not above -inf).
#[inline(always)]
unsafe fn in_front<S: Simd>(depth: S::V, near: f32) -> S::V {
    let (zero, one) = (S::splat(0.0), S::splat(1.0));
    let front = S::select(S::lt(depth, S::splat(near)), zero, one);
    S::select(S::lt(S::splat(f32::NEG_INFINITY), depth), front, zero)
}

#[inline(always)]
unsafe fn is_finite<S: Simd>(v: S::V) -> S::M {
    S::lt(S::abs(v), S::splat(f32::INFINITY))
}

/// ceil(v - 0.5), or 0 where that is not positive (`screen_triangle`'s first pixel).
#[inline(always)]
unsafe fn first_pixel<S: Simd>(v: S::V) -> S::V {
    let zero = S::splat(0.0);
    let s = S::sub(v, S::splat(0.5));
    // ceil(s) = -floor(-s).
    let ceil = S::sub(zero, S::floor(S::sub(zero, s)));
    S::select(S::lt(zero, s), ceil, zero)
}

/// min(floor(v - 0.5), side - 1) (`screen_triangle`'s last pixel).
#[inline(always)]
unsafe fn last_pixel<S: Simd>(v: S::V, side: f32) -> S::V {
    S::min(S::floor(S::sub(v, S::splat(0.5))), S::splat(side - 1.0))
}

/// `screen_triangle`'s edge function for the edge q -> r times the inverse depth `d`:
/// `[-dy, dx, dy q.x - dx q.y] * d` with `(dx, dy) = (r - q) / area`.
#[inline(always)]
unsafe fn edge<S: Simd>(q: &[S::V; 4], r: &[S::V; 4], inv_area: S::V, d: S::V) -> [S::V; 3] {
    let dx = S::mul(S::sub(r[0], q[0]), inv_area);
    let dy = S::mul(S::sub(r[1], q[1]), inv_area);
    // Negation as `* -1`, which flips the sign of a zero as `-` does.
    let e = [S::mul(dy, S::splat(-1.0)), dx, S::sub(S::mul(dy, q[0]), S::mul(dx, q[1]))];
    [S::mul(e[0], d), S::mul(e[1], d), S::mul(e[2], d)]
}
