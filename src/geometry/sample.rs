//! Area-weighted random sampling of a triangle surface, with face normals and barycentric
//! interpolation of per-vertex attributes (positions, normals, skin weights) at the samples.
//!
//! Determinism: one `crate::rng::Rng` stream per call, drawn in sample order, so a seed fixes every
//! sample bit for bit. Triangles are picked by inverse CDF over f64 cumulative areas; points inside
//! a triangle use the square-root map, (1 - sqrt(r1), sqrt(r1)(1 - r2), sqrt(r1) r2), uniform in area.

use super::{corners, validate_mesh, GeometryError};
use crate::asset::{Influence, Skin};
use crate::rng::Rng;
use glam::Vec3;

/// Points drawn on a surface; entry `k` of every vector describes sample `k`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SurfaceSamples {
    pub points: Vec<Vec3>,
    /// Unit geometric normals of the sampled triangles (counter-clockwise side).
    pub normals: Vec<Vec3>,
    /// Index of the sampled triangle.
    pub triangles: Vec<u32>,
    /// The sampled triangle's vertex indices.
    pub vertices: Vec<[u32; 3]>,
    /// Weights of those three vertices at the sample point (non-negative, sum 1).
    pub barycentrics: Vec<Vec3>,
}

/// Draws `count` points uniformly by area. Errors on bad indices or positions, and on a mesh
/// without area (nothing to sample).
pub fn sample_surface(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    count: usize,
    seed: u64,
) -> Result<SurfaceSamples, GeometryError> {
    validate_mesh(positions, triangles)?;
    if triangles.is_empty() {
        return Err(GeometryError::EmptyMesh);
    }
    let mut cumulative = Vec::with_capacity(triangles.len());
    let mut total = 0.0f64;
    for &tri in triangles {
        let [a, b, c] = corners(positions, tri);
        total += 0.5 * (b - a).as_dvec3().cross((c - a).as_dvec3()).length();
        cumulative.push(total);
    }
    if !(total > 0.0 && total.is_finite()) {
        return Err(GeometryError::ZeroArea);
    }
    let mut rng = Rng::new(seed);
    let mut samples = SurfaceSamples::default();
    for _ in 0..count {
        let target = rng.uniform_f64() * total;
        // First triangle whose cumulative area exceeds the target: zero-area triangles are never picked.
        let t = cumulative.partition_point(|&c| c <= target).min(triangles.len() - 1);
        let tri = triangles[t];
        let [a, b, c] = corners(positions, tri);
        let s = rng.uniform().sqrt();
        let r2 = rng.uniform();
        let bary = Vec3::new(1.0 - s, s * (1.0 - r2), s * r2);
        samples.points.push(bary.x * a + bary.y * b + bary.z * c);
        samples.normals.push((b - a).cross(c - a).normalize_or_zero());
        samples.triangles.push(t as u32);
        samples.vertices.push(tri);
        samples.barycentrics.push(bary);
    }
    Ok(samples)
}

impl SurfaceSamples {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Blends a per-vertex attribute at every sample. `values` must cover every vertex index used.
    pub fn interpolate_vec3(&self, values: &[Vec3]) -> Vec<Vec3> {
        self.vertices
            .iter()
            .zip(&self.barycentrics)
            .map(|(v, b)| {
                b.x * values[v[0] as usize] + b.y * values[v[1] as usize] + b.z * values[v[2] as usize]
            })
            .collect()
    }

    /// Skin weights at every sample: the corners' influences blended barycentrically, merged per
    /// joint, sorted by joint index and renormalised to sum 1. Errors if the skin is shorter than
    /// the sampled mesh's vertex range.
    pub fn interpolate_skin(&self, skin: &Skin) -> Result<Vec<Vec<Influence>>, GeometryError> {
        let mut out = Vec::with_capacity(self.len());
        for (v, b) in self.vertices.iter().zip(&self.barycentrics) {
            let mut merged: Vec<Influence> = Vec::with_capacity(8);
            for (corner, weight) in v.iter().zip(b.to_array()) {
                let influences =
                    skin.influences.get(*corner as usize).ok_or(GeometryError::SkinSizeMismatch {
                        skin: skin.influences.len(),
                        mesh: *corner as usize + 1,
                    })?;
                for inf in influences {
                    let w = weight * inf.weight.max(0.0);
                    match merged.iter_mut().find(|m| m.joint == inf.joint) {
                        Some(m) => m.weight += w,
                        None => merged.push(Influence { joint: inf.joint, weight: w }),
                    }
                }
            }
            merged.retain(|m| m.weight > 0.0);
            merged.sort_by_key(|m| m.joint);
            let sum: f32 = merged.iter().map(|m| m.weight).sum();
            for m in &mut merged {
                m.weight /= sum;
            }
            out.push(merged);
        }
        Ok(out)
    }
}
