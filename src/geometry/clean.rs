//! Mesh clean-up: merge duplicate vertices, drop degenerate and duplicate triangles, report
//! non-manifold and boundary edges.
//!
//! Vertices are merged in index order: a vertex joins the first earlier kept vertex within
//! `tolerance` (Euclidean; 0 means bitwise-equal positions), found through a hash grid of cell size
//! `tolerance`, so the result is deterministic. Kept vertices keep their first position and relative
//! order. Merging is by position only (seams in UVs or normals close), which is what voxels, BVHs and
//! topology checks need; attribute-preserving exports should not use it.
//! A triangle is degenerate when two corners merge or its area is exactly zero; a duplicate when it
//! uses the same three vertices as an earlier triangle, in either orientation.

use super::{validate_mesh, GeometryError};
use glam::Vec3;
use std::collections::HashMap;

/// What `clean_mesh` found and changed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CleanReport {
    pub merged_vertices: usize,
    pub degenerate_triangles: usize,
    pub duplicate_triangles: usize,
    /// Edges (vertex pairs, smaller index first, sorted) shared by more than two kept triangles.
    pub non_manifold_edges: Vec<[u32; 2]>,
    /// Edges used by exactly one kept triangle.
    pub boundary_edges: usize,
}

/// A cleaned mesh and the maps back to the input.
#[derive(Clone, Debug, PartialEq)]
pub struct CleanedMesh {
    pub positions: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    /// `vertex_map[old]` is the new index of input vertex `old` (use it to carry skins and attributes).
    pub vertex_map: Vec<u32>,
    /// `source_triangles[new]` is the input index of kept triangle `new`.
    pub source_triangles: Vec<u32>,
    pub report: CleanReport,
}

/// Cleans a triangle mesh (see the module doc). Errors on bad indices, non-finite positions or a
/// negative or non-finite tolerance.
pub fn clean_mesh(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    tolerance: f32,
) -> Result<CleanedMesh, GeometryError> {
    validate_mesh(positions, triangles)?;
    if !(tolerance >= 0.0 && tolerance.is_finite()) {
        return Err(GeometryError::BadTolerance(tolerance));
    }
    let (kept, vertex_map) = merge_vertices(positions, tolerance);
    let new_positions: Vec<Vec3> = kept.iter().map(|&v| positions[v as usize]).collect();
    let mut report = CleanReport { merged_vertices: positions.len() - kept.len(), ..CleanReport::default() };
    let mut seen: HashMap<[u32; 3], ()> = HashMap::with_capacity(triangles.len());
    let mut new_triangles = Vec::with_capacity(triangles.len());
    let mut source_triangles = Vec::with_capacity(triangles.len());
    for (t, tri) in triangles.iter().enumerate() {
        let mapped = tri.map(|v| vertex_map[v as usize]);
        let [a, b, c] = mapped.map(|v| new_positions[v as usize].as_dvec3());
        if mapped[0] == mapped[1]
            || mapped[1] == mapped[2]
            || mapped[0] == mapped[2]
            || (b - a).cross(c - a) == glam::DVec3::ZERO
        {
            report.degenerate_triangles += 1;
            continue;
        }
        let mut key = mapped;
        key.sort_unstable();
        if seen.insert(key, ()).is_some() {
            report.duplicate_triangles += 1;
            continue;
        }
        new_triangles.push(mapped);
        source_triangles.push(t as u32);
    }
    let mut edge_use: HashMap<[u32; 2], u32> = HashMap::with_capacity(new_triangles.len() * 3 / 2);
    for tri in &new_triangles {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            *edge_use.entry([a.min(b), a.max(b)]).or_insert(0) += 1;
        }
    }
    report.boundary_edges = edge_use.values().filter(|&&n| n == 1).count();
    report.non_manifold_edges = edge_use.iter().filter(|(_, &n)| n > 2).map(|(&e, _)| e).collect();
    report.non_manifold_edges.sort_unstable();
    Ok(CleanedMesh {
        positions: new_positions,
        triangles: new_triangles,
        vertex_map,
        source_triangles,
        report,
    })
}

/// Input indices of the kept vertices and the old-to-new map.
fn merge_vertices(positions: &[Vec3], tolerance: f32) -> (Vec<u32>, Vec<u32>) {
    let mut kept: Vec<u32> = Vec::new();
    let mut vertex_map = Vec::with_capacity(positions.len());
    if tolerance == 0.0 {
        let mut first: HashMap<[u32; 3], u32> = HashMap::with_capacity(positions.len());
        for (v, p) in positions.iter().enumerate() {
            // +0.0 and -0.0 are the same point.
            let key = (*p + Vec3::ZERO).to_array().map(f32::to_bits);
            let index = *first.entry(key).or_insert_with(|| {
                kept.push(v as u32);
                kept.len() as u32 - 1
            });
            vertex_map.push(index);
        }
        return (kept, vertex_map);
    }
    let cell_of = |p: Vec3| (p / tolerance).floor().as_i64vec3();
    let mut grid: HashMap<glam::I64Vec3, Vec<u32>> = HashMap::with_capacity(positions.len());
    let tolerance_sq = tolerance * tolerance;
    for p in positions {
        let cell = cell_of(*p);
        let mut found = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(list) = grid.get(&(cell + glam::I64Vec3::new(dx, dy, dz))) else { continue };
                    for &new in list {
                        if (positions[kept[new as usize] as usize] - *p).length_squared() <= tolerance_sq {
                            // The earliest kept vertex in reach wins, whichever cell holds it.
                            found = Some(found.map_or(new, |f: u32| f.min(new)));
                        }
                    }
                }
            }
        }
        let index = found.unwrap_or_else(|| {
            kept.push(vertex_map.len() as u32);
            let index = kept.len() as u32 - 1;
            grid.entry(cell).or_default().push(index);
            index
        });
        vertex_map.push(index);
    }
    (kept, vertex_map)
}
