//! Surface voxelisation and bone rasterisation on the TRELLIS grid.
//!
//! Grid: the cube [-0.5, 0.5]^3 at resolution R (64 by default); grid units g = (p + 0.5) * R, so
//! voxel i spans [i, i + 1) and is centred at (i + 0.5)/R - 0.5. Results are sorted x-major and
//! deduplicated, hence identical for any thread count.
//!
//! Surface: a voxel is active when a triangle overlaps its closed box (Akenine-Möller separating-axis
//! test, 13 axes), after clamping vertices to [-0.5 + 1e-6, 0.5 - 1e-6] as TRELLIS does. Degenerate
//! triangles still mark the voxels their edges or point touch.
//!
//! Bones: every voxel whose closed box a segment touches (exact nested slab clipping in f64; ties
//! within `BONE_TIE_EPS` grid units count as touching, the supercover rule of rigel3d.md §2.4), so head
//! and tail voxels are always included; an endpoint lying exactly on a voxel face marks both voxels
//! sharing it. Endpoints are clamped into the grid; a zero-length bone marks only its head voxel.

use super::{corners, validate_mesh, GeometryError};
use crate::asset::Skeleton;
use glam::{DVec3, Vec3};
use rayon::prelude::*;

/// TRELLIS's base resolution.
pub const DEFAULT_RESOLUTION: u32 = 64;
/// Largest resolution accepted (packed keys and memory stay bounded).
pub const MAX_RESOLUTION: u32 = 4096;
/// Triangles per parallel work item; fixed so the work split does not depend on the thread count.
const TRIANGLE_CHUNK: usize = 2048;
/// Distance (grid units) under which a segment counts as touching a voxel face, edge or corner.
const BONE_TIE_EPS: f64 = 1e-9;

/// Centre of voxel `coord` in the [-0.5, 0.5]^3 frame.
pub fn voxel_centre(coord: [u32; 3], resolution: u32) -> Vec3 {
    (Vec3::new(coord[0] as f32, coord[1] as f32, coord[2] as f32) + 0.5) / resolution as f32 - 0.5
}

/// Voxel containing `p`, clamped into the grid (TRELLIS's point-to-voxel rule).
pub fn voxel_of_point(p: Vec3, resolution: u32) -> [u32; 3] {
    let g = ((p + 0.5) * resolution as f32).floor();
    let clamp = |v: f32| (v.max(0.0) as u32).min(resolution - 1);
    [clamp(g.x), clamp(g.y), clamp(g.z)]
}

fn check_resolution(resolution: u32) -> Result<(), GeometryError> {
    if resolution == 0 || resolution > MAX_RESOLUTION {
        return Err(GeometryError::BadResolution { got: resolution, max: MAX_RESOLUTION });
    }
    Ok(())
}

fn pack(c: [u32; 3], r: u64) -> u64 {
    (c[0] as u64 * r + c[1] as u64) * r + c[2] as u64
}

fn unpack(key: u64, r: u64) -> [u32; 3] {
    [(key / (r * r)) as u32, (key / r % r) as u32, (key % r) as u32]
}

/// Sorted coordinates of the voxels the surface passes through.
pub fn voxelize_surface(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    resolution: u32,
) -> Result<Vec<[u32; 3]>, GeometryError> {
    validate_mesh(positions, triangles)?;
    check_resolution(resolution)?;
    let r = resolution as f32;
    let to_grid = |p: Vec3| (p.clamp(Vec3::splat(-0.5 + 1e-6), Vec3::splat(0.5 - 1e-6)) + 0.5) * r;
    let cell = |v: f32| (v.floor().max(0.0) as u32).min(resolution - 1);
    let chunks: Vec<Vec<u64>> = triangles
        .par_chunks(TRIANGLE_CHUNK)
        .map(|chunk| {
            let mut keys = Vec::new();
            for &tri in chunk {
                let c = corners(positions, tri).map(to_grid);
                let (lo, hi) = (c[0].min(c[1]).min(c[2]), c[0].max(c[1]).max(c[2]));
                for x in cell(lo.x)..=cell(hi.x) {
                    for y in cell(lo.y)..=cell(hi.y) {
                        for z in cell(lo.z)..=cell(hi.z) {
                            let centre = Vec3::new(x as f32, y as f32, z as f32) + 0.5;
                            if triangle_overlaps_box(&c, centre, 0.5) {
                                keys.push(pack([x, y, z], resolution as u64));
                            }
                        }
                    }
                }
            }
            keys
        })
        .collect();
    let mut keys: Vec<u64> = chunks.concat();
    keys.par_sort_unstable();
    keys.dedup();
    Ok(keys.into_iter().map(|k| unpack(k, resolution as u64)).collect())
}

/// Separating-axis test of a triangle against the closed cube `centre ± half` (touching counts).
pub fn triangle_overlaps_box(tri: &[Vec3; 3], centre: Vec3, half: f32) -> bool {
    let v = tri.map(|p| p - centre);
    // Box face normals: the triangle's bounds against the box.
    let (lo, hi) = (v[0].min(v[1]).min(v[2]), v[0].max(v[1]).max(v[2]));
    if lo.cmpgt(Vec3::splat(half)).any() || hi.cmplt(Vec3::splat(-half)).any() {
        return false;
    }
    // Triangle plane.
    let edges = [v[1] - v[0], v[2] - v[1], v[0] - v[2]];
    let normal = edges[0].cross(edges[1]);
    if normal.dot(v[0]).abs() > half * normal.abs().element_sum() {
        return false;
    }
    // Edge x box-axis cross products.
    for edge in edges {
        for axis in Vec3::AXES {
            let a = edge.cross(axis);
            let p = [a.dot(v[0]), a.dot(v[1]), a.dot(v[2])];
            let radius = half * a.abs().element_sum();
            if p[0].min(p[1]).min(p[2]) > radius || p[0].max(p[1]).max(p[2]) < -radius {
                return false;
            }
        }
    }
    true
}

/// One voxel of a rasterised skeleton and the distinct bones (indices into the input) touching it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BoneVoxel {
    pub coord: [u32; 3],
    /// Ascending bone indices; a voxel's bone feature is the mean over these.
    pub bones: Vec<u32>,
}

/// Bones of a joint tree as (parent head, child head) segments, one per joint with a valid parent,
/// in joint order.
pub fn skeleton_bones(skeleton: &Skeleton) -> Vec<(Vec3, Vec3)> {
    let joints = &skeleton.joints;
    joints
        .iter()
        .filter_map(|j| j.parent.and_then(|p| joints.get(p)).map(|p| (p.rest_position, j.rest_position)))
        .collect()
}

/// Sorted voxels touched by the segment `head`-`tail` (see the module doc for the exact rule).
pub fn rasterize_segment(head: Vec3, tail: Vec3, resolution: u32) -> Result<Vec<[u32; 3]>, GeometryError> {
    check_resolution(resolution)?;
    if !head.is_finite() || !tail.is_finite() {
        return Err(GeometryError::NonFiniteBone(0));
    }
    let r = resolution as f64;
    let to_grid = |p: Vec3| ((p.as_dvec3() + 0.5) * r).clamp(DVec3::ZERO, DVec3::splat(r));
    let (a, b) = (to_grid(head), to_grid(tail));
    let mut cells = Vec::new();
    if (b - a).length() <= BONE_TIE_EPS {
        let g = a.floor().min(DVec3::splat(r - 1.0));
        cells.push([g.x as u32, g.y as u32, g.z as u32]);
        return Ok(cells);
    }
    let d = b - a;
    let last = resolution - 1;
    let cell_range = |lo: f64, hi: f64| {
        let first = ((lo - BONE_TIE_EPS).floor().max(0.0) as u32).min(last);
        first..=((hi + BONE_TIE_EPS).floor().max(0.0) as u32).min(last)
    };
    // Parameter interval where axis coordinate lies in the (slightly grown) slab [c, c + 1].
    let slab = |axis: usize, c: u32, (t0, t1): (f64, f64)| -> Option<(f64, f64)> {
        let (lo, hi) = (c as f64 - BONE_TIE_EPS, c as f64 + 1.0 + BONE_TIE_EPS);
        let (s0, s1) = if d[axis].abs() < 1e-300 {
            if a[axis] < lo || a[axis] > hi {
                return None;
            }
            (t0, t1)
        } else {
            let (u, v) = ((lo - a[axis]) / d[axis], (hi - a[axis]) / d[axis]);
            (u.min(v).max(t0), u.max(v).min(t1))
        };
        (s0 <= s1).then_some((s0, s1))
    };
    let span = |axis: usize, (t0, t1): (f64, f64)| {
        let (p, q) = (a[axis] + d[axis] * t0, a[axis] + d[axis] * t1);
        cell_range(p.min(q), p.max(q))
    };
    for x in span(0, (0.0, 1.0)) {
        let Some(ix) = slab(0, x, (0.0, 1.0)) else { continue };
        for y in span(1, ix) {
            let Some(iy) = slab(1, y, ix) else { continue };
            for z in span(2, iy) {
                if slab(2, z, iy).is_some() {
                    cells.push([x, y, z]);
                }
            }
        }
    }
    Ok(cells)
}

/// Rasterises every bone into one grid; voxels sorted x-major, each with the bones touching it.
pub fn rasterize_bones(bones: &[(Vec3, Vec3)], resolution: u32) -> Result<Vec<BoneVoxel>, GeometryError> {
    check_resolution(resolution)?;
    let r = resolution as u64;
    let mut keyed: Vec<(u64, u32)> = Vec::new();
    for (index, &(head, tail)) in bones.iter().enumerate() {
        let cells = rasterize_segment(head, tail, resolution).map_err(|e| match e {
            GeometryError::NonFiniteBone(_) => GeometryError::NonFiniteBone(index),
            other => other,
        })?;
        keyed.extend(cells.into_iter().map(|c| (pack(c, r), index as u32)));
    }
    keyed.sort_unstable();
    keyed.dedup();
    let mut voxels: Vec<BoneVoxel> = Vec::new();
    for (key, bone) in keyed {
        match voxels.last_mut() {
            Some(v) if pack(v.coord, r) == key => v.bones.push(bone),
            _ => voxels.push(BoneVoxel { coord: unpack(key, r), bones: vec![bone] }),
        }
    }
    Ok(voxels)
}
