//! Posing: forward kinematics and linear blend skinning (LBS) with per-joint local rotations.
//!
//! A `Pose` holds one rotation per joint, expressed in the joint's rest frame (its model-space rest
//! orientation, identity when the source has none) and applied about the joint's head. Joint j's
//! model-space delta is D_j = R_j q_j R_j^-1 (rotation about head p_j); its skinning transform is
//! S_j = S_parent(j) * (T(p_j) D_j T(-p_j)), computed parents first. Vertices move by
//! v' = v + sum_j w_j (S_j v - v): an identity rotation contributes an exactly identity transform, so
//! the identity pose reproduces the rest mesh bit for bit. Skin weights are untouched.
//!
//! Clips ([`crate::asset::Animation`]) pose by the glTF rules instead: S_j = G_j(t) * rest_frame_j^-1, with
//! G_j(t) = G_parent(j)(t) * local_j(t) from the clip's sampled local transforms ([`clip_transforms`]); the
//! same blend ([`skin_points`]) moves the vertices.

use super::GeometryError;
use crate::asset::{Animation, Influence, RiggedAsset, Skeleton, Skin};
use crate::rng::Rng;
use glam::{Affine3A, Mat3A, Mat4, Quat, Vec3, Vec3A};

/// Per-joint local rotations (index = joint index).
#[derive(Clone, Debug, PartialEq)]
pub struct Pose {
    pub rotations: Vec<Quat>,
}

/// Joints ordered parents first; errors on a cycle or a parent index out of range.
pub fn parents_first(skeleton: &Skeleton) -> Result<Vec<usize>, GeometryError> {
    let joints = &skeleton.joints;
    for (j, joint) in joints.iter().enumerate() {
        if let Some(parent) = joint.parent.filter(|&p| p >= joints.len()) {
            return Err(GeometryError::ParentOutOfRange { joint: j, parent });
        }
    }
    let children = skeleton.children();
    let mut order = skeleton.roots();
    let mut next = 0;
    while next < order.len() {
        let j = order[next];
        order.extend(children[j].iter().copied());
        next += 1;
    }
    if order.len() < joints.len() {
        // Joints never reached from a root sit on a cycle (or hang below one).
        let mut reached = vec![false; joints.len()];
        order.iter().for_each(|&j| reached[j] = true);
        let first = reached.iter().position(|r| !r).unwrap_or(0);
        return Err(GeometryError::CyclicHierarchy(first));
    }
    Ok(order)
}

/// Depth of every joint in its tree (roots 0).
fn depths(skeleton: &Skeleton, order: &[usize]) -> Vec<usize> {
    let mut depth = vec![0; skeleton.joints.len()];
    for &j in order {
        if let Some(p) = skeleton.joints[j].parent {
            depth[j] = depth[p] + 1;
        }
    }
    depth
}

impl Pose {
    /// The rest pose.
    pub fn identity(joints: usize) -> Pose {
        Pose { rotations: vec![Quat::IDENTITY; joints] }
    }

    /// A gentle swing: every joint but the roots turns by `angle` radians about an axis across its
    /// bone (the bone from its head to its first child, tail or, for leaves, away from its parent),
    /// alternating direction by depth so chains curl in a zig-zag. Roots stay put, so the asset
    /// keeps its placement.
    pub fn swing(skeleton: &Skeleton, angle: f32) -> Result<Pose, GeometryError> {
        let order = parents_first(skeleton)?;
        let depth = depths(skeleton, &order);
        let children = skeleton.children();
        let joints = &skeleton.joints;
        let rotations = (0..joints.len())
            .map(|j| {
                if joints[j].parent.is_none() {
                    return Quat::IDENTITY;
                }
                let head = joints[j].rest_position;
                let toward =
                    children[j].first().map(|&c| joints[c].rest_position).or_else(|| skeleton.leaf_tail(j));
                let bone = toward.map_or(Vec3::Y, |t| t - head).try_normalize().unwrap_or(Vec3::Y);
                let axis = bone.cross(Vec3::Z).try_normalize().unwrap_or(Vec3::X);
                let sign = if depth[j].is_multiple_of(2) { 1.0 } else { -1.0 };
                let rest = joints[j].rest_rotation.unwrap_or(Quat::IDENTITY);
                Quat::from_axis_angle(rest.inverse() * axis, sign * angle)
            })
            .collect();
        Ok(Pose { rotations })
    }

    /// Random rotations of every joint but the roots: uniform axes, angles uniform in
    /// [-max_angle, max_angle]; fixed by `seed`.
    pub fn random(skeleton: &Skeleton, seed: u64, max_angle: f32) -> Pose {
        let mut rng = Rng::new(seed);
        let rotations = skeleton
            .joints
            .iter()
            .map(|joint| {
                let axis = loop {
                    let v = Vec3::new(rng.uniform(), rng.uniform(), rng.uniform()) * 2.0 - 1.0;
                    let len_sq = v.length_squared();
                    if len_sq > 1e-4 && len_sq <= 1.0 {
                        break v / len_sq.sqrt();
                    }
                };
                let angle = (2.0 * rng.uniform() - 1.0) * max_angle;
                if joint.parent.is_none() {
                    Quat::IDENTITY
                } else {
                    Quat::from_axis_angle(axis, angle)
                }
            })
            .collect();
        Pose { rotations }
    }
}

/// Model-space skinning transforms S_j and posed joint orientations, one per joint.
pub fn skinning_transforms(
    skeleton: &Skeleton,
    pose: &Pose,
) -> Result<(Vec<Affine3A>, Vec<Quat>), GeometryError> {
    let joints = &skeleton.joints;
    if pose.rotations.len() != joints.len() {
        return Err(GeometryError::PoseSizeMismatch { pose: pose.rotations.len(), joints: joints.len() });
    }
    let order = parents_first(skeleton)?;
    let mut transforms = vec![Affine3A::IDENTITY; joints.len()];
    let mut deltas = vec![Quat::IDENTITY; joints.len()];
    for &j in &order {
        let q = pose.rotations[j];
        let local = if q == Quat::IDENTITY || !q.is_finite() || q.length_squared() == 0.0 {
            Affine3A::IDENTITY
        } else {
            let rest = joints[j].rest_rotation.unwrap_or(Quat::IDENTITY).normalize();
            let delta = (rest * q.normalize() * rest.inverse()).normalize();
            deltas[j] = delta;
            let head = Vec3A::from(joints[j].rest_position);
            let m = Mat3A::from_quat(delta);
            Affine3A { matrix3: m, translation: head - m * head }
        };
        let (parent_transform, parent_delta) = match joints[j].parent {
            Some(p) => (transforms[p], deltas[p]),
            None => (Affine3A::IDENTITY, Quat::IDENTITY),
        };
        transforms[j] = parent_transform * local;
        deltas[j] = if deltas[j] == Quat::IDENTITY { parent_delta } else { parent_delta * deltas[j] };
    }
    Ok((transforms, deltas))
}

/// Model-space skinning transforms S_j of every joint at time `t` of `clip` (module docs).
pub fn clip_transforms(
    skeleton: &Skeleton,
    clip: &Animation,
    t: f32,
) -> Result<Vec<Affine3A>, GeometryError> {
    let local = clip.local_transforms(skeleton, t);
    let mut global = vec![Mat4::IDENTITY; local.len()];
    for j in parents_first(skeleton)? {
        global[j] = skeleton.joints[j].parent.map_or(Mat4::IDENTITY, |p| global[p]) * local[j];
    }
    Ok(skeleton
        .joints
        .iter()
        .zip(global)
        .map(|(joint, g)| Affine3A::from_mat4(g * joint.rest_frame().inverse()))
        .collect())
}

/// v + sum_j w_j (apply(S_j, v) - v): unweighted and identity-transformed parts leave `v` as it is.
fn blend(
    v: Vec3,
    influences: &[Influence],
    transforms: &[Affine3A],
    apply: fn(&Affine3A, Vec3) -> Vec3,
) -> Vec3 {
    let mut moved = v;
    for inf in influences {
        moved += inf.weight * (apply(&transforms[inf.joint as usize], v) - v);
    }
    moved
}

/// Errors unless `skin` has one entry per position and weights only joints below `joints`.
fn check_skin(skin: &Skin, positions: usize, joints: usize) -> Result<(), GeometryError> {
    if skin.influences.len() != positions {
        return Err(GeometryError::SkinSizeMismatch { skin: skin.influences.len(), mesh: positions });
    }
    for (vertex, influences) in skin.influences.iter().enumerate() {
        if let Some(inf) = influences.iter().find(|i| i.joint as usize >= joints) {
            return Err(GeometryError::JointOutOfRange { vertex, joint: inf.joint, joints });
        }
    }
    Ok(())
}

/// Positions moved by linear blend skinning with the per-joint `transforms`.
pub fn skin_points(
    positions: &[Vec3],
    skin: &Skin,
    transforms: &[Affine3A],
) -> Result<Vec<Vec3>, GeometryError> {
    check_skin(skin, positions.len(), transforms.len())?;
    Ok(positions
        .iter()
        .zip(&skin.influences)
        .map(|(&p, influences)| blend(p, influences, transforms, Affine3A::transform_point3))
        .collect())
}

/// A posed copy of `asset`: mesh positions and normals by LBS, joints moved by forward kinematics
/// (heads, tails, orientations). An asset without skeleton or skin is returned unchanged.
pub fn pose_asset(asset: &RiggedAsset, pose: &Pose) -> Result<RiggedAsset, GeometryError> {
    let (Some(skeleton), Some(skin)) = (&asset.skeleton, &asset.skin) else { return Ok(asset.clone()) };
    let mesh = &asset.mesh;
    check_skin(skin, mesh.positions.len(), skeleton.joints.len())?;
    let (transforms, orientations) = skinning_transforms(skeleton, pose)?;
    let mut posed = asset.clone();
    posed.mesh.positions = skin_points(&mesh.positions, skin, &transforms)?;
    for (v, influences) in skin.influences.iter().enumerate() {
        if let Some(&n) = mesh.normals.get(v) {
            let turned = blend(n, influences, &transforms, Affine3A::transform_vector3);
            posed.mesh.normals[v] = if turned == n { n } else { turned.normalize_or_zero() };
        }
    }
    if let Some(posed_skeleton) = &mut posed.skeleton {
        for (j, joint) in posed_skeleton.joints.iter_mut().enumerate() {
            let parent = joint.parent.map_or(Affine3A::IDENTITY, |p| transforms[p]);
            joint.rest_position = parent.transform_point3(joint.rest_position);
            joint.tail = joint.tail.map(|t| transforms[j].transform_point3(t));
            if orientations[j] != Quat::IDENTITY {
                joint.rest_rotation = joint.rest_rotation.map(|r| (orientations[j] * r).normalize());
            }
        }
    }
    Ok(posed)
}
