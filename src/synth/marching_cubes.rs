//! Marching cubes: the zero level set of a scalar field sampled on a regular grid, as a watertight
//! triangle mesh (inside = negative values; triangles counter-clockwise seen from the positive side).
//!
//! The 256-case table is derived, not typed in: for each sign pattern, every cube face contributes the
//! segments joining its sign-changing edges (a face with four crossings separates its two negative corners,
//! a rule that depends on the face's corners only, so neighbouring cubes agree and the mesh has no cracks);
//! each segment is directed so that, seen from outside the cube, the negative corners lie on its right; the
//! directed segments then chain into closed loops running counter-clockwise around the surface normal
//! (pointing to the positive side), and each loop is fan-triangulated. Vertices sit on
//! grid edges by linear interpolation and are shared between cubes.

use glam::Vec3;
use std::collections::HashMap;
use std::sync::OnceLock;

/// A scalar field on `(nx + 1) x (ny + 1) x (nz + 1)` grid points, x fastest.
pub struct Grid {
    pub origin: Vec3,
    pub spacing: f32,
    /// Cells per axis.
    pub cells: [usize; 3],
    pub values: Vec<f32>,
}

impl Grid {
    pub fn point_index(&self, x: usize, y: usize, z: usize) -> usize {
        let [nx, ny, _] = self.cells;
        (z * (ny + 1) + y) * (nx + 1) + x
    }

    pub fn point(&self, x: usize, y: usize, z: usize) -> Vec3 {
        self.origin + Vec3::new(x as f32, y as f32, z as f32) * self.spacing
    }
}

fn corner_offset(corner: usize) -> [usize; 3] {
    [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1]
}

/// The 12 cube edges as (corner, corner), corners differing in one bit.
fn edges() -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for a in 0..8 {
        for bit in [1, 2, 4] {
            if a & bit == 0 {
                out.push((a, a | bit));
            }
        }
    }
    out
}

/// Loops of edge ids per sign pattern (bit c set = corner c negative), oriented as in the module docs.
fn case_table() -> &'static Vec<Vec<Vec<usize>>> {
    static TABLE: OnceLock<Vec<Vec<Vec<usize>>>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let edge_list = edges();
        let edge_id = |a: usize, b: usize| {
            edge_list.iter().position(|&(p, q)| (p, q) == (a.min(b), a.max(b))).expect("adjacent corners")
        };
        // Faces as cyclic corner lists (axis a fixed at side s) with their outward normals.
        let mut faces = Vec::new();
        for axis in 0..3 {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            for side in 0..2 {
                let corner = |bu: usize, bv: usize| (side << axis) | (bu << u) | (bv << v);
                let mut normal = Vec3::ZERO;
                normal[axis] = if side == 1 { 1.0 } else { -1.0 };
                faces.push(([corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)], normal));
            }
        }
        let position = |c: usize| Vec3::from(corner_offset(c).map(|b| b as f32));
        let midpoint = |e: usize| (position(edge_list[e].0) + position(edge_list[e].1)) * 0.5;
        (0..256usize)
            .map(|case| {
                let negative = |c: usize| case >> c & 1 == 1;
                // Directed segments: seen from outside the cube, the negative corners lie to the right, so
                // the chained loops run counter-clockwise around the surface normal (towards positive).
                let mut segments: Vec<(usize, usize)> = Vec::new();
                for (face, normal) in &faces {
                    let edge_at = |k: usize| edge_id(face[k], face[(k + 1) % 4]);
                    let crossing: Vec<usize> =
                        (0..4).filter(|&k| negative(face[k]) != negative(face[(k + 1) % 4])).collect();
                    let mut pairs: Vec<(usize, usize, usize)> = Vec::new(); // (edge, edge, a negative corner)
                    match crossing.len() {
                        2 => {
                            let inside =
                                *face.iter().find(|&&c| negative(c)).expect("a crossing face has one");
                            pairs.push((edge_at(crossing[0]), edge_at(crossing[1]), inside));
                        }
                        4 => {
                            // Ambiguous face: cut off each negative corner.
                            for k in (0..4).filter(|&k| negative(face[k])) {
                                pairs.push((edge_at((k + 3) % 4), edge_at(k), face[k]));
                            }
                        }
                        _ => {}
                    }
                    for (p, q, inside) in pairs {
                        let (a, b) = (midpoint(p), midpoint(q));
                        let right_handed = (b - a).cross(position(inside) - a).dot(*normal) > 0.0;
                        segments.push(if right_handed { (q, p) } else { (p, q) });
                    }
                }
                let mut loops = Vec::new();
                while let Some((start, mut next)) = segments.pop() {
                    let mut ring = vec![start];
                    while next != start {
                        ring.push(next);
                        let k = segments
                            .iter()
                            .position(|&(a, _)| a == next)
                            .expect("directed segments chain into loops");
                        next = segments.swap_remove(k).1;
                    }
                    loops.push(ring);
                }
                loops
            })
            .collect()
    })
}

/// Extracts the zero level set. Positions are in the grid's space; triangles index them.
pub fn marching_cubes(grid: &Grid) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let table = case_table();
    let edge_list = edges();
    let [nx, ny, nz] = grid.cells;
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    // Grid edge (lower point index, axis) -> vertex id.
    let mut vertex_of_edge: HashMap<(usize, u8), u32> = HashMap::new();
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let corner_point = |c: usize| {
                    let [dx, dy, dz] = corner_offset(c);
                    (x + dx, y + dy, z + dz)
                };
                let value = |c: usize| {
                    let (px, py, pz) = corner_point(c);
                    grid.values[grid.point_index(px, py, pz)]
                };
                let case = (0..8).filter(|&c| value(c) < 0.0).fold(0usize, |acc, c| acc | 1 << c);
                if case == 0 || case == 255 {
                    continue;
                }
                let mut vertex = |e: usize| -> u32 {
                    let (a, b) = edge_list[e];
                    let (pa, pb) = (corner_point(a), corner_point(b));
                    let axis = (a ^ b).trailing_zeros() as u8;
                    let key = (grid.point_index(pa.0, pa.1, pa.2), axis);
                    *vertex_of_edge.entry(key).or_insert_with(|| {
                        let (va, vb) = (value(a), value(b));
                        let t = (va / (va - vb)).clamp(0.01, 0.99);
                        let (qa, qb) = (grid.point(pa.0, pa.1, pa.2), grid.point(pb.0, pb.1, pb.2));
                        positions.push(qa + (qb - qa) * t);
                        (positions.len() - 1) as u32
                    })
                };
                for ring in &table[case] {
                    let ids: Vec<u32> = ring.iter().map(|&e| vertex(e)).collect();
                    for k in 1..ids.len() - 1 {
                        triangles.push([ids[0], ids[k], ids[k + 1]]);
                    }
                }
            }
        }
    }
    (positions, triangles)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere_grid(n: usize, radius: f32) -> Grid {
        let spacing = 2.0 / n as f32;
        let origin = Vec3::splat(-1.0);
        let mut values = Vec::new();
        for z in 0..=n {
            for y in 0..=n {
                for x in 0..=n {
                    values
                        .push((origin + Vec3::new(x as f32, y as f32, z as f32) * spacing).length() - radius);
                }
            }
        }
        Grid { origin, spacing, cells: [n; 3], values }
    }

    /// Every case's loops use each crossed edge exactly once.
    #[test]
    fn case_table_uses_every_crossed_edge_once() {
        let edge_list = edges();
        for (case, loops) in case_table().iter().enumerate() {
            let mut used: Vec<usize> = loops.iter().flatten().copied().collect();
            used.sort();
            let crossed: Vec<usize> =
                (0..12).filter(|&e| (case >> edge_list[e].0 & 1) != (case >> edge_list[e].1 & 1)).collect();
            assert_eq!(used, crossed, "case {case}");
        }
    }

    /// A sphere gives a closed, consistently oriented surface: every edge in exactly two triangles with
    /// opposite directions, Euler characteristic 2, outward normals, enclosed volume near 4/3 pi r^3.
    #[test]
    fn sphere_is_watertight_outward_and_accurate() {
        let (positions, triangles) = marching_cubes(&sphere_grid(24, 0.7));
        let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
        for t in &triangles {
            for k in 0..3 {
                *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        for (&(a, b), &count) in &directed {
            assert_eq!(count, 1, "edge {a}-{b} used twice in one direction");
            assert_eq!(directed.get(&(b, a)), Some(&1), "edge {a}-{b} has no twin");
        }
        let euler = positions.len() as i64 - (directed.len() / 2) as i64 + triangles.len() as i64;
        assert_eq!(euler, 2);
        let volume: f32 = triangles
            .iter()
            .map(|t| {
                positions[t[0] as usize].dot(positions[t[1] as usize].cross(positions[t[2] as usize])) / 6.0
            })
            .sum();
        let exact = 4.0 / 3.0 * std::f32::consts::PI * 0.7f32.powi(3);
        assert!((volume - exact).abs() < 0.03 * exact, "{volume} vs {exact}");
        for p in &positions {
            assert!((p.length() - 0.7).abs() < 0.02);
        }
    }

    /// Two touching blobs (ambiguous faces) stay watertight.
    #[test]
    fn ambiguous_configurations_stay_closed() {
        let n = 20;
        let mut grid = sphere_grid(n, 0.3);
        for z in 0..=n {
            for y in 0..=n {
                for x in 0..=n {
                    let p = grid.point(x, y, z);
                    let i = grid.point_index(x, y, z);
                    let a = (p - Vec3::splat(0.26)).length() - 0.35;
                    let b = (p + Vec3::splat(0.26)).length() - 0.35;
                    let c = ((p.x * 13.0).sin() * (p.y * 11.0).cos() * (p.z * 7.0).sin()) - 0.2;
                    grid.values[i] = a.min(b).min(c.max(p.length() - 0.9));
                }
            }
        }
        let (_, triangles) = marching_cubes(&grid);
        let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
        for t in &triangles {
            for k in 0..3 {
                *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        assert!(!triangles.is_empty());
        for (&(a, b), &count) in &directed {
            assert!(count == 1 && directed.get(&(b, a)) == Some(&1), "edge {a}-{b}");
        }
    }
}
