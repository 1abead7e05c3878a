//! Surface measurements of an extracted triangle mesh: area, enclosed signed volume and whether it is
//! closed, edge-manifold and consistently oriented (every directed edge once, and its reverse once).

use std::collections::HashMap;

/// Measurements of a triangle mesh (f64 accumulation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceStats {
    pub area: f64,
    /// Signed volume (divergence theorem); positive for outward-facing triangles.
    pub volume: f64,
    /// Every edge is shared by exactly two triangles that traverse it in opposite directions, and no
    /// triangle repeats a vertex.
    pub watertight: bool,
}

pub fn surface_stats(positions: &[[f32; 3]], faces: &[[u32; 3]]) -> SurfaceStats {
    let p = |i: u32| positions[i as usize].map(f64::from);
    let (mut area, mut volume) = (0.0, 0.0);
    let mut directed: HashMap<(u32, u32), u32> = HashMap::with_capacity(faces.len() * 3);
    let mut degenerate = false;
    for &[a, b, c] in faces {
        degenerate |= a == b || b == c || c == a;
        let (pa, pb, pc) = (p(a), p(b), p(c));
        let u = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
        let v = [pc[0] - pa[0], pc[1] - pa[1], pc[2] - pa[2]];
        let n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
        area += 0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        volume += (pa[0] * n[0] + pa[1] * n[1] + pa[2] * n[2]) / 6.0;
        for edge in [(a, b), (b, c), (c, a)] {
            *directed.entry(edge).or_insert(0) += 1;
        }
    }
    let watertight = !degenerate
        && !faces.is_empty()
        && directed.iter().all(|(&(a, b), &n)| n == 1 && directed.get(&(b, a)) == Some(&1));
    SurfaceStats { area, volume, watertight }
}
