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
    if let Some(v) = positions.iter().position(|p| !p.is_finite()) {
        return Err(GeometryError::NonFinitePosition(v));
    }
    for (t, tri) in triangles.iter().enumerate() {
        if let Some(&index) = tri.iter().find(|&&i| i as usize >= positions.len()) {
            return Err(GeometryError::IndexOutOfRange { triangle: t, index, vertices: positions.len() });
        }
    }
    Ok(())
}

/// The three corners of triangle `tri`.
#[inline]
pub(crate) fn corners(positions: &[Vec3], tri: [u32; 3]) -> [Vec3; 3] {
    [positions[tri[0] as usize], positions[tri[1] as usize], positions[tri[2] as usize]]
}

/// A small deterministic generator (SplitMix64) for seeded sampling and random poses.
/// Local to geometry until the engine's shared RNG lands; same seed, same stream, on every platform.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [0, 1) as f32 (24 random bits, never rounds up to 1).
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u32 << 24) as f32)
    }
}
