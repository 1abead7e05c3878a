//! Deferred resolve of a rasterised band ([`resolve`]): from a [`BandBuffer`], each pixel's view depth,
//! perspective-correct barycentrics, coverage mask, triangle, colour and world normal, written into
//! whichever of those images the caller asks for, a vector of pixels at a time, with a plain
//! one-pixel-at-a-time twin; and the per-triangle face normals it shades with ([`face_normals`], a
//! vector of triangles at a time).
//!
//! A pixel's depth is `1 / inv_depth` (+inf on the background, whose inverse depth is 0); a visible
//! pixel's barycentrics are its stored weights times that depth, and they blend its triangle's corners
//! ([`ShadeMesh`]). The normal is the blended vertex normal normalised, or the face normal
//! (`(p1 - p0) x (p2 - p0)` normalised, 0 when degenerate) when there are no vertex normals or the blend
//! is zero or not finite. The colour is the base colour (blended vertex colours or a constant), when
//! shaded times `ambient + (1 - ambient) |normal . light|` with `light` the normalised light direction
//! (towards the eye when none is given, from the pixel's position alone: [`EyeDirections`]), then
//! clamped to [0, 1] with `max`/`min`, which turn a NaN into 0. Background pixels get the background
//! colour, a zero normal and zero barycentrics. Face normals are computed once per mesh rather than per
//! pixel, and the headlight needs no surface position, so a mesh without vertex attributes is shaded
//! from its face normals alone.
//!
//! The fast paths gather each lane's triangle (and, with vertex attributes, its corners) straight from
//! the mesh (vector gathers), repeat the twin's arithmetic operation for operation (multiplies and
//! adds, no FMA; IEEE division and square root), so every path gives the same bits, and store the
//! point images interleaved.

use crate::isa::{self, Isa};
use crate::raster::{self, BandBuffer, LANE_CENTRES, NO_TRIANGLE, SLACK};
use crate::simd::{dispatch, Simd, SimdOp};

/// The mesh a band was drawn from, as shading reads it; indices checked once, on construction.
#[derive(Clone, Copy, Debug)]
pub struct ShadeMesh<'a> {
    triangles: &'a [[u32; 3]],
    /// One per triangle ([`face_normals`]).
    face_normals: &'a [[f32; 3]],
    normals: Option<&'a [[f32; 3]]>,
    colors: Option<&'a [[f32; 3]]>,
}

impl<'a> ShadeMesh<'a> {
    /// Vertex normals and base colours, when both are given, have one entry per vertex each.
    ///
    /// # Panics
    /// When the face normals are not one per triangle, the vertex attributes differ in length, a
    /// triangle indexes past them, or the mesh is too large for the vector gathers' 32-bit offsets.
    pub fn new(
        triangles: &'a [[u32; 3]],
        face_normals: &'a [[f32; 3]],
        normals: Option<&'a [[f32; 3]]>,
        colors: Option<&'a [[f32; 3]]>,
    ) -> Self {
        let limit = i32::MAX as usize / 3;
        assert!(triangles.len() <= limit, "mesh too large to shade");
        assert_eq!(face_normals.len(), triangles.len(), "face normals do not match the triangles");
        // Corners are gathered only for vertex attributes, so only then are the indices checked.
        if let Some(vertices) = normals.or(colors).map(<[_]>::len) {
            assert!(vertices <= limit, "mesh too large to shade");
            for (name, attribute) in [("normals", normals), ("colors", colors)] {
                assert_eq!(attribute.map_or(vertices, <[_]>::len), vertices, "{name} do not match");
            }
            assert!(raster::indices_below(triangles, vertices), "vertex index out of range");
        }
        ShadeMesh { triangles, face_normals, normals, colors }
    }

    /// Triangle `t`'s corner values of `attribute`.
    fn corners(attribute: &[[f32; 3]], triangle: [u32; 3]) -> [[f32; 3]; 3] {
        triangle.map(|v| attribute[v as usize])
    }
}

/// Writes each triangle's unit face normal, `(p1 - p0) x (p2 - p0)` normalised, or 0 where that is
/// zero or not finite.
///
/// # Panics
/// When `out` is not one per triangle, a triangle indexes past `positions`, or there are too many
/// positions for the vector gathers' 32-bit offsets.
pub fn face_normals(positions: &[[f32; 3]], triangles: &[[u32; 3]], out: &mut [[f32; 3]]) {
    face_normals_with(isa::active(), positions, triangles, out)
}

/// [`face_normals`] on an explicit instruction set.
pub fn face_normals_with(isa: Isa, positions: &[[f32; 3]], triangles: &[[u32; 3]], out: &mut [[f32; 3]]) {
    assert_eq!(out.len(), triangles.len(), "one face normal per triangle");
    assert!(positions.len() <= i32::MAX as usize / 3, "{} positions are too many", positions.len());
    assert!(raster::indices_below(triangles, positions.len()), "vertex index out of range");
    dispatch(isa, FaceNormals { positions, triangles, out })
}

/// The plain twin of [`face_normals`]: one triangle at a time.
pub fn face_normals_reference(positions: &[[f32; 3]], triangles: &[[u32; 3]], out: &mut [[f32; 3]]) {
    assert_eq!(out.len(), triangles.len(), "one face normal per triangle");
    for (normal, &triangle) in out.iter_mut().zip(triangles) {
        let [p0, p1, p2] = ShadeMesh::corners(positions, triangle);
        let (e1, e2) = (sub(p1, p0), sub(p2, p0));
        let cross =
            [e1[1] * e2[2] - e2[1] * e1[2], e1[2] * e2[0] - e2[2] * e1[0], e1[0] * e2[1] - e2[0] * e1[1]];
        *normal = normalize_or(cross, [0.0; 3]);
    }
}

struct FaceNormals<'a> {
    positions: &'a [[f32; 3]],
    triangles: &'a [[u32; 3]],
    out: &'a mut [[f32; 3]],
}

impl SimdOp for FaceNormals<'_> {
    type Output = ();

    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let zero = S::splat(0.0);
        let out = self.out.as_mut_ptr().cast::<f32>();
        for (block, tris) in self.triangles.chunks(S::LANES).enumerate() {
            // Spare lanes repeat the block's first triangle and are not stored.
            let vertex = S::load3_n(tris.as_ptr().cast(), tris.len());
            let [p0, p1, p2] = gather_corners::<S>(self.positions, vertex);
            let (e1, e2) = (sub3::<S>(p1, p0), sub3::<S>(p2, p0));
            let cross = [
                S::sub(S::mul(e1[1], e2[2]), S::mul(e2[1], e1[2])),
                S::sub(S::mul(e1[2], e2[0]), S::mul(e2[2], e1[0])),
                S::sub(S::mul(e1[0], e2[1]), S::mul(e2[0], e1[1])),
            ];
            let normal = normalize_lanes_or::<S>(cross, [zero; 3]);
            S::store3_n(out.add(3 * block * S::LANES), tris.len(), normal);
        }
    }
}

/// Directions from the surface seen through a pixel back to the eye, up to a positive factor: at pixel
/// centre (x, y) (image coordinates, row 0 at the top), `(at_origin + y per_row) + x per_column`,
/// component by component. Through a pinhole that direction depends on the pixel alone, affinely, not
/// on the depth of what it sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EyeDirections {
    pub at_origin: [f32; 3],
    pub per_column: [f32; 3],
    pub per_row: [f32; 3],
}

impl EyeDirections {
    /// The part shared by a row of pixel centres at height `y`: `at_origin + y per_row`.
    fn row(&self, y: f32) -> [f32; 3] {
        [0, 1, 2].map(|a| self.at_origin[a] + y * self.per_row[a])
    }
}

/// How pixels are shaded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lighting {
    /// Where the eye is seen from each pixel (the headlight's direction).
    pub eye_directions: EyeDirections,
    /// Direction towards the light; `None` lights from the eye.
    pub light_direction: Option<[f32; 3]>,
    /// Fraction of the base colour shown on surfaces facing away from the light.
    pub ambient: f32,
    /// When false the colour is the unlit base colour.
    pub shaded: bool,
    /// Base colour when there are no vertex colours.
    pub base_color: [f32; 3],
    pub background: [f32; 3],
}

/// A band's pixels of the images to fill, in the band buffer's pixel order; each is either empty (not
/// wanted) or at least as long as the pixels resolved.
#[derive(Debug, Default)]
pub struct BandImages<'a> {
    pub color: &'a mut [[f32; 3]],
    pub normal: &'a mut [[f32; 3]],
    pub depth: &'a mut [f32],
    pub barycentric: &'a mut [[f32; 3]],
    /// Whether the pixel shows the mesh.
    pub mask: &'a mut [bool],
    /// The visible triangle, [`NO_TRIANGLE`] on background.
    pub triangle: &'a mut [u32],
}

/// Resolves the first `pixels` pixels of `buffer`, a band whose first row is image row `first_row`,
/// drawn from `mesh`, into `images`.
///
/// # Panics
/// When a wanted image is shorter than `pixels`, or a pixel's triangle is not one of `mesh`'s.
pub fn resolve(
    buffer: &BandBuffer,
    first_row: usize,
    pixels: usize,
    mesh: &ShadeMesh,
    lighting: &Lighting,
    images: BandImages,
) {
    resolve_with(isa::active(), buffer, first_row, pixels, mesh, lighting, images)
}

/// [`resolve`] on an explicit instruction set.
pub fn resolve_with(
    isa: Isa,
    buffer: &BandBuffer,
    first_row: usize,
    pixels: usize,
    mesh: &ShadeMesh,
    lighting: &Lighting,
    images: BandImages,
) {
    check(buffer, pixels, &images);
    dispatch(isa, Resolve { buffer, first_row, pixels, mesh, lighting, images })
}

/// The plain twin of [`resolve`]: one pixel at a time.
pub fn resolve_reference(
    buffer: &BandBuffer,
    first_row: usize,
    pixels: usize,
    mesh: &ShadeMesh,
    lighting: &Lighting,
    images: BandImages,
) {
    check(buffer, pixels, &images);
    let shading = !(images.color.is_empty() && images.normal.is_empty());
    let width = buffer.width();
    for k in 0..pixels {
        let t = buffer.triangle[k];
        let r = 1.0 / buffer.inv_depth[k];
        if let Some(depth) = images.depth.get_mut(k) {
            *depth = r;
        }
        if let Some(mask) = images.mask.get_mut(k) {
            *mask = t != NO_TRIANGLE;
        }
        if let Some(triangle) = images.triangle.get_mut(k) {
            *triangle = t;
        }
        let (bary, color, normal) = if t == NO_TRIANGLE {
            ([0.0; 3], lighting.background, [0.0; 3])
        } else {
            assert!((t as usize) < mesh.triangles.len(), "pixel of a triangle not in the mesh");
            let bary = [buffer.weights[0][k] * r, buffer.weights[1][k] * r, buffer.weights[2][k] * r];
            let (color, normal) = if shading {
                let (x, y) = ((k % width) as f32 + 0.5, (first_row + k / width) as f32 + 0.5);
                let row = lighting.eye_directions.row(y);
                let per_column = lighting.eye_directions.per_column;
                let towards_eye = [0, 1, 2].map(|a| row[a] + x * per_column[a]);
                shade_pixel(mesh, t as usize, bary, towards_eye, lighting)
            } else {
                ([0.0; 3], [0.0; 3])
            };
            (bary, color, normal)
        };
        for (image, value) in
            [(&mut *images.barycentric, bary), (&mut *images.color, color), (&mut *images.normal, normal)]
        {
            if let Some(pixel) = image.get_mut(k) {
                *pixel = value;
            }
        }
    }
}

/// The twin's colour and normal of a visible pixel of triangle `t`, whose eye is towards `towards_eye`.
fn shade_pixel(
    mesh: &ShadeMesh,
    t: usize,
    bary: [f32; 3],
    towards_eye: [f32; 3],
    lighting: &Lighting,
) -> ([f32; 3], [f32; 3]) {
    let blend = |attribute: &[[f32; 3]]| {
        let v = ShadeMesh::corners(attribute, mesh.triangles[t]);
        [0, 1, 2].map(|a| (bary[0] * v[0][a] + bary[1] * v[1][a]) + bary[2] * v[2][a])
    };
    let face_normal = mesh.face_normals[t];
    let normal = mesh.normals.map_or(face_normal, |normals| normalize_or(blend(normals), face_normal));
    let base = mesh.colors.map_or(lighting.base_color, blend);
    let color = if lighting.shaded {
        let light = normalize_or(lighting.light_direction.unwrap_or(towards_eye), [0.0; 3]);
        let dot = (normal[0] * light[0] + normal[1] * light[1]) + normal[2] * light[2];
        let factor = lighting.ambient + (1.0 - lighting.ambient) * dot.abs();
        base.map(|b| b * factor)
    } else {
        base
    };
    let clamp = |v: f32| {
        let v = if v > 0.0 { v } else { 0.0 };
        if v < 1.0 {
            v
        } else {
            1.0
        }
    };
    (color.map(clamp), normal)
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `v / |v|`, or `fallback` when `1 / |v|` is not finite and positive (zero or non-finite `v`).
fn normalize_or(v: [f32; 3], fallback: [f32; 3]) -> [f32; 3] {
    let rcp = 1.0 / ((v[0] * v[0] + v[1] * v[1]) + v[2] * v[2]).sqrt();
    if rcp.is_finite() && rcp > 0.0 {
        v.map(|x| x * rcp)
    } else {
        fallback
    }
}

/// The fast path's full-vector loads rely on the band's slack.
fn check(buffer: &BandBuffer, pixels: usize, images: &BandImages) {
    let planes = [&buffer.inv_depth, &buffer.weights[0], &buffer.weights[1], &buffer.weights[2]];
    let shortest = planes.iter().map(|p| p.len()).min().unwrap_or(0).min(buffer.triangle.len());
    assert!(pixels + SLACK <= shortest, "{pixels} pixels in a band of {shortest}");
    let lengths = [
        images.color.len(),
        images.normal.len(),
        images.depth.len(),
        images.barycentric.len(),
        images.mask.len(),
        images.triangle.len(),
    ];
    assert!(lengths.iter().all(|&len| len == 0 || len >= pixels), "image shorter than {pixels} pixels");
}

struct Resolve<'a> {
    buffer: &'a BandBuffer,
    first_row: usize,
    pixels: usize,
    mesh: &'a ShadeMesh<'a>,
    lighting: &'a Lighting,
    images: BandImages<'a>,
}

impl SimdOp for Resolve<'_> {
    type Output = ();

    // No closures over vector values: a closure does not inherit the ISA's target features.
    #[inline(always)]
    unsafe fn run<S: Simd>(self) {
        let (lighting, mesh, buffer) = (*self.lighting, self.mesh, self.buffer);
        let images = self.images;
        let shading = !(images.color.is_empty() && images.normal.is_empty());
        let (zero, one) = (S::splat(0.0), S::splat(1.0));
        let background_id = S::splat(f32::from_bits(NO_TRIANGLE));
        let background = splat3::<S>(lighting.background);
        let base_color = splat3::<S>(lighting.base_color);
        let (ambient, diffuse) = (S::splat(lighting.ambient), S::splat(1.0 - lighting.ambient));
        let per_column = splat3::<S>(lighting.eye_directions.per_column);
        let centres = S::load(LANE_CENTRES.as_ptr());
        let triangle_count = mesh.triangles.len() as u32;
        // Triangle ids travel through float lanes as bit patterns (only compared and gathered with).
        let triangle_plane = buffer.triangle.as_ptr().cast::<f32>();
        let [w0, w1, w2] = &buffer.weights;
        let width = buffer.width();
        // Row by row, so each vector's pixel centres are known; a row's last vector may be partial.
        let (mut row_start, mut y) = (0, self.first_row);
        while row_start < self.pixels {
            let row_pixels = width.min(self.pixels - row_start);
            let row_eye = splat3::<S>(lighting.eye_directions.row(y as f32 + 0.5));
            let mut x = 0;
            while x < row_pixels {
                let k = row_start + x;
                let count = S::LANES.min(row_pixels - x);
                // Branch-free over a whole vector of lanes (the plane has slack past the band), so it
                // compiles to vector compares; lanes past `count` are ignored.
                let (mut any_visible, mut in_mesh) = (false, true);
                for (lane, &t) in buffer.triangle[k..k + S::LANES].iter().enumerate() {
                    let visible = (lane < count) & (t != NO_TRIANGLE);
                    any_visible |= visible;
                    in_mesh &= !visible | (t < triangle_count);
                }
                assert!(in_mesh, "pixel of a triangle not in the mesh");
                // The planes hold a vector of slack past the band, so full loads stay in bounds.
                let r = S::div(one, S::load(buffer.inv_depth.as_ptr().add(k)));
                if !images.depth.is_empty() {
                    S::store_n(images.depth.as_mut_ptr().add(k), count, r);
                }
                let color_out = images.color.as_mut_ptr().cast::<f32>().wrapping_add(3 * k);
                let normal_out = images.normal.as_mut_ptr().cast::<f32>().wrapping_add(3 * k);
                let bary_out = images.barycentric.as_mut_ptr().cast::<f32>().wrapping_add(3 * k);
                let mask_out = images.mask.as_mut_ptr().wrapping_add(k);
                let triangle_out = images.triangle.as_mut_ptr().cast::<f32>().wrapping_add(k);
                x += S::LANES;
                // Most vectors of a view are wholly background.
                if !any_visible {
                    store3_if::<S>(!images.color.is_empty(), color_out, count, background);
                    store3_if::<S>(!images.normal.is_empty(), normal_out, count, [zero; 3]);
                    store3_if::<S>(!images.barycentric.is_empty(), bary_out, count, [zero; 3]);
                    if !images.mask.is_empty() {
                        S::store_bools(mask_out, count, S::lt(zero, zero));
                    }
                    if !images.triangle.is_empty() {
                        S::store_n(triangle_out, count, background_id);
                    }
                    continue;
                }
                let ids = S::load_n(triangle_plane.add(k), count, f32::from_bits(NO_TRIANGLE));
                let background_lanes = S::eq_bits(ids, background_id);
                if !images.mask.is_empty() {
                    S::store_bools(mask_out, count, S::eq_bits(S::select(background_lanes, zero, one), one));
                }
                if !images.triangle.is_empty() {
                    S::store_n(triangle_out, count, ids);
                }
                let bary = [
                    S::mul(S::load(w0.as_ptr().add(k)), r),
                    S::mul(S::load(w1.as_ptr().add(k)), r),
                    S::mul(S::load(w2.as_ptr().add(k)), r),
                ];
                if !images.barycentric.is_empty() {
                    let shown_bary = [
                        S::select(background_lanes, zero, bary[0]),
                        S::select(background_lanes, zero, bary[1]),
                        S::select(background_lanes, zero, bary[2]),
                    ];
                    S::store3_n(bary_out, count, shown_bary);
                }
                if !shading {
                    continue;
                }
                // Background lanes shade triangle 0 (the mesh has one: a lane is visible) and are
                // replaced.
                let ids = S::select(background_lanes, zero, ids);
                let face_normal = gather_rows::<S, f32>(mesh.face_normals, ids);
                // Corners are gathered only for vertex attributes.
                let vertex = if mesh.normals.is_some() || mesh.colors.is_some() {
                    gather_rows::<S, u32>(mesh.triangles, ids)
                } else {
                    [zero; 3]
                };
                let normal = match mesh.normals {
                    Some(normals) => normalize_lanes_or::<S>(
                        blend::<S>(gather_corners::<S>(normals, vertex), bary),
                        face_normal,
                    ),
                    None => face_normal,
                };
                let base = match mesh.colors {
                    Some(colors) => blend::<S>(gather_corners::<S>(colors, vertex), bary),
                    None => base_color,
                };
                let mut color = base;
                if lighting.shaded {
                    let towards = match lighting.light_direction {
                        Some(d) => splat3::<S>(d),
                        None => {
                            let px = S::add(S::splat((k - row_start) as f32), centres);
                            [
                                S::add(row_eye[0], S::mul(px, per_column[0])),
                                S::add(row_eye[1], S::mul(px, per_column[1])),
                                S::add(row_eye[2], S::mul(px, per_column[2])),
                            ]
                        }
                    };
                    let light = normalize_lanes_or::<S>(towards, [zero; 3]);
                    let dot = S::add(
                        S::add(S::mul(normal[0], light[0]), S::mul(normal[1], light[1])),
                        S::mul(normal[2], light[2]),
                    );
                    let factor = S::add(ambient, S::mul(diffuse, S::abs(dot)));
                    color = [S::mul(base[0], factor), S::mul(base[1], factor), S::mul(base[2], factor)];
                }
                let mut shown_color = [zero; 3];
                let mut shown_normal = [zero; 3];
                for axis in 0..3 {
                    let clamped = S::min(S::max(color[axis], zero), one);
                    shown_color[axis] = S::select(background_lanes, background[axis], clamped);
                    shown_normal[axis] = S::select(background_lanes, zero, normal[axis]);
                }
                store3_if::<S>(!images.color.is_empty(), color_out, count, shown_color);
                store3_if::<S>(!images.normal.is_empty(), normal_out, count, shown_normal);
            }
            (row_start, y) = (row_start + width, y + 1);
        }
    }
}

/// `store3_n` into an image that is wanted.
#[inline(always)]
unsafe fn store3_if<S: Simd>(wanted: bool, ptr: *mut f32, count: usize, v: [S::V; 3]) {
    if wanted {
        S::store3_n(ptr, count, v);
    }
}

/// The rows of `rows` that `indices` picks (indices as bit patterns), in lanes; rows of `u32` (vertex
/// indices) come back as bit patterns in float lanes.
#[inline(always)]
unsafe fn gather_rows<S: Simd, T>(rows: &[[T; 3]], indices: S::V) -> [S::V; 3] {
    const { assert!(size_of::<T>() == size_of::<f32>()) };
    S::gather3(rows.as_ptr().cast(), indices)
}

/// Each corner's `attribute` value in lanes: `vertex[c]` holds the lanes' corner-c vertex indices.
#[inline(always)]
unsafe fn gather_corners<S: Simd>(attribute: &[[f32; 3]], vertex: [S::V; 3]) -> [[S::V; 3]; 3] {
    [
        gather_rows::<S, f32>(attribute, vertex[0]),
        gather_rows::<S, f32>(attribute, vertex[1]),
        gather_rows::<S, f32>(attribute, vertex[2]),
    ]
}

#[inline(always)]
unsafe fn splat3<S: Simd>(v: [f32; 3]) -> [S::V; 3] {
    [S::splat(v[0]), S::splat(v[1]), S::splat(v[2])]
}

#[inline(always)]
unsafe fn sub3<S: Simd>(a: [S::V; 3], b: [S::V; 3]) -> [S::V; 3] {
    [S::sub(a[0], b[0]), S::sub(a[1], b[1]), S::sub(a[2], b[2])]
}

/// `(bary0 v0 + bary1 v1) + bary2 v2` of three corners' values.
#[inline(always)]
unsafe fn blend<S: Simd>(corners: [[S::V; 3]; 3], bary: [S::V; 3]) -> [S::V; 3] {
    let [v0, v1, v2] = corners;
    let mut out = [S::splat(0.0); 3];
    for axis in 0..3 {
        let pair = S::add(S::mul(bary[0], v0[axis]), S::mul(bary[1], v1[axis]));
        out[axis] = S::add(pair, S::mul(bary[2], v2[axis]));
    }
    out
}

/// The twin's `normalize_or`, lane by lane.
#[inline(always)]
unsafe fn normalize_lanes_or<S: Simd>(v: [S::V; 3], fallback: [S::V; 3]) -> [S::V; 3] {
    let length = S::sqrt(S::add(S::add(S::mul(v[0], v[0]), S::mul(v[1], v[1])), S::mul(v[2], v[2])));
    let rcp = S::div(S::splat(1.0), length);
    // Finite and positive: 0 < rcp < inf (a NaN fails both).
    let usable = S::select(S::lt(rcp, S::splat(f32::INFINITY)), rcp, S::splat(0.0));
    let usable = S::lt(S::splat(0.0), usable);
    [
        S::select(usable, S::mul(v[0], rcp), fallback[0]),
        S::select(usable, S::mul(v[1], rcp), fallback[1]),
        S::select(usable, S::mul(v[2], rcp), fallback[2]),
    ]
}
