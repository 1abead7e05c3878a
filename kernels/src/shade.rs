//! Deferred shading of a rasterised band ([`shade`]): the colour and world normal of every pixel of a
//! [`BandBuffer`], a vector of pixels at a time, with a plain one-pixel-at-a-time twin.
//!
//! A visible pixel's perspective-correct barycentrics are its stored weights times `1 / inv_depth`;
//! they blend its triangle's [`Corners`]. The normal is the blended vertex normal normalised, or the
//! face normal (`(p1 - p0) x (p2 - p0)` normalised, 0 when degenerate) when there are no vertex normals
//! or the blend is zero or not finite. The colour is the base colour (blended vertex colours or a
//! constant), when shaded times `ambient + (1 - ambient) |normal . light|` with `light` the normalised
//! light direction (towards the eye when none is given), then clamped to [0, 1] with `max`/`min`, which
//! turn a NaN into 0. Background pixels get the background colour and a zero normal.
//!
//! The fast path gathers each lane's corners (once per run of same-triangle pixels) into lane arrays
//! and repeats the twin's arithmetic operation for operation (multiplies and adds, no FMA; IEEE division
//! and square root), so every path gives the same bits.

use crate::isa::{self, Isa};
use crate::raster::{BandBuffer, NO_TRIANGLE, SLACK};
use crate::simd::{dispatch, Simd, SimdOp};

/// A visible triangle's corner attributes: `positions[i]` is corner i's world position.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Corners {
    pub positions: [[f32; 3]; 3],
    /// Shading normals, read only with `Lighting::vertex_normals`.
    pub normals: [[f32; 3]; 3],
    /// Base colours, read only with `Lighting::vertex_colors`.
    pub colors: [[f32; 3]; 3],
}

/// How pixels are shaded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lighting {
    pub eye: [f32; 3],
    /// Direction towards the light; `None` lights from the eye.
    pub light_direction: Option<[f32; 3]>,
    /// Fraction of the base colour shown on surfaces facing away from the light.
    pub ambient: f32,
    /// When false the colour is the unlit base colour.
    pub shaded: bool,
    /// Base colour when there are no vertex colours.
    pub base_color: [f32; 3],
    pub background: [f32; 3],
    pub vertex_normals: bool,
    pub vertex_colors: bool,
}

/// Shades the first `pixels` pixels of `buffer`, calling `corners(triangle)` for the visible triangles
/// (once per run of same-triangle pixels) and `emit(k, color, normal)` for each pixel in order.
pub fn shade(
    buffer: &BandBuffer,
    pixels: usize,
    lighting: &Lighting,
    corners: impl FnMut(u32) -> Corners,
    emit: impl FnMut(usize, [f32; 3], [f32; 3]),
) {
    shade_with(isa::active(), buffer, pixels, lighting, corners, emit)
}

/// [`shade`] on an explicit instruction set.
pub fn shade_with(
    isa: Isa,
    buffer: &BandBuffer,
    pixels: usize,
    lighting: &Lighting,
    corners: impl FnMut(u32) -> Corners,
    emit: impl FnMut(usize, [f32; 3], [f32; 3]),
) {
    check_pixels(buffer, pixels);
    dispatch(isa, Shade { buffer, pixels, lighting, corners, emit })
}

/// The plain twin of [`shade`]: one pixel at a time.
pub fn shade_reference(
    buffer: &BandBuffer,
    pixels: usize,
    lighting: &Lighting,
    mut corners: impl FnMut(u32) -> Corners,
    mut emit: impl FnMut(usize, [f32; 3], [f32; 3]),
) {
    check_pixels(buffer, pixels);
    let mut current: Option<(u32, Corners)> = None;
    for k in 0..pixels {
        let t = buffer.triangle[k];
        if t == NO_TRIANGLE {
            emit(k, lighting.background, [0.0; 3]);
            continue;
        }
        let c = match current {
            Some((cached, c)) if cached == t => c,
            _ => current.insert((t, corners(t))).1,
        };
        let r = 1.0 / buffer.inv_depth[k];
        let bary = [buffer.weights[0][k] * r, buffer.weights[1][k] * r, buffer.weights[2][k] * r];
        let blend = |v: &[[f32; 3]; 3]| {
            [0, 1, 2].map(|a| (bary[0] * v[0][a] + bary[1] * v[1][a]) + bary[2] * v[2][a])
        };
        let [p0, p1, p2] = c.positions;
        let (e1, e2) = (sub(p1, p0), sub(p2, p0));
        let cross =
            [e1[1] * e2[2] - e2[1] * e1[2], e1[2] * e2[0] - e2[2] * e1[0], e1[0] * e2[1] - e2[0] * e1[1]];
        let face_normal = normalize_or(cross, [0.0; 3]);
        let normal =
            if lighting.vertex_normals { normalize_or(blend(&c.normals), face_normal) } else { face_normal };
        let base = if lighting.vertex_colors { blend(&c.colors) } else { lighting.base_color };
        let color = if lighting.shaded {
            let light = normalize_or(
                lighting.light_direction.unwrap_or(sub(lighting.eye, blend(&c.positions))),
                [0.0; 3],
            );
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
        emit(k, color.map(clamp), normal);
    }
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

/// The fast path's full-vector loads rely on it.
fn check_pixels(buffer: &BandBuffer, pixels: usize) {
    let planes = [&buffer.inv_depth, &buffer.weights[0], &buffer.weights[1], &buffer.weights[2]];
    let shortest = planes.iter().map(|p| p.len()).min().unwrap_or(0).min(buffer.triangle.len());
    assert!(pixels + SLACK <= shortest, "{pixels} pixels in a band of {shortest}");
}

struct Shade<'a, C, E> {
    buffer: &'a BandBuffer,
    pixels: usize,
    lighting: &'a Lighting,
    corners: C,
    emit: E,
}

/// Lane arrays: corner positions (0..9), normals (9..18) and colours (18..27) as `corner * 3 + axis`.
const POSITIONS: usize = 0;
const NORMALS: usize = 9;
const COLORS: usize = 18;

impl<C: FnMut(u32) -> Corners, E: FnMut(usize, [f32; 3], [f32; 3])> SimdOp for Shade<'_, C, E> {
    type Output = ();

    // No closures over vector values: a closure does not inherit the ISA's target features.
    #[inline(always)]
    unsafe fn run<S: Simd>(mut self) {
        let lighting = *self.lighting;
        let (zero, one) = (S::splat(0.0), S::splat(1.0));
        let background = splat3::<S>(lighting.background);
        let base_color = splat3::<S>(lighting.base_color);
        let (ambient, diffuse) = (S::splat(lighting.ambient), S::splat(1.0 - lighting.ambient));
        let eye = splat3::<S>(lighting.eye);
        let mut attributes = [[0.0f32; 16]; 27];
        let mut visible = [0.0f32; 16];
        let mut out = [[0.0f32; 16]; 6];
        // The corners of `current_triangle` (none yet: `NO_TRIANGLE` is never fetched).
        let (mut current_triangle, mut current) = (NO_TRIANGLE, Corners::default());
        let triangles = &self.buffer.triangle;
        let mut k = 0;
        while k < self.pixels {
            let count = S::LANES.min(self.pixels - k);
            // Most vectors of a view are wholly background: they skip the arithmetic.
            if triangles[k..k + count].iter().all(|&t| t == NO_TRIANGLE) {
                for pixel in k..k + count {
                    (self.emit)(pixel, lighting.background, [0.0; 3]);
                }
                k += S::LANES;
                continue;
            }
            for lane in 0..S::LANES {
                let t = if lane < count { triangles[k + lane] } else { NO_TRIANGLE };
                if t == NO_TRIANGLE {
                    visible[lane] = 0.0;
                    continue;
                }
                visible[lane] = 1.0;
                if t != current_triangle {
                    (current_triangle, current) = (t, (self.corners)(t));
                }
                set_lane(&mut attributes, POSITIONS, &current.positions, lane);
                if lighting.vertex_normals {
                    set_lane(&mut attributes, NORMALS, &current.normals, lane);
                }
                if lighting.vertex_colors {
                    set_lane(&mut attributes, COLORS, &current.colors, lane);
                }
            }
            // The planes hold a vector of slack past the band, so full loads stay in bounds.
            let r = S::div(one, S::load(self.buffer.inv_depth.as_ptr().add(k)));
            let [w0, w1, w2] = &self.buffer.weights;
            let bary = [
                S::mul(S::load(w0.as_ptr().add(k)), r),
                S::mul(S::load(w1.as_ptr().add(k)), r),
                S::mul(S::load(w2.as_ptr().add(k)), r),
            ];
            let (p0, p1, p2) = (
                load3::<S>(&attributes, POSITIONS),
                load3::<S>(&attributes, POSITIONS + 3),
                load3::<S>(&attributes, POSITIONS + 6),
            );
            let (e1, e2) = (sub3::<S>(p1, p0), sub3::<S>(p2, p0));
            let cross = [
                S::sub(S::mul(e1[1], e2[2]), S::mul(e2[1], e1[2])),
                S::sub(S::mul(e1[2], e2[0]), S::mul(e2[2], e1[0])),
                S::sub(S::mul(e1[0], e2[1]), S::mul(e2[0], e1[1])),
            ];
            let face_normal = normalize_lanes_or::<S>(cross, [zero; 3]);
            let normal = if lighting.vertex_normals {
                normalize_lanes_or::<S>(blend::<S>(&attributes, NORMALS, bary), face_normal)
            } else {
                face_normal
            };
            let base =
                if lighting.vertex_colors { blend::<S>(&attributes, COLORS, bary) } else { base_color };
            let mut color = base;
            if lighting.shaded {
                let towards = match lighting.light_direction {
                    Some(d) => splat3::<S>(d),
                    None => sub3::<S>(eye, blend::<S>(&attributes, POSITIONS, bary)),
                };
                let light = normalize_lanes_or::<S>(towards, [zero; 3]);
                let dot = S::add(
                    S::add(S::mul(normal[0], light[0]), S::mul(normal[1], light[1])),
                    S::mul(normal[2], light[2]),
                );
                let factor = S::add(ambient, S::mul(diffuse, S::abs(dot)));
                color = [S::mul(base[0], factor), S::mul(base[1], factor), S::mul(base[2], factor)];
            }
            let shown = S::lt(S::splat(0.5), S::load(visible.as_ptr()));
            for axis in 0..3 {
                let clamped = S::min(S::max(color[axis], zero), one);
                S::store(out[axis].as_mut_ptr(), S::select(shown, clamped, background[axis]));
                S::store(out[3 + axis].as_mut_ptr(), S::select(shown, normal[axis], zero));
            }
            for (pixel, lane) in (k..k + count).zip(0..) {
                (self.emit)(
                    pixel,
                    [out[0][lane], out[1][lane], out[2][lane]],
                    [out[3][lane], out[4][lane], out[5][lane]],
                );
            }
            k += S::LANES;
        }
    }
}

/// Stores a corner attribute in `lane` of lane arrays `first..first + 9`.
#[inline(always)]
fn set_lane(attributes: &mut [[f32; 16]; 27], first: usize, values: &[[f32; 3]; 3], lane: usize) {
    // Index loops (not `flatten`) so the copy unrolls into nine stores.
    for corner in 0..3 {
        for axis in 0..3 {
            attributes[first + corner * 3 + axis][lane] = values[corner][axis];
        }
    }
}

#[inline(always)]
unsafe fn splat3<S: Simd>(v: [f32; 3]) -> [S::V; 3] {
    [S::splat(v[0]), S::splat(v[1]), S::splat(v[2])]
}

/// Lane arrays `first..first + 3` as vectors.
#[inline(always)]
unsafe fn load3<S: Simd>(attributes: &[[f32; 16]; 27], first: usize) -> [S::V; 3] {
    [
        S::load(attributes[first].as_ptr()),
        S::load(attributes[first + 1].as_ptr()),
        S::load(attributes[first + 2].as_ptr()),
    ]
}

#[inline(always)]
unsafe fn sub3<S: Simd>(a: [S::V; 3], b: [S::V; 3]) -> [S::V; 3] {
    [S::sub(a[0], b[0]), S::sub(a[1], b[1]), S::sub(a[2], b[2])]
}

/// `(bary0 v0 + bary1 v1) + bary2 v2` of the attribute starting at lane array `first`.
#[inline(always)]
unsafe fn blend<S: Simd>(attributes: &[[f32; 16]; 27], first: usize, bary: [S::V; 3]) -> [S::V; 3] {
    let (v0, v1, v2) =
        (load3::<S>(attributes, first), load3::<S>(attributes, first + 3), load3::<S>(attributes, first + 6));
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
