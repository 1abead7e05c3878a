//! The rigged-asset data model every part of Rigel reads and writes.
//!
//! Frame: glTF's right-handed, +Y-up frame. Importers return assets in the file's own units with node
//! transforms baked into the bind pose; [`RiggedAsset::normalize`] moves an asset into the TRELLIS frame
//! (longest bounding-box side = 1, centred in [-0.5, 0.5]^3) and keeps the inverse in `to_source`, so
//! results are written back in the user's units and placement. Animation clips ([`Animation`]) target joints
//! by index and follow the asset through [`RiggedAsset::transform`] and the deform-skeleton reduction.

use glam::{Mat4, Quat, Vec2, Vec3, Vec4};

mod accessor;
mod animation;
pub mod container;
mod deform;
mod error;
pub mod fuzzing;
mod gltf_export;
mod gltf_import;
mod io;
pub mod obj;
pub mod rignet;
pub mod sanity;

pub use animation::{Animation, Channel, Interpolation, Property, Similarity};
pub use error::AssetError;
pub use gltf_export::{to_glb, to_gltf};
pub use io::{
    load, load_glb_bytes, load_gltf_bytes, load_with, output_format, save, save_commit, write_atomic,
    Content, ExportOptions, Format, ImportOptions, Imported,
};
pub use sanity::Limits;

/// A triangle mesh. Optional attributes are empty vectors when absent, else one entry per vertex.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    /// Linear RGBA vertex colours.
    pub colors: Vec<Vec4>,
    /// Counter-clockwise front faces, indices into `positions`.
    pub triangles: Vec<[u32; 3]>,
    pub base_color_texture: Option<image::RgbaImage>,
}

/// One joint of a skeleton, in the asset's (model) space at rest.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    pub name: String,
    /// Index of the parent joint; `None` for a root. Parents need not precede children.
    pub parent: Option<usize>,
    /// Joint head position in model space.
    pub rest_position: Vec3,
    /// Model-space rest orientation, when the source defines one (glTF node rotations do).
    pub rest_rotation: Option<Quat>,
    /// Bone tail in model space, when the source defines one (leaf joints have no child to point to).
    pub tail: Option<Vec3>,
}

/// A joint hierarchy: a forest in general, a single tree for exportable rigs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Skeleton {
    pub joints: Vec<Joint>,
}

/// One joint's weight on a vertex.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Influence {
    pub joint: u32,
    pub weight: f32,
}

/// Per-vertex sparse skinning weights: `influences[v]` lists the joints moving vertex `v`.
/// A valid skin has non-negative weights summing to 1 for every vertex.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Skin {
    pub influences: Vec<Vec<Influence>>,
}

/// A mesh with its optional rig, plus the transform from the asset's current space to the source file's.
#[derive(Clone, Debug, PartialEq)]
pub struct RiggedAsset {
    pub mesh: Mesh,
    pub skeleton: Option<Skeleton>,
    pub skin: Option<Skin>,
    /// Clips driving the skeleton's joints (empty without a skeleton).
    pub animations: Vec<Animation>,
    /// Maps positions of this asset to the space of the file it came from (identity right after import).
    pub to_source: Mat4,
}

impl Joint {
    /// The rest orientation, identity when missing or degenerate (as the exporter writes it).
    pub fn rest_orientation(&self) -> Quat {
        self.rest_rotation
            .filter(|q| q.is_finite() && q.length() > 1e-6)
            .map_or(Quat::IDENTITY, Quat::normalize)
    }

    /// The joint's model-space rest frame: its head position and rest orientation, no scale.
    pub fn rest_frame(&self) -> Mat4 {
        Mat4::from_rotation_translation(self.rest_orientation(), self.rest_position)
    }
}

impl Skeleton {
    /// Indices of joints without a parent.
    pub fn roots(&self) -> Vec<usize> {
        (0..self.joints.len()).filter(|&j| self.joints[j].parent.is_none()).collect()
    }

    /// Where leaf joint `j`'s bone ends: its tail, else its parent's bone continued by the same length
    /// (glTF joints carry no tails), else nothing (a lone root).
    pub fn leaf_tail(&self, j: usize) -> Option<Vec3> {
        let joint = &self.joints[j];
        let head = joint.rest_position;
        joint.tail.or_else(|| joint.parent.map(|p| 2.0 * head - self.joints[p].rest_position))
    }

    /// `children[j]` lists the joints whose parent is `j`, in index order.
    pub fn children(&self) -> Vec<Vec<usize>> {
        let mut children = vec![Vec::new(); self.joints.len()];
        for (j, joint) in self.joints.iter().enumerate() {
            if let Some(p) = joint.parent {
                if p < children.len() {
                    children[p].push(j);
                }
            }
        }
        children
    }
}

impl RiggedAsset {
    /// An unrigged asset in its source space.
    pub fn from_mesh(mesh: Mesh) -> Self {
        RiggedAsset { mesh, skeleton: None, skin: None, animations: Vec::new(), to_source: Mat4::IDENTITY }
    }

    /// Axis-aligned bounds of the mesh positions, or `None` for an empty mesh.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        let first = *self.mesh.positions.first()?;
        Some(self.mesh.positions.iter().fold((first, first), |(lo, hi), &p| (lo.min(p), hi.max(p))))
    }

    /// Applies an affine map to every position, normal, joint, tail and clip, and updates `to_source`
    /// so that `to_source` still maps this asset's space to the source file's. Clips are exact for
    /// similarities (what [`RiggedAsset::normalize`] applies); for other maps they take the mean scale.
    pub fn transform(&mut self, m: Mat4) {
        let normal_m = m.inverse().transpose();
        let (scale, rot, offset) = m.to_scale_rotation_translation();
        if let Some(skeleton) = &self.skeleton {
            // Root channels are model-space transforms and take the whole map; below a root only the
            // bone lengths grow (joint frames carry no scale).
            let scale = (scale.x + scale.y + scale.z) / 3.0;
            let root_frame = Similarity { scale, rotation: rot, offset };
            let child_frame = Similarity { scale, ..Similarity::IDENTITY };
            for channel in self.animations.iter_mut().flat_map(|a| a.channels.iter_mut()) {
                let is_root = skeleton.joints.get(channel.joint).is_some_and(|j| j.parent.is_none());
                channel.premultiply(if is_root { &root_frame } else { &child_frame }, false);
            }
        }
        for p in &mut self.mesh.positions {
            *p = m.transform_point3(*p);
        }
        for n in &mut self.mesh.normals {
            *n = normal_m.transform_vector3(*n).normalize_or_zero();
        }
        if let Some(skeleton) = &mut self.skeleton {
            for joint in &mut skeleton.joints {
                joint.rest_position = m.transform_point3(joint.rest_position);
                joint.tail = joint.tail.map(|t| m.transform_point3(t));
                joint.rest_rotation = joint.rest_rotation.map(|r| (rot * r).normalize());
            }
        }
        self.to_source *= m.inverse();
    }

    /// Moves the asset into the TRELLIS frame: longest bounding-box side 1, box centred at the origin.
    /// Returns the map that was applied. Does nothing (identity) for an empty or zero-size mesh.
    pub fn normalize(&mut self) -> Mat4 {
        let Some((lo, hi)) = self.bounds() else { return Mat4::IDENTITY };
        let extent = (hi - lo).max_element();
        if !(extent > 0.0 && extent.is_finite()) {
            return Mat4::IDENTITY;
        }
        let m = Mat4::from_scale(Vec3::splat(1.0 / extent)) * Mat4::from_translation(-(lo + hi) * 0.5);
        self.transform(m);
        m
    }
}
