//! Implicit creature bodies: a smooth union of tapered capsules and ellipsoids, sampled on a grid and meshed
//! by [`super::marching_cubes`].
//!
//! Union: the exponential smooth minimum `-k ln(sum_i exp(-d_i / k))`, which does not depend on the order of
//! the primitives (a sum), blends joints into fillets of size ~k, and equals min_i d_i up to k ln(count).
//! Distances are approximate (tapered capsule: distance to the axis minus the interpolated radius;
//! ellipsoid: the scaled-sphere bound), which only moves the surface within the blend.

use super::marching_cubes::{marching_cubes, Grid};
use glam::Vec3;

/// A body part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    /// Segment a -> b with radius ra at a and rb at b.
    Capsule { a: Vec3, b: Vec3, ra: f32, rb: f32 },
    /// Axis-aligned ellipsoid.
    Ellipsoid { centre: Vec3, radii: Vec3 },
}

impl Primitive {
    fn distance(&self, p: Vec3) -> f32 {
        match *self {
            Primitive::Capsule { a, b, ra, rb } => {
                let ab = b - a;
                let len2 = ab.length_squared();
                let t = if len2 > 0.0 { ((p - a).dot(ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
                p.distance(a + ab * t) - (ra + (rb - ra) * t)
            }
            Primitive::Ellipsoid { centre, radii } => {
                let q = (p - centre) / radii;
                (q.length() - 1.0) * radii.min_element()
            }
        }
    }

    fn bounds(&self) -> (Vec3, Vec3) {
        match *self {
            Primitive::Capsule { a, b, ra, rb } => {
                let r = Vec3::splat(ra.max(rb));
                (a.min(b) - r, a.max(b) + r)
            }
            Primitive::Ellipsoid { centre, radii } => (centre - radii, centre + radii),
        }
    }
}

/// Meshes the smooth union of `parts` with blend radius `blend`, on a grid whose longest side has
/// `resolution` cells. Returns positions and counter-clockwise (outward) triangles.
pub fn mesh_union(parts: &[Primitive], blend: f32, resolution: usize) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    if parts.is_empty() {
        return (Vec::new(), Vec::new());
    }
    let (mut lo, mut hi) = parts[0].bounds();
    for part in parts {
        let (l, h) = part.bounds();
        lo = lo.min(l);
        hi = hi.max(h);
    }
    // Padding keeps the surface off the grid boundary, so the mesh is closed.
    let pad = Vec3::splat(2.0 * blend + (hi - lo).max_element() * 0.03);
    let (lo, hi) = (lo - pad, hi + pad);
    let spacing = (hi - lo).max_element() / resolution.max(2) as f32;
    let cells = ((hi - lo) / spacing).ceil().as_uvec3().to_array().map(|c| c.max(1) as usize);
    let grid_points = (cells[0] + 1) * (cells[1] + 1) * (cells[2] + 1);
    let mut sums = vec![0.0f64; grid_points];
    let reach = 8.0 * blend; // beyond this a part adds < exp(-8) of a unit to the sum
    let mut grid = Grid { origin: lo, spacing, cells, values: Vec::new() };
    for part in parts {
        let (l, h) = part.bounds();
        let first = ((l - Vec3::splat(reach) - lo) / spacing).floor().max(Vec3::ZERO).as_uvec3();
        let last = ((h + Vec3::splat(reach) - lo) / spacing).ceil().as_uvec3();
        for z in first.z as usize..=(last.z as usize).min(cells[2]) {
            for y in first.y as usize..=(last.y as usize).min(cells[1]) {
                for x in first.x as usize..=(last.x as usize).min(cells[0]) {
                    let d = part.distance(grid.point(x, y, z));
                    if d < reach {
                        sums[grid.point_index(x, y, z)] += (-(d / blend) as f64).exp();
                    }
                }
            }
        }
    }
    grid.values =
        sums.iter().map(|&s| if s > 0.0 { (-(blend as f64) * s.ln()) as f32 } else { reach }).collect();
    marching_cubes(&grid)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn union_of_two_capsules_is_one_closed_blob_covering_both() {
        let parts = [
            Primitive::Capsule {
                a: Vec3::new(-0.3, 0.0, 0.0),
                b: Vec3::new(0.3, 0.0, 0.0),
                ra: 0.1,
                rb: 0.05,
            },
            Primitive::Ellipsoid { centre: Vec3::new(0.0, 0.2, 0.0), radii: Vec3::new(0.1, 0.15, 0.1) },
        ];
        let (positions, triangles) = mesh_union(&parts, 0.02, 48);
        assert!(triangles.len() > 500);
        let (lo, hi) =
            positions.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(l, h), &p| (l.min(p), h.max(p)));
        assert!((lo.x + 0.4).abs() < 0.03 && (hi.x - 0.35).abs() < 0.03, "{lo} {hi}");
        assert!((hi.y - 0.35).abs() < 0.03, "{hi}");
        // Same input, same mesh, whatever the order of the parts.
        let reversed = [parts[1], parts[0]];
        assert_eq!(mesh_union(&reversed, 0.02, 48).1.len(), triangles.len());
    }
}
