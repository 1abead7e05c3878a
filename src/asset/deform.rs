//! The deform skeleton: the joints that carry skin weight plus the joints needed to connect them.
//!
//! Real rigs carry helpers without weight (IK targets, weapon and prop sockets, ground targets). Within
//! each tree of the skeleton, a joint is kept when it is weighted or lies on the path between two weighted
//! joints (it has weighted joints below it in two child subtrees, or below it and elsewhere in its tree).
//! Kept joints keep their relative order; each one's parent becomes its nearest kept ancestor. Clips follow:
//! channels of dropped joints are left out (listed by [`RiggedAsset::deform_skeleton_reporting`]).

use super::{Joint, RiggedAsset, Similarity, Skeleton};
use glam::Mat4;

impl RiggedAsset {
    /// Whether each joint carries any skin weight.
    pub fn weighted_joints(&self) -> Vec<bool> {
        let joints = self.skeleton.as_ref().map_or(0, |s| s.joints.len());
        let mut weighted = vec![false; joints];
        for inf in self.skin.iter().flat_map(|s| s.influences.iter().flatten()) {
            if inf.weight > 0.0 {
                if let Some(w) = weighted.get_mut(inf.joint as usize) {
                    *w = true;
                }
            }
        }
        weighted
    }

    /// Indices of the deform skeleton's joints, in increasing order (all joints when there is no skin).
    pub fn deform_joints(&self) -> Vec<usize> {
        let Some(skeleton) = &self.skeleton else { return Vec::new() };
        if self.skin.is_none() {
            return (0..skeleton.joints.len()).collect();
        }
        deform_subset(skeleton, &self.weighted_joints())
    }

    /// A copy restricted to the deform skeleton, with the skin's and the clips' joint indices remapped.
    pub fn deform_skeleton(&self) -> RiggedAsset {
        self.deform_skeleton_reporting(&mut Vec::new())
    }

    /// [`RiggedAsset::deform_skeleton`], noting in `warnings` the clip channels it drops: those of dropped
    /// joints (their motion is lost). A kept joint whose parent changes has its channels re-expressed
    /// against the new parent's rest frame (exact when the dropped joints between are not animated).
    pub fn deform_skeleton_reporting(&self, warnings: &mut Vec<String>) -> RiggedAsset {
        let mut out = self.clone();
        let (Some(skeleton), Some(skin)) = (&mut out.skeleton, &mut out.skin) else { return out };
        let keep = deform_subset(skeleton, &self.weighted_joints());
        let mut new_index = vec![None; skeleton.joints.len()];
        for (k, &j) in keep.iter().enumerate() {
            new_index[j] = Some(k);
        }
        let nearest_kept = |mut j: Option<usize>| {
            while let Some(p) = j {
                if new_index[p].is_some() {
                    return new_index[p];
                }
                j = skeleton.joints[p].parent;
            }
            None
        };
        let joints = keep
            .iter()
            .map(|&j| {
                let mut joint = skeleton.joints[j].clone();
                joint.parent = nearest_kept(joint.parent);
                joint
            })
            .collect();
        for influences in &mut skin.influences {
            // Dropped joints carry no weight, so only zero-weight entries can refer to them.
            influences.retain(|inf| new_index.get(inf.joint as usize).is_some_and(Option::is_some));
            for inf in influences.iter_mut() {
                inf.joint = new_index[inf.joint as usize].unwrap_or(0) as u32;
            }
        }
        let rest: Vec<Mat4> = skeleton.joints.iter().map(Joint::rest_frame).collect();
        let names: Vec<String> = skeleton.joints.iter().map(|j| j.name.clone()).collect();
        for animation in &mut out.animations {
            for channel in &mut animation.channels {
                let j = channel.joint;
                let (old, new) = (skeleton.joints[j].parent, nearest_kept(skeleton.joints[j].parent));
                // A kept joint's parent changes exactly when its old parent is dropped.
                if let Some(p) = old.filter(|&p| new_index[j].is_some() && new_index[p].is_none()) {
                    let new_rest = new.map_or(Mat4::IDENTITY, |k| rest[keep[k]]);
                    // Rest frames are rigid, so the change of parent frame is a similarity.
                    let frame = Similarity::from_mat4(new_rest.inverse() * rest[p]);
                    if let Some(frame) = frame.filter(|f| !f.is_identity()) {
                        channel.premultiply(&frame, true);
                    }
                }
            }
            let dropped = animation.remap_joints(&new_index, &names);
            if !dropped.is_empty() {
                warnings.push(format!(
                    "animation {:?}: left out the channels of joints outside the deform skeleton: {}",
                    animation.name,
                    dropped.join(", ")
                ));
            }
        }
        out.animations.retain(|a| !a.channels.is_empty());
        *skeleton = Skeleton { joints };
        out
    }
}

/// The kept joints for weights `weighted`; the skeleton must be acyclic.
fn deform_subset(skeleton: &Skeleton, weighted: &[bool]) -> Vec<usize> {
    let n = skeleton.joints.len();
    let children = skeleton.children();
    // Weighted joints in each subtree (post-order over each tree) and in each tree.
    let mut below = vec![0usize; n];
    let mut tree_of = vec![0usize; n];
    let mut per_tree = Vec::new();
    for (t, root) in skeleton.roots().into_iter().enumerate() {
        let mut order = vec![root];
        let mut i = 0;
        while i < order.len() {
            order.extend(children[order[i]].iter().copied());
            i += 1;
        }
        for &j in order.iter().rev() {
            tree_of[j] = t;
            below[j] = weighted[j] as usize + children[j].iter().map(|&c| below[c]).sum::<usize>();
        }
        per_tree.push(below[root]);
    }
    (0..n)
        .filter(|&j| {
            let branches = children[j].iter().filter(|&&c| below[c] > 0).count();
            weighted[j] || branches >= 2 || (branches == 1 && per_tree[tree_of[j]] > below[j])
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::asset::{Influence, Joint, Mesh, Skin};
    use glam::Vec3;

    fn joint(name: &str, parent: Option<usize>) -> Joint {
        Joint { name: name.into(), parent, rest_position: Vec3::ZERO, rest_rotation: None, tail: None }
    }

    #[test]
    fn drops_unweighted_helpers_and_keeps_connectors() {
        // 0 root(unweighted) -> 1 hips(unweighted) -> {2 leg(w), 3 spine(unweighted) -> 4 arm(w), 5 ik(unweighted)}
        let skeleton = Skeleton {
            joints: vec![
                joint("root", None),
                joint("hips", Some(0)),
                joint("leg", Some(1)),
                joint("spine", Some(1)),
                joint("arm", Some(3)),
                joint("ik", Some(0)),
            ],
        };
        let skin = Skin {
            influences: vec![
                vec![Influence { joint: 2, weight: 1.0 }],
                vec![Influence { joint: 4, weight: 0.5 }, Influence { joint: 2, weight: 0.5 }],
            ],
        };
        let asset = RiggedAsset {
            mesh: Mesh { positions: vec![Vec3::ZERO; 2], ..Default::default() },
            skeleton: Some(skeleton),
            skin: Some(skin),
            animations: Vec::new(),
            to_source: glam::Mat4::IDENTITY,
        };
        assert_eq!(asset.deform_joints(), vec![1, 2, 3, 4]);
        let deform = asset.deform_skeleton();
        let joints = &deform.skeleton.as_ref().unwrap().joints;
        let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["hips", "leg", "spine", "arm"]);
        let parents: Vec<Option<usize>> = joints.iter().map(|j| j.parent).collect();
        assert_eq!(parents, [None, Some(0), Some(0), Some(2)]);
        let skin = deform.skin.unwrap();
        assert_eq!(
            skin.influences[1],
            vec![Influence { joint: 3, weight: 0.5 }, Influence { joint: 1, weight: 0.5 }]
        );
    }
}
