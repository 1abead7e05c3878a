//! Bone-heat skinning (Baran and Popovic 2007, "Automatic rigging and animation of 3D characters"): the
//! classical baseline every learned skinning result is compared with, and Rigel's skin-only mode.
//!
//! For every joint j, solve (-L + H) w_j = H p_j on the mesh, where L is the cotangent Laplacian, H is the
//! diagonal heat H_i = 1 / d_i^2 with d_i the distance from vertex i to its nearest *visible* bone, and
//! p_j(i) = 1 when joint j owns that bone. Multiplying by the vertex areas A (the Laplacian's mass matrix)
//! makes the system symmetric positive definite: (-L_c + A H) w_j = A H p_j, solved per joint by
//! Jacobi-preconditioned CG ([`super::sparse`]), joints in parallel, each solve sequential, so results do
//! not depend on the thread count. Since L_c 1 = 0 the weights of a vertex sum to 1 before pruning.
//!
//! Conventions and choices:
//! - Joint j's bones are the segments from its head to each child's head; a leaf's bone runs from its head
//!   to [`Skeleton::leaf_tail`] (its tail, else its parent's bone continued by the same length), a lone root
//!   is the point at its head. A leaf without a tail must not be a point: that point is also the end of its
//!   parent's bone, the parent wins the tie, and the leaf would get no weight (glTF leaves, which carry no
//!   tails, all did). Joint j's weights move with joint j (glTF skin convention).
//! - Cotangents are clamped to [0, [`MAX_COTANGENT`]], so the system is an M-matrix and weights stay
//!   non-negative (the maximum principle), at a small accuracy cost on obtuse triangles.
//! - Visibility: a vertex sees a bone when the segment from the vertex (nudged inwards along the segment) to
//!   the bone's closest point hits no triangle ([`Visibility`]; the mesh BVH implements it).
//! - Fallbacks: a connected component (of the mesh graph) in which no vertex sees any bone, and a vertex in no
//!   triangle, use the nearest bone regardless of visibility; so non-manifold, disconnected or open meshes
//!   always get weights. Degenerate triangles add nothing.
//! - A joint that is no vertex's nearest visible bone gets no weight at all (its system has a zero right
//!   side): bones much shorter than the mesh's edges can end so (the synth quadruped's 0.017-long tail
//!   bones at marching-cubes resolution 32); the skinning pipeline reports such joints by name.
//! - Output: per vertex the `max_influences` largest weights at or above `min_weight`, renormalised to sum
//!   to 1; non-negative and never NaN.

use super::sparse::{conjugate_gradient, CsrMatrix};
use crate::asset::{Influence, Mesh, Skeleton, Skin};
use crate::geometry::Bvh;
use glam::Vec3;
use rayon::prelude::*;

/// Upper clamp of cotangent weights (guards nearly degenerate triangles).
pub const MAX_COTANGENT: f64 = 1e3;

/// Line-of-sight queries against the mesh being skinned.
pub trait Visibility: Sync {
    /// True when the open segment from `from` to `to` crosses no surface.
    fn segment_is_clear(&self, from: Vec3, to: Vec3) -> bool;
}

/// The mesh's own BVH: a segment is clear when no triangle meets it.
impl Visibility for Bvh {
    fn segment_is_clear(&self, from: Vec3, to: Vec3) -> bool {
        !self.ray_any_hit(from, to - from, 1.0)
    }
}

/// Visibility that ignores occlusion: plain nearest-bone heat (for tests and for point-like meshes).
pub struct EverythingVisible;

impl Visibility for EverythingVisible {
    fn segment_is_clear(&self, _from: Vec3, _to: Vec3) -> bool {
        true
    }
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeatOptions {
    /// Influences kept per vertex (glTF's JOINTS_0 holds 4).
    pub max_influences: usize,
    /// Weights below this are dropped before renormalising.
    pub min_weight: f32,
    pub relative_tolerance: f64,
    pub max_iterations: usize,
}

impl Default for HeatOptions {
    fn default() -> Self {
        HeatOptions { max_influences: 4, min_weight: 0.01, relative_tolerance: 1e-6, max_iterations: 5000 }
    }
}

/// Why bone heat cannot run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HeatError {
    #[error("the skeleton has no joints")]
    NoJoints,
    #[error("the mesh has no vertices")]
    NoVertices,
    #[error("triangle {triangle} refers to vertex {vertex}, but the mesh has {vertices} vertices")]
    BadTriangle { triangle: usize, vertex: u32, vertices: usize },
    #[error("the mesh or skeleton has a non-finite coordinate")]
    NonFinite,
}

/// Per-solve diagnostics (all zero for weights that did not come from a heat solve).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HeatReport {
    /// CG iterations per joint (0 for joints that own no bone vertex at all).
    pub iterations: Vec<usize>,
    /// Joints whose solve stopped before the tolerance.
    pub unconverged: usize,
    /// Vertices that saw no bone and fell back to the nearest one.
    pub fallback_vertices: usize,
}

/// Distance from `p` to segment `[a, b]` and the closest point on it.
fn closest_on_segment(p: Vec3, a: Vec3, b: Vec3) -> (f32, Vec3) {
    let ab = b - a;
    let len2 = ab.length_squared();
    let t = if len2 > 0.0 { ((p - a).dot(ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    let q = a + ab * t;
    (p.distance(q), q)
}

/// The segments owned by each joint (see the module docs).
pub fn joint_bones(skeleton: &Skeleton) -> Vec<Vec<(Vec3, Vec3)>> {
    let children = skeleton.children();
    skeleton
        .joints
        .iter()
        .enumerate()
        .map(|(j, joint)| {
            let head = joint.rest_position;
            if children[j].is_empty() {
                vec![(head, skeleton.leaf_tail(j).unwrap_or(head))]
            } else {
                children[j].iter().map(|&c| (head, skeleton.joints[c].rest_position)).collect()
            }
        })
        .collect()
}

/// Cotangent stiffness triplets (-L_c, positive definite part) and the barycentric vertex areas.
fn cotangent_system(mesh: &Mesh) -> (Vec<(usize, usize, f64)>, Vec<f64>) {
    let n = mesh.positions.len();
    let mut triplets = Vec::with_capacity(mesh.triangles.len() * 12);
    let mut area = vec![0.0f64; n];
    for tri in &mesh.triangles {
        let idx = tri.map(|v| v as usize);
        let p = idx.map(|v| mesh.positions[v].as_dvec3());
        let double_area = (p[1] - p[0]).cross(p[2] - p[0]).length();
        if double_area.is_nan() || double_area <= 1e-20 {
            continue;
        }
        for k in 0..3 {
            area[idx[k]] += double_area / 6.0;
            // The angle at corner k is opposite the edge (k+1, k+2).
            let (i, j) = (idx[(k + 1) % 3], idx[(k + 2) % 3]);
            let (u, v) = (p[(k + 1) % 3] - p[k], p[(k + 2) % 3] - p[k]);
            let cot = (u.dot(v) / double_area).clamp(0.0, MAX_COTANGENT);
            let w = 0.5 * cot;
            if w > 0.0 && i != j {
                triplets.extend([(i, j, -w), (j, i, -w), (i, i, w), (j, j, w)]);
            }
        }
    }
    (triplets, area)
}

/// Connected components of the vertex graph given by the stiffness triplets (union-find, smallest-index
/// representative).
fn components(n: usize, triplets: &[(usize, usize, f64)]) -> Vec<usize> {
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    for &(i, j, _) in triplets {
        let (a, b) = (find(&mut parent, i), find(&mut parent, j));
        if a != b {
            parent[a.max(b)] = a.min(b);
        }
    }
    (0..n).map(|v| find(&mut parent, v)).collect()
}

/// Per vertex: the nearest visible joint with its distance (if any is visible), and the nearest overall.
type NearestBones = (Option<(usize, f32)>, (usize, f32));

/// Bone-heat skin weights for `mesh` bound to `skeleton` (see the module docs).
pub fn bone_heat(
    mesh: &Mesh,
    skeleton: &Skeleton,
    visibility: &dyn Visibility,
    options: &HeatOptions,
) -> Result<(Skin, HeatReport), HeatError> {
    let n = mesh.positions.len();
    let joints = skeleton.joints.len();
    if joints == 0 {
        return Err(HeatError::NoJoints);
    }
    if n == 0 {
        return Err(HeatError::NoVertices);
    }
    for (t, tri) in mesh.triangles.iter().enumerate() {
        if let Some(&vertex) = tri.iter().find(|&&v| v as usize >= n) {
            return Err(HeatError::BadTriangle { triangle: t, vertex, vertices: n });
        }
    }
    if !mesh.positions.iter().all(|p| p.is_finite())
        || !skeleton
            .joints
            .iter()
            .all(|j| j.rest_position.is_finite() && j.tail.is_none_or(|t| t.is_finite()))
    {
        return Err(HeatError::NonFinite);
    }
    let bones = joint_bones(skeleton);
    let (lo, hi) =
        mesh.positions.iter().fold((mesh.positions[0], mesh.positions[0]), |(l, h), &p| (l.min(p), h.max(p)));
    let scale = (hi - lo).length().max(1e-6);
    // Distances below this are floored, so a vertex on a bone gets a large but finite heat.
    let min_distance = 1e-3 * scale;
    let nudge = 1e-4 * scale;

    // Per vertex: joints sorted by distance to their nearest bone point; the nearest visible one wins.
    let nearest: Vec<NearestBones> = mesh
        .positions
        .par_iter()
        .map(|&v| {
            let mut by_distance: Vec<(f32, usize, Vec3)> = bones
                .iter()
                .enumerate()
                .map(|(j, segments)| {
                    let (d, q) = segments
                        .iter()
                        .map(|&(a, b)| closest_on_segment(v, a, b))
                        .fold((f32::INFINITY, v), |best, c| if c.0 < best.0 { c } else { best });
                    (d, j, q)
                })
                .collect();
            by_distance.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let overall = (by_distance[0].1, by_distance[0].0);
            let visible = by_distance
                .iter()
                .find(|&&(d, _, q)| d <= nudge || visibility.segment_is_clear(v + (q - v) * (nudge / d), q));
            (visible.map(|&(d, j, _)| (j, d)), overall)
        })
        .collect();

    let (mut triplets, mut area) = cotangent_system(mesh);
    let component = components(n, &triplets);
    let mut component_sees_a_bone = vec![false; n];
    for v in 0..n {
        if nearest[v].0.is_some() {
            component_sees_a_bone[component[v]] = true;
        }
    }
    let mean_area = area.iter().sum::<f64>() / n as f64;
    let area_floor = if mean_area > 0.0 { mean_area } else { 1.0 };
    let mut fallback_vertices = 0;
    let mut owner = vec![0usize; n];
    let mut heat_mass = vec![0.0f64; n];
    for v in 0..n {
        let (visible, overall) = nearest[v];
        let (joint, distance) = match visible {
            Some(hit) => hit,
            None if !component_sees_a_bone[component[v]] => {
                fallback_vertices += 1;
                overall
            }
            None => {
                owner[v] = usize::MAX; // heat 0: this vertex is carried by its neighbours
                continue;
            }
        };
        if area[v] == 0.0 {
            area[v] = area_floor; // a vertex in no triangle: w = p, its nearest bone
        }
        let d = (distance as f64).max(min_distance as f64);
        owner[v] = joint;
        heat_mass[v] = area[v] / (d * d);
    }
    triplets.extend(heat_mass.iter().enumerate().map(|(v, &h)| (v, v, h)));
    let system = CsrMatrix::from_triplets(n, triplets);

    let solves: Vec<(Vec<f64>, usize, bool)> = (0..joints)
        .into_par_iter()
        .map(|j| {
            let rhs: Vec<f64> = (0..n).map(|v| if owner[v] == j { heat_mass[v] } else { 0.0 }).collect();
            let mut w = vec![0.0; n];
            let report =
                conjugate_gradient(&system, &rhs, &mut w, options.relative_tolerance, options.max_iterations);
            (w, report.iterations, report.converged)
        })
        .collect();

    let influences = (0..n)
        .map(|v| {
            let mut row: Vec<Influence> = (0..joints)
                .filter_map(|j| {
                    let w = solves[j].0[v];
                    (w.is_finite() && w >= options.min_weight as f64)
                        .then_some(Influence { joint: j as u32, weight: w as f32 })
                })
                .collect();
            row.sort_by(|a, b| b.weight.total_cmp(&a.weight).then(a.joint.cmp(&b.joint)));
            row.truncate(options.max_influences.max(1));
            let total: f32 = row.iter().map(|i| i.weight).sum();
            if row.is_empty() || total.is_nan() || total <= 0.0 {
                let joint = if owner[v] < joints { owner[v] } else { nearest[v].1 .0 };
                return vec![Influence { joint: joint as u32, weight: 1.0 }];
            }
            row.iter_mut().for_each(|i| i.weight /= total);
            row
        })
        .collect();
    let report = HeatReport {
        iterations: solves.iter().map(|s| s.1).collect(),
        unconverged: solves.iter().filter(|s| !s.2).count(),
        fallback_vertices,
    };
    Ok((Skin { influences }, report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::asset::Joint;

    /// A closed cylinder along +Y (radius 0.1, height 1), `rings` x `segments` vertices plus two caps.
    fn cylinder(rings: usize, segments: usize) -> Mesh {
        let mut positions = Vec::new();
        for r in 0..rings {
            let y = r as f32 / (rings - 1) as f32 - 0.5;
            for s in 0..segments {
                let a = s as f32 / segments as f32 * std::f32::consts::TAU;
                positions.push(Vec3::new(0.1 * a.cos(), y, 0.1 * a.sin()));
            }
        }
        let (bottom, top) = (positions.len() as u32, positions.len() as u32 + 1);
        positions.push(Vec3::new(0.0, -0.5, 0.0));
        positions.push(Vec3::new(0.0, 0.5, 0.0));
        let mut triangles = Vec::new();
        let at = |r: usize, s: usize| (r * segments + s % segments) as u32;
        for r in 0..rings - 1 {
            for s in 0..segments {
                triangles.push([at(r, s), at(r + 1, s), at(r, s + 1)]);
                triangles.push([at(r, s + 1), at(r + 1, s), at(r + 1, s + 1)]);
            }
        }
        for s in 0..segments {
            triangles.push([bottom, at(0, s), at(0, s + 1)]);
            triangles.push([top, at(rings - 1, s + 1), at(rings - 1, s)]);
        }
        Mesh { positions, triangles, ..Default::default() }
    }

    fn chain() -> Skeleton {
        let joint = |parent, y: f32| Joint {
            name: String::new(),
            parent,
            rest_position: Vec3::new(0.0, y, 0.0),
            rest_rotation: None,
            tail: None,
        };
        Skeleton { joints: vec![joint(None, -0.5), joint(Some(0), 0.0), joint(Some(1), 0.5)] }
    }

    fn check_valid(skin: &Skin, vertices: usize) {
        assert_eq!(skin.influences.len(), vertices);
        for row in &skin.influences {
            assert!(!row.is_empty() && row.len() <= 4);
            assert!(row.iter().all(|i| i.weight.is_finite() && i.weight >= 0.0));
            assert!((row.iter().map(|i| i.weight).sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }

    fn weight(skin: &Skin, v: usize, j: u32) -> f32 {
        skin.influences[v].iter().find(|i| i.joint == j).map_or(0.0, |i| i.weight)
    }

    #[test]
    fn cylinder_weights_blend_smoothly_between_two_bones() {
        let mesh = cylinder(41, 16);
        let (skin, report) = bone_heat(&mesh, &chain(), &EverythingVisible, &HeatOptions::default()).unwrap();
        check_valid(&skin, mesh.positions.len());
        assert_eq!(report.unconverged, 0);
        // Joint 0 owns the lower bone, joint 1 the upper one; joint 2 is a point at the top.
        let lower = 5 * 16; // ring 5, y = -0.375
        let upper = 35 * 16; // ring 35, y = 0.375
        let middle = 20 * 16; // y = 0
        assert!(weight(&skin, lower, 0) > 0.9, "{:?}", skin.influences[lower]);
        assert!(weight(&skin, upper, 1) > 0.8, "{:?}", skin.influences[upper]);
        let (a, b) = (weight(&skin, middle, 0), weight(&skin, middle, 1));
        assert!((a - 0.5).abs() < 0.15 && (b - 0.5).abs() < 0.15, "{:?}", skin.influences[middle]);
        // Monotone along the cylinder: joint 0's weight falls from bottom to top.
        let column: Vec<f32> = (0..41).map(|r| weight(&skin, r * 16, 0)).collect();
        assert!(column.windows(2).all(|w| w[1] <= w[0] + 1e-4), "{column:?}");
    }

    #[test]
    fn a_leaf_without_a_tail_gets_the_mesh_beyond_its_head() {
        // The leaf sits inside the cylinder (y = 0.25, top at 0.5). As a point it tied with the end of its
        // parent's bone for every vertex above it, lost the tie and got no weight.
        let mesh = cylinder(41, 16);
        let mut skeleton = chain();
        skeleton.joints[2].rest_position.y = 0.25;
        let (skin, _) = bone_heat(&mesh, &skeleton, &EverythingVisible, &HeatOptions::default()).unwrap();
        check_valid(&skin, mesh.positions.len());
        let top = 40 * 16; // ring 40, y = 0.5
        assert!(weight(&skin, top, 2) > 0.8, "{:?}", skin.influences[top]);
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let mesh = cylinder(21, 12);
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                bone_heat(&mesh, &chain(), &EverythingVisible, &HeatOptions::default()).unwrap().0
            })
        };
        assert_eq!(run(1), run(2));
    }

    /// A blocked line of sight moves a vertex to a farther bone; no bone visible at all falls back.
    #[test]
    fn occluded_bones_are_skipped_and_blind_components_fall_back() {
        struct Wall;
        impl Visibility for Wall {
            fn segment_is_clear(&self, from: Vec3, to: Vec3) -> bool {
                // Nothing below y = 0 sees anything below y = 0.
                !(from.y < 0.0 && to.y < 0.0)
            }
        }
        let mesh = cylinder(21, 12);
        let (skin, _) = bone_heat(&mesh, &chain(), &Wall, &HeatOptions::default()).unwrap();
        check_valid(&skin, mesh.positions.len());
        assert!(weight(&skin, 2 * 12, 0) < 0.5);
        struct Blind;
        impl Visibility for Blind {
            fn segment_is_clear(&self, _: Vec3, _: Vec3) -> bool {
                false
            }
        }
        let mut off_surface = chain(); // no vertex lies on a bone, so none counts as seeing one
        off_surface.joints.iter_mut().for_each(|j| j.rest_position.x += 0.05);
        let (skin, report) = bone_heat(&mesh, &off_surface, &Blind, &HeatOptions::default()).unwrap();
        check_valid(&skin, mesh.positions.len());
        assert_eq!(report.fallback_vertices, mesh.positions.len());
    }

    /// Disconnected parts, a vertex in no triangle and a degenerate triangle all get valid weights.
    #[test]
    fn awkward_meshes_get_valid_weights() {
        let mut mesh = cylinder(11, 8);
        let offset = mesh.positions.len() as u32;
        let other = cylinder(5, 6);
        mesh.positions.extend(other.positions.iter().map(|&p| p * 0.3 + Vec3::new(0.3, 0.2, 0.0)));
        mesh.triangles.extend(other.triangles.iter().map(|t| t.map(|v| v + offset)));
        mesh.positions.push(Vec3::new(0.0, -0.6, 0.05)); // loose vertex, nearest to joint 0
        let loose = mesh.positions.len() as u32 - 1;
        mesh.triangles.push([0, 0, 1]); // degenerate
        let (skin, _) = bone_heat(&mesh, &chain(), &EverythingVisible, &HeatOptions::default()).unwrap();
        check_valid(&skin, mesh.positions.len());
        assert_eq!(skin.influences[loose as usize][0].joint, 0);
        mesh.triangles.push([0, 1, 9999]);
        assert!(matches!(
            bone_heat(&mesh, &chain(), &EverythingVisible, &HeatOptions::default()),
            Err(HeatError::BadTriangle { .. })
        ));
    }
}
