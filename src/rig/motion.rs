//! Skinning under real motion: a prediction's weights and the reference's weights pose the reference mesh
//! through every frame of the reference's clips, and the per-vertex distance between the two is the error
//! (`rigel eval --motion`).
//!
//! Protocol:
//! 1. Both assets go into the reference's normalised frame (longest side 1, [`RiggedAsset::normalize`]; the
//!    clips follow). The prediction must weight the reference mesh (same vertex count, positions within
//!    [`SAME_POSITION_TOLERANCE`]) for the reference skeleton (same joint names in the same order, as
//!    `rigel rig MESH --skeleton RIG` and `rigel skin` write them).
//! 2. Frames: every key time of each clip (the union over its channels, [`Animation::key_times`]); the
//!    shared 0 A.D. clips key every source frame, so that is 30 fps over the clip plus its closing key.
//! 3. Per frame, the reference skeleton's skinning transforms at that time
//!    ([`crate::geometry::pose::clip_transforms`]) move the reference positions by linear blend skinning
//!    once with each side's weights; the error of a vertex is the distance between its two positions, x100.
//! 4. Figures over the frame x vertex errors of a clip, and of all clips of the asset together: the mean,
//!    the 95th percentile (nearest rank: the smallest error at least 95 % of the samples do not exceed)
//!    and the maximum.
//!
//! Frames are posed in parallel and reduced in frame order, so the figures do not depend on the thread count.

use super::evaluate::{check_rigged, same_positions, EvalError, Side, SAME_POSITION_TOLERANCE};
use crate::asset::{Animation, RiggedAsset};
use crate::geometry::pose::{clip_transforms, skin_points};
use crate::geometry::GeometryError;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Error figures over a set of frame x vertex samples, x100 of the reference's longest side.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    pub mean: f64,
    pub p95: f64,
    pub max: f64,
    /// Frames the samples come from.
    pub frames: usize,
}

/// The errors of one clip.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ClipError {
    pub clip: String,
    #[serde(flatten)]
    pub stats: ErrorStats,
}

/// The errors of one asset: per clip, and over all its clips' frames together.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MotionErrors {
    #[serde(flatten)]
    pub all: ErrorStats,
    pub clips: Vec<ClipError>,
}

/// Why a prediction cannot be posed through the reference's clips.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum MotionError {
    #[error(transparent)]
    Unrigged(#[from] EvalError),
    #[error("the reference has no animation clips")]
    NoClips,
    #[error("the prediction has {pred} vertices but the reference has {reference}: it must weight the reference mesh")]
    VertexCount { pred: usize, reference: usize },
    #[error("the prediction's vertex {0} is not at the reference's: it must weight the reference mesh")]
    VertexMoved(usize),
    #[error("the prediction's joint {joint} is {pred:?} but the reference's is {reference:?}: it must keep the reference skeleton and its joint order")]
    Joint { joint: usize, pred: String, reference: String },
    #[error("the prediction has {pred} joints but the reference has {reference}: it must keep the reference skeleton")]
    JointCount { pred: usize, reference: usize },
    #[error("cannot pose: {0}")]
    Pose(#[from] GeometryError),
}

/// Nearest-rank figures of `errors` (sorted in place); all zero for no samples.
fn stats(errors: &mut [f32], frames: usize) -> ErrorStats {
    if errors.is_empty() {
        return ErrorStats { frames, ..ErrorStats::default() };
    }
    errors.sort_unstable_by(f32::total_cmp);
    let n = errors.len();
    let rank = (0.95 * n as f64).ceil() as usize;
    ErrorStats {
        mean: errors.iter().map(|&e| e as f64).sum::<f64>() / n as f64,
        p95: errors[rank.clamp(1, n) - 1] as f64,
        max: errors[n - 1] as f64,
        frames,
    }
}

/// The frame x vertex errors of one clip, frame-major.
fn clip_errors(
    pred: &RiggedAsset,
    reference: &RiggedAsset,
    clip: &Animation,
) -> Result<Vec<f32>, MotionError> {
    let (Some(skeleton), Some(pred_skin), Some(ref_skin)) =
        (&reference.skeleton, &pred.skin, &reference.skin)
    else {
        return Ok(Vec::new());
    };
    let positions = &reference.mesh.positions;
    let frames: Vec<Vec<f32>> = clip
        .key_times()
        .par_iter()
        .map(|&t| {
            let transforms = clip_transforms(skeleton, clip, t)?;
            let ours = skin_points(positions, pred_skin, &transforms)?;
            let theirs = skin_points(positions, ref_skin, &transforms)?;
            Ok(ours.iter().zip(&theirs).map(|(a, b)| 100.0 * a.distance(*b)).collect())
        })
        .collect::<Result<_, GeometryError>>()?;
    Ok(frames.concat())
}

/// Checks step 1 of the protocol on normalised copies.
fn check_pairing(pred: &RiggedAsset, reference: &RiggedAsset) -> Result<(), MotionError> {
    let (pred_mesh, ref_mesh) = (&pred.mesh.positions, &reference.mesh.positions);
    if pred_mesh.len() != ref_mesh.len() {
        return Err(MotionError::VertexCount { pred: pred_mesh.len(), reference: ref_mesh.len() });
    }
    if !same_positions(pred_mesh, ref_mesh) {
        let v = pred_mesh.iter().zip(ref_mesh).position(|(p, q)| p.distance(*q) > SAME_POSITION_TOLERANCE);
        return Err(MotionError::VertexMoved(v.unwrap_or_default()));
    }
    let names = |a: &RiggedAsset| -> Vec<String> {
        a.skeleton.iter().flat_map(|s| s.joints.iter().map(|j| j.name.clone())).collect()
    };
    let (pred_names, ref_names) = (names(pred), names(reference));
    if pred_names.len() != ref_names.len() {
        return Err(MotionError::JointCount { pred: pred_names.len(), reference: ref_names.len() });
    }
    if let Some(joint) = (0..ref_names.len()).find(|&j| pred_names[j] != ref_names[j]) {
        let (pred, reference) = (pred_names[joint].clone(), ref_names[joint].clone());
        return Err(MotionError::Joint { joint, pred, reference });
    }
    Ok(())
}

/// Poses `reference`'s mesh through its clips with both sides' weights (protocol in the module docs).
pub fn motion_errors(pred: &RiggedAsset, reference: &RiggedAsset) -> Result<MotionErrors, MotionError> {
    check_rigged(reference, Side::Reference)?;
    check_rigged(pred, Side::Prediction)?;
    if reference.animations.is_empty() {
        return Err(MotionError::NoClips);
    }
    let (mut reference, mut pred) = (reference.clone(), pred.clone());
    pred.transform(reference.normalize());
    check_pairing(&pred, &reference)?;
    let mut pooled = Vec::new();
    let mut clips = Vec::new();
    let mut frames = 0;
    for clip in &reference.animations {
        let mut errors = clip_errors(&pred, &reference, clip)?;
        let clip_frames = clip.key_times().len();
        pooled.extend_from_slice(&errors);
        frames += clip_frames;
        clips.push(ClipError { clip: clip.name.clone(), stats: stats(&mut errors, clip_frames) });
    }
    Ok(MotionErrors { all: stats(&mut pooled, frames), clips })
}

/// The rigged asset a motion file extends, by the shared naming `<rigged id>__<roles>.glb` (relative to
/// the motion folder): `0ad/skeletal__horse__walk-trot.glb` -> `0ad/skeletal__horse`; a name without a
/// `__<roles>` part stands for itself (its path without the extension).
pub fn rigged_id(motion_relative: &Path) -> PathBuf {
    let stem = motion_relative.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
    match stem.rsplit_once("__") {
        Some((id, roles)) if !id.is_empty() && !roles.is_empty() => motion_relative.with_file_name(id),
        _ => motion_relative.with_extension(""),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::asset::{Channel, Influence, Interpolation, Joint, Mesh, Property, Skeleton, Skin};
    use glam::{Quat, Vec3};

    fn joint(name: &str, parent: Option<usize>, at: Vec3) -> Joint {
        Joint { name: name.into(), parent, rest_position: at, rest_rotation: None, tail: None }
    }

    /// A two-joint chain along +X (root at the origin, child at x = 0.5) and a vertex at the tip
    /// (x = 1); a clip turns the child 90 degrees about +Z between t = 0 and t = 1.
    fn chain(tip_weights: [f32; 2]) -> RiggedAsset {
        let positions = vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.5, 0.0, 0.0)];
        let mesh = Mesh { positions, triangles: vec![[0, 1, 2]], ..Mesh::default() };
        let mut asset = RiggedAsset::from_mesh(mesh);
        asset.skeleton = Some(Skeleton {
            joints: vec![joint("root", None, Vec3::ZERO), joint("child", Some(0), Vec3::new(0.5, 0.0, 0.0))],
        });
        let one = |j: u32| vec![Influence { joint: j, weight: 1.0 }];
        let tip = (0..2).map(|j| Influence { joint: j, weight: tip_weights[j as usize] }).collect();
        asset.skin = Some(Skin { influences: vec![one(0), tip, one(0)] });
        let quarter = Quat::from_rotation_z(std::f32::consts::FRAC_PI_2);
        asset.animations = vec![Animation {
            name: "bend".into(),
            channels: vec![Channel {
                joint: 1,
                property: Property::Rotation,
                interpolation: Interpolation::Linear,
                times: vec![0.0, 1.0],
                values: [Quat::IDENTITY.to_array(), quarter.to_array()].concat(),
            }],
        }];
        asset
    }

    #[test]
    fn identical_weights_give_zero_error() {
        let reference = chain([0.0, 1.0]);
        let errors = motion_errors(&reference, &reference).unwrap();
        assert_eq!((errors.all.mean, errors.all.p95, errors.all.max, errors.all.frames), (0.0, 0.0, 0.0, 2));
    }

    /// By hand: the tip (x = 1, half a bone past the child at 0.5) turned 90 degrees about the child goes to
    /// (0.5, 0.5); held by the root it stays at (1, 0); at 0.5 / 0.5 it sits at (0.75, 0.25). The normalised
    /// frame has longest side 1 (the mesh spans x in [0, 1]), so the tip's error at t = 1 is
    /// |(0.75, 0.25) - (0.5, 0.5)| = 0.25 sqrt 2, x100: 35.36; other vertices and t = 0 give 0.
    #[test]
    fn half_weights_on_a_bent_chain_miss_by_the_hand_computed_distance() {
        let (reference, pred) = (chain([0.0, 1.0]), chain([0.5, 0.5]));
        let errors = motion_errors(&pred, &reference).unwrap();
        let expected = 25.0 * 2f64.sqrt();
        assert!((errors.all.max - expected).abs() < 1e-4, "{errors:?}");
        // 6 samples (2 frames x 3 vertices), one non-zero: mean expected / 6; nearest rank 95 % is the 6th.
        assert!((errors.all.mean - expected / 6.0).abs() < 1e-4, "{errors:?}");
        assert_eq!(errors.all.p95, errors.all.max);
        assert_eq!(errors.clips[0].clip, "bend");
    }

    #[test]
    fn a_prediction_on_another_mesh_or_skeleton_is_refused() {
        let reference = chain([0.0, 1.0]);
        let mut moved = reference.clone();
        moved.mesh.positions[1].y += 0.1;
        assert_eq!(motion_errors(&moved, &reference), Err(MotionError::VertexMoved(1)));
        let mut renamed = reference.clone();
        renamed.skeleton.as_mut().unwrap().joints[1].name = "other".into();
        assert!(matches!(motion_errors(&renamed, &reference), Err(MotionError::Joint { joint: 1, .. })));
        let mut still = reference.clone();
        still.animations.clear();
        assert_eq!(motion_errors(&reference, &still), Err(MotionError::NoClips));
        let mut unskinned = reference.clone();
        unskinned.skin = None;
        assert_eq!(motion_errors(&unskinned, &reference), Err(EvalError::NoSkin(Side::Prediction).into()));
    }

    #[test]
    fn p95_is_the_nearest_rank() {
        let mut errors: Vec<f32> = (1..=20).rev().map(|e| e as f32).collect();
        let s = stats(&mut errors, 1);
        assert_eq!((s.p95, s.max, s.mean), (19.0, 20.0, 10.5));
    }

    #[test]
    fn rigged_id_drops_the_roles() {
        assert_eq!(
            rigged_id(Path::new("0ad/skeletal__horse__walk-trot.glb")),
            Path::new("0ad/skeletal__horse")
        );
        assert_eq!(rigged_id(Path::new("0ad/horse.glb")), Path::new("0ad/horse"));
    }
}
