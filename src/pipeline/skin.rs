//! The skinning pipeline: binds a mesh to the skeleton of another asset with bone-heat weights
//! ([`crate::rig::heat`]), which is what `rigel skin` runs.
//!
//! Steps: when the skeleton's asset carries a skin, only its deform skeleton (the joints that carry weight
//! and the joints connecting them) is heated, so helper joints (IK targets, prop sockets) stay unweighted;
//! [`SkinOptions::all_joints`] heats every joint. The mesh's BVH decides bone visibility. The heat weights
//! are mapped back to the whole skeleton's joint indices, and the result keeps that whole skeleton and its
//! clips, so it drives like the skeleton's source. [`SkinReport`] says, per joint, how many vertices it
//! moves, and which heated joints got no weight.

use crate::asset::{Influence, RiggedAsset, Skeleton, Skin};
use crate::geometry::{Bvh, GeometryError};
use crate::rig::heat::{bone_heat, HeatError, HeatOptions, HeatReport};

/// Skinning choices.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct SkinOptions {
    /// Heat every joint, helpers included, not only the deform skeleton.
    pub all_joints: bool,
    pub heat: HeatOptions,
}

/// Why a mesh could not be skinned.
#[derive(Debug, thiserror::Error)]
pub enum SkinError {
    #[error("the skeleton source has no skeleton")]
    NoSkeleton,
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    #[error(transparent)]
    Heat(#[from] HeatError),
}

/// What the solve did, per joint of the output skeleton.
#[derive(Clone, Debug, PartialEq)]
pub struct SkinReport {
    pub heat: HeatReport,
    /// Joints that were heated (indices into the output skeleton), increasing.
    pub heated: Vec<usize>,
    /// Per joint: vertices it moves with a weight above [`HeatOptions::min_weight`].
    pub vertices_per_joint: Vec<usize>,
}

impl SkinReport {
    /// Heated joints that move no vertex: the mesh gave them no region of their own.
    pub fn unweighted(&self) -> Vec<usize> {
        self.heated.iter().copied().filter(|&j| self.vertices_per_joint[j] == 0).collect()
    }
}

/// `mesh` (its own rig, if any, is replaced) bound to `skeleton_source`'s skeleton, with that asset's clips.
///
/// ```
/// use rigel::pipeline::skin::{skin, SkinOptions};
/// use rigel::synth::{generate, Family, SynthOptions};
///
/// let creature = generate(Family::Quadruped, 7, &SynthOptions { resolution: 20 })?.asset;
/// let bare = rigel::asset::RiggedAsset::from_mesh(creature.mesh.clone());
/// let (skinned, report) = skin(&bare, &creature, &SkinOptions::default())?;
/// assert_eq!(skinned.skin.as_ref().map(|s| s.influences.len()), Some(bare.mesh.positions.len()));
/// assert_eq!(report.vertices_per_joint.len(), creature.skeleton.as_ref().map_or(0, |s| s.joints.len()));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn skin(
    mesh: &RiggedAsset,
    skeleton_source: &RiggedAsset,
    options: &SkinOptions,
) -> Result<(RiggedAsset, SkinReport), SkinError> {
    let (skeleton, heated_skeleton, heated) =
        skinned_joints(skeleton_source, options.all_joints).ok_or(SkinError::NoSkeleton)?;
    let bvh = Bvh::build(&mesh.mesh.positions, &mesh.mesh.triangles)?;
    let (heat_skin, heat) = bone_heat(&mesh.mesh, &heated_skeleton, &bvh, &options.heat)?;
    let (asset, vertices_per_joint) =
        bind(mesh, skeleton_source, skeleton, heat_skin, &heated, options.heat.min_weight);
    Ok((asset, SkinReport { heat, heated, vertices_per_joint }))
}

/// The skeleton of `skeleton_source`, the part of it that gets weights (its deform skeleton when the
/// source carries a skin and `all_joints` is false) and that part's joint indices in the whole skeleton;
/// `None` without a skeleton. Every skinning pipeline chooses its joints by this rule.
pub(crate) fn skinned_joints(
    skeleton_source: &RiggedAsset,
    all_joints: bool,
) -> Option<(Skeleton, Skeleton, Vec<usize>)> {
    let skeleton = skeleton_source.skeleton.clone()?;
    let (part, indices) = if all_joints || skeleton_source.skin.is_none() {
        (skeleton.clone(), (0..skeleton.joints.len()).collect())
    } else {
        (skeleton_source.deform_skeleton().skeleton.unwrap_or_default(), skeleton_source.deform_joints())
    };
    Some((skeleton, part, indices))
}

/// `mesh` with `skeleton` and `part_skin` (weights over the skinned part, whose joint `k` is
/// `skeleton`'s joint `part[k]`) remapped to it, and the source's clips; with the vertex count each joint
/// moves by more than `min_weight`.
pub(crate) fn bind(
    mesh: &RiggedAsset,
    skeleton_source: &RiggedAsset,
    skeleton: Skeleton,
    part_skin: Skin,
    part: &[usize],
    min_weight: f32,
) -> (RiggedAsset, Vec<usize>) {
    let mut vertices_per_joint = vec![0; skeleton.joints.len()];
    let influences: Vec<Vec<Influence>> = part_skin
        .influences
        .into_iter()
        .map(|row| {
            row.into_iter()
                .map(|i| {
                    let joint = part[i.joint as usize];
                    if i.weight > min_weight {
                        vertices_per_joint[joint] += 1;
                    }
                    Influence { joint: joint as u32, ..i }
                })
                .collect()
        })
        .collect();
    let mut asset = mesh.clone();
    asset.skeleton = Some(skeleton);
    asset.skin = Some(Skin { influences });
    asset.animations = skeleton_source.animations.clone();
    (asset, vertices_per_joint)
}
