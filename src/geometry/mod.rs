//! Geometry on triangle meshes: BVH queries, surface sampling, voxelisation, bone rasterisation,
//! mesh clean-up and posing (forward kinematics + linear blend skinning).
//!
//! Conventions: positions are `Vec3` in the asset's frame (+Y up, see `asset`); triangles are
//! `[u32; 3]` indices, counter-clockwise seen from outside. Voxel grids follow TRELLIS: the cube
//! [-0.5, 0.5]^3 split into R^3 voxels, voxel `i` centred at (i + 0.5)/R - 0.5, coordinates sorted
//! x-major (x, then y, then z).

pub mod bvh;
pub mod clean;
pub mod pose;
pub mod sample;
pub mod voxel;

pub use bvh::{Bvh, ClosestPoint, RayHit};
pub use clean::{clean_mesh, CleanReport, CleanedMesh};
pub use sample::{sample_surface, SurfaceSamples};
pub use voxel::{rasterize_bones, rasterize_segment, skeleton_bones, voxelize_surface, BoneVoxel};

use glam::Vec3;

/// Errors for geometry built from user data.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    #[error("mesh has no triangles")]
    EmptyMesh,
    #[error("triangle {triangle} refers to vertex {index}, but the mesh has {vertices} vertices")]
    IndexOutOfRange { triangle: usize, index: u32, vertices: usize },
    #[error("vertex {0} has a NaN or infinite coordinate")]
    NonFinitePosition(usize),
    #[error("bone {0} has a NaN or infinite endpoint")]
    NonFiniteBone(usize),
    #[error("merge tolerance must be finite and non-negative, got {0}")]
    BadTolerance(f32),
    #[error("mesh has zero surface area")]
    ZeroArea,
    #[error("voxel resolution must be between 1 and {max}, got {got}")]
    BadResolution { got: u32, max: u32 },
    #[error("skin has {skin} vertices but the mesh has {mesh}")]
    SkinSizeMismatch { skin: usize, mesh: usize },
    #[error("vertex {vertex} is weighted to joint {joint}, but the skeleton has {joints} joints")]
    JointOutOfRange { vertex: usize, joint: u32, joints: usize },
    #[error("pose has {pose} rotations but the skeleton has {joints} joints")]
    PoseSizeMismatch { pose: usize, joints: usize },
    #[error("joint hierarchy has a cycle through joint {0}")]
    CyclicHierarchy(usize),
    #[error("joint {joint} has parent {parent}, which does not exist")]
    ParentOutOfRange { joint: usize, parent: usize },
}

/// Checks that every position is finite and every index is in range; errors name the first offender.
pub fn validate_mesh(positions: &[Vec3], triangles: &[[u32; 3]]) -> Result<(), GeometryError> {
    // Branch-free scans first (they vectorise; views of large meshes call this per render), then the
    // search for the culprit only when there is one.
    let all_finite = positions.iter().fold(true, |finite, p| finite & p.is_finite());
    if !all_finite {
        let v = positions.iter().position(|p| !p.is_finite()).unwrap_or_default();
        return Err(GeometryError::NonFinitePosition(v));
    }
    if rigel_kernels::raster::indices_below(triangles, positions.len()) {
        return Ok(());
    }
    for (t, tri) in triangles.iter().enumerate() {
        if let Some(&index) = tri.iter().find(|&&i| i as usize >= positions.len()) {
            return Err(GeometryError::IndexOutOfRange { triangle: t, index, vertices: positions.len() });
        }
    }
    Ok(())
}

/// Area-weighted vertex normals of the counter-clockwise faces (unit; zero for a vertex of no triangle
/// with area): the geometric normals surface samples carry, at the vertices.
pub fn vertex_normals(positions: &[Vec3], triangles: &[[u32; 3]]) -> Vec<Vec3> {
    let mut sums = vec![Vec3::ZERO; positions.len()];
    for &tri in triangles {
        let [a, b, c] = corners(positions, tri);
        let area_normal = (b - a).cross(c - a);
        for i in tri {
            sums[i as usize] += area_normal;
        }
    }
    sums.into_iter().map(Vec3::normalize_or_zero).collect()
}

/// The three corners of triangle `tri`.
#[inline]
pub(crate) fn corners(positions: &[Vec3], tri: [u32; 3]) -> [Vec3; 3] {
    [positions[tri[0] as usize], positions[tri[1] as usize], positions[tri[2] as usize]]
}

/// A closed UV sphere with counter-clockwise faces seen from outside: `2 + (stacks - 1) * slices`
/// vertices, `2 * slices * (stacks - 1)` triangles (test and benchmark input with known geometry).
/// `stacks` below 2 and `slices` below 3 are raised to those.
pub fn uv_sphere(centre: Vec3, radius: f32, stacks: u32, slices: u32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let (stacks, slices) = (stacks.max(2), slices.max(3));
    let mut positions = vec![centre + Vec3::Y * radius];
    for i in 1..stacks {
        let theta = std::f32::consts::PI * i as f32 / stacks as f32;
        for j in 0..slices {
            let phi = std::f32::consts::TAU * j as f32 / slices as f32;
            let dir = Vec3::new(theta.sin() * phi.cos(), theta.cos(), -theta.sin() * phi.sin());
            positions.push(centre + dir * radius);
        }
    }
    positions.push(centre - Vec3::Y * radius);
    let ring = |i: u32, j: u32| 1 + (i - 1) * slices + j % slices;
    let bottom = positions.len() as u32 - 1;
    let mut triangles = Vec::new();
    for j in 0..slices {
        triangles.push([0, ring(1, j), ring(1, j + 1)]);
        triangles.push([bottom, ring(stacks - 1, j + 1), ring(stacks - 1, j)]);
    }
    for i in 1..stacks - 1 {
        for j in 0..slices {
            let (a, b, c, d) = (ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1));
            triangles.push([a, c, d]);
            triangles.push([a, d, b]);
        }
    }
    (positions, triangles)
}
