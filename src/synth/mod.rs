//! Procedural rigged creatures: seeded training data in many families (Rigel's own; no source assets).
//!
//! Each sample: a named skeleton built by its family's recipe with random proportions, joint counts and
//! rest pose (T, A or relaxed for limbs), a body from the smooth union of tapered capsules and ellipsoids
//! along the bones ([`implicit`]), meshed by marching cubes ([`marching_cubes`]), normalised into the frame
//! of [`crate::rig`] (+Y up, facing +Z, left side on +X, longest side 1), and skinned by bone heat
//! ([`crate::rig::heat`]) with the mesh BVH for visibility. A seed fixes every bit: sample `i` of family `f`
//! draws from its own [`Rng`] stream, split from the run seed by family and index.

pub mod families;
pub mod implicit;
pub mod marching_cubes;

use crate::asset::{Joint, Mesh, RiggedAsset, Skeleton};
use crate::geometry::{Bvh, GeometryError};
use crate::rig::heat::{bone_heat, HeatError, HeatOptions};
use crate::rng::Rng;
pub use families::Family;
use glam::{Mat4, Vec3};
use implicit::{mesh_union, Primitive};

/// Why a creature could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("the body mesh is empty")]
    EmptyMesh,
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    #[error(transparent)]
    Heat(#[from] HeatError),
}

/// Rest pose of the limbs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Pose {
    T,
    A,
    Relaxed,
}

/// Generation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthOptions {
    /// Marching-cubes cells along the longest side.
    pub resolution: usize,
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions { resolution: 64 }
    }
}

/// A generated creature and what it is.
#[derive(Debug, Clone)]
pub struct Creature {
    pub asset: RiggedAsset,
    pub family: Family,
    pub pose: Pose,
}

/// Collects joints and body parts while a family recipe runs.
pub struct Builder {
    pub rng: Rng,
    joints: Vec<Joint>,
    parts: Vec<Primitive>,
}

impl Builder {
    pub fn new(seed: u64) -> Self {
        Builder { rng: Rng::new(seed), joints: Vec::new(), parts: Vec::new() }
    }

    /// A uniform draw in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        self.rng.uniform_range(lo, hi)
    }

    /// A uniform integer in [lo, hi].
    pub fn count(&mut self, lo: usize, hi: usize) -> usize {
        lo + self.rng.below((hi - lo + 1) as u64) as usize
    }

    pub fn chance(&mut self, p: f32) -> bool {
        self.rng.uniform() < p
    }

    pub fn joint(&mut self, name: &str, parent: Option<usize>, position: Vec3) -> usize {
        self.joints.push(Joint {
            name: name.to_string(),
            parent,
            rest_position: position,
            rest_rotation: None,
            tail: None,
        });
        self.joints.len() - 1
    }

    pub fn position(&self, joint: usize) -> Vec3 {
        self.joints[joint].rest_position
    }

    /// Joints `names[k]` at `points[k]` in a chain under `parent`, with a tapered capsule along each
    /// segment (radius `radii[k]` at point k) and one from the parent when `from_parent`. Returns the ids.
    pub fn chain(
        &mut self,
        names: &[String],
        parent: usize,
        points: &[Vec3],
        radii: &[f32],
        from_parent: bool,
    ) -> Vec<usize> {
        let mut ids = Vec::with_capacity(names.len());
        let mut previous = parent;
        for (k, name) in names.iter().enumerate() {
            let id = self.joint(name, Some(previous), points[k]);
            if k > 0 {
                self.capsule(points[k - 1], points[k], radii[k - 1], radii[k]);
            } else if from_parent {
                let p = self.position(parent);
                self.capsule(p, points[0], radii[0], radii[0]);
            }
            ids.push(id);
            previous = id;
        }
        ids
    }

    pub fn capsule(&mut self, a: Vec3, b: Vec3, ra: f32, rb: f32) {
        self.parts.push(Primitive::Capsule { a, b, ra, rb });
    }

    pub fn ellipsoid(&mut self, centre: Vec3, radii: Vec3) {
        self.parts.push(Primitive::Ellipsoid { centre, radii });
    }

    /// Meshes the body, normalises everything into the rig frame and skins it.
    fn finish(self, options: &SynthOptions) -> Result<RiggedAsset, SynthError> {
        let scale = self.parts.iter().fold(0.0f32, |m, p| match *p {
            Primitive::Capsule { ra, rb, .. } => m.max(ra).max(rb),
            Primitive::Ellipsoid { radii, .. } => m.max(radii.max_element()),
        });
        let (positions, triangles) = mesh_union(&self.parts, 0.15 * scale.max(1e-3), options.resolution);
        if triangles.is_empty() {
            return Err(SynthError::EmptyMesh);
        }
        let mesh = Mesh { positions, triangles, ..Default::default() };
        let mut asset = RiggedAsset::from_mesh(mesh);
        asset.skeleton = Some(Skeleton { joints: self.joints });
        asset.normalize();
        asset.to_source = Mat4::IDENTITY; // the file is written in the rig frame
        let bvh = Bvh::build(&asset.mesh.positions, &asset.mesh.triangles)?;
        let skeleton = asset.skeleton.as_ref().expect("set above");
        let (skin, _) = bone_heat(&asset.mesh, skeleton, &bvh, &HeatOptions::default())?;
        asset.skin = Some(skin);
        Ok(asset)
    }
}

/// Mirrors a point to the character's right side (x -> -x).
pub fn mirror(p: Vec3) -> Vec3 {
    Vec3::new(-p.x, p.y, p.z)
}

/// Seed of sample `index` of `family` under the run seed `seed`.
pub fn sample_seed(seed: u64, family: Family, index: u64) -> u64 {
    Rng::new(seed).split(family as u64).split(index).next_u64()
}

/// Generates one creature of `family` from `seed`.
pub fn generate(family: Family, seed: u64, options: &SynthOptions) -> Result<Creature, SynthError> {
    let mut builder = Builder::new(seed);
    let pose = match builder.count(0, 2) {
        0 => Pose::T,
        1 => Pose::A,
        _ => Pose::Relaxed,
    };
    family.build(&mut builder, pose);
    Ok(Creature { asset: builder.finish(options)?, family, pose })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_family_makes_a_valid_named_rig_deterministically() {
        let options = SynthOptions { resolution: 32 };
        for family in Family::ALL {
            let a = generate(family, 3, &options).unwrap();
            let skeleton = a.asset.skeleton.as_ref().unwrap();
            assert_eq!(skeleton.roots().len(), 1, "{family:?}");
            assert!(skeleton.joints.len() >= 5, "{family:?}");
            let mut names: Vec<&str> = skeleton.joints.iter().map(|j| j.name.as_str()).collect();
            names.sort();
            names.dedup();
            assert_eq!(names.len(), skeleton.joints.len(), "{family:?} has duplicate joint names");
            let (lo, hi) = a.asset.bounds().unwrap();
            assert!(((hi - lo).max_element() - 1.0).abs() < 1e-4);
            let skin = a.asset.skin.as_ref().unwrap();
            assert_eq!(skin.influences.len(), a.asset.mesh.positions.len());
            for row in &skin.influences {
                assert!((row.iter().map(|i| i.weight).sum::<f32>() - 1.0).abs() < 1e-5);
            }
            let again = generate(family, 3, &options).unwrap();
            assert_eq!(again.asset, a.asset, "{family:?} is not deterministic");
        }
    }
}
