//! One prediction against one reference asset: every rig metric of [`super::metrics`], as `rigel eval`
//! reports them (rigging.md section 1.12).
//!
//! Protocol:
//! 1. Both assets are moved into the frame of [`crate::rig`] by the reference's normalisation (the same map
//!    for both) and reduced to their deform skeletons (joints carrying weight and their connectors).
//! 2. Skeleton: J2J / J2B / B2B (x100, merged at 0.0025, bones sampled every 0.005), Hungarian joint
//!    precision / recall / IoU at [`JOINT_THRESHOLD`], joint and bone counts.
//! 3. Skinning on the reference vertices. Weights of a prediction on a different mesh (other vertex count or
//!    positions) are transferred first by closest surface point. When the two full skeletons coincide (count
//!    and positions within [`SAME_POSITION_TOLERANCE`], e.g. a re-skin of the reference rig) columns
//!    correspond by index ([`SkinAlignment::Index`]), over the reference's deform joints plus any joint the
//!    prediction weights, and `ot_w1` does not apply (no transport was needed). Otherwise the predicted
//!    deform weights are aligned to the reference deform joints by optimal transport
//!    ([`SkinAlignment::OptimalTransport`]) and `ot_w1` is its cost.
//! 4. Mesh: Chamfer distance and F-score at [`MESH_FSCORE_THRESHOLD`] from [`MESH_SAMPLES`] samples per mesh.
//!
//! A prediction or reference without a skeleton or skin is an [`EvalError`]: its rig metrics fail, they are
//! not left out. Metrics that cannot be computed on a rig (no bones, weights that cannot be compared) are
//! `None`, counted as failures.

use super::metrics::{
    align_weights_ot, match_joints, mesh_distance, skeleton_distances, skin_metrics, transfer_weights,
    DenseWeights, SkeletonPoints, SkinMetrics, JOINT_THRESHOLD,
};
use crate::asset::RiggedAsset;
use crate::geometry::Bvh;
use glam::Vec3;

/// Positions closer than this are "the same" when deciding whether meshes or skeletons coincide.
pub const SAME_POSITION_TOLERANCE: f32 = 1e-5;
/// Surface samples per mesh for the Chamfer distance and F-score.
pub const MESH_SAMPLES: usize = 10_000;
/// F-score distance threshold in the longest-side-1 frame (the paper leaves it open).
pub const MESH_FSCORE_THRESHOLD: f32 = 0.01;

/// Why a pair of assets cannot be scored as rigs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EvalError {
    #[error("the {0} has no skeleton (a static mesh), so every rig metric fails")]
    NoSkeleton(Side),
    #[error("the {0} has a skeleton but no skin weights, so the skinning metrics fail")]
    NoSkin(Side),
}

/// Which asset of the pair an [`EvalError`] concerns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Prediction,
    Reference,
}

impl std::fmt::Display for Side {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Side::Prediction => "prediction",
            Side::Reference => "reference",
        })
    }
}

/// How predicted weight columns were matched to reference joints (step 3 of the protocol).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum SkinAlignment {
    /// The skeletons coincide: columns correspond by joint index and `ot_w1` does not apply.
    #[serde(rename = "index")]
    Index,
    /// Columns aligned by optimal transport; `ot_w1` is its cost.
    #[serde(rename = "ot")]
    OptimalTransport,
}

/// Metrics of one asset; field names are the JSON report's keys.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct AssetMetrics {
    pub j2j: Option<f64>,
    pub j2b: Option<f64>,
    pub b2b: Option<f64>,
    pub joint_precision: Option<f64>,
    pub joint_recall: Option<f64>,
    pub joint_iou: Option<f64>,
    pub pred_joints: usize,
    pub gt_joints: usize,
    pub pred_bones: usize,
    pub gt_bones: usize,
    /// Mean over points of the summed |p - g| over joints.
    pub skin_l1: Option<f64>,
    /// Mean over point x joint entries of |p - g|.
    pub skin_l1_element: Option<f64>,
    /// Mean over points of the Euclidean norm of p - g.
    pub skin_l2: Option<f64>,
    /// Mean over point x joint entries of (p - g)^2.
    pub skin_l2_element: Option<f64>,
    pub skin_kl: Option<f64>,
    pub skin_precision: Option<f64>,
    pub skin_recall: Option<f64>,
    /// Mean distance between the skin-weighted joint centroids of each vertex (no correspondence needed).
    pub skin_centroid: Option<f64>,
    /// W1 cost of the OT alignment; only defined when `skin_alignment` is OT.
    pub ot_w1: Option<f64>,
    /// How the skin columns were matched; `None` when the skins could not be compared.
    pub skin_alignment: Option<SkinAlignment>,
    /// Whether predicted weights were moved onto the reference mesh by closest point.
    pub weights_transferred: bool,
    pub mesh_chamfer: Option<f64>,
    pub mesh_fscore: Option<f64>,
}

pub(crate) fn same_positions(a: &[Vec3], b: &[Vec3]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(p, q)| p.distance(*q) <= SAME_POSITION_TOLERANCE)
}

fn joint_positions(asset: &RiggedAsset) -> Vec<Vec3> {
    asset.skeleton.iter().flat_map(|s| s.joints.iter().map(|j| j.rest_position)).collect()
}

/// Weighted joint centroid of every row.
fn centroids(weights: &DenseWeights, joints: &[Vec3]) -> Vec<Vec3> {
    (0..weights.points).map(|p| weights.row(p).iter().zip(joints).map(|(&w, &j)| j * w).sum()).collect()
}

/// The first reason `asset` cannot be scored as a rig, if any.
pub(crate) fn check_rigged(asset: &RiggedAsset, side: Side) -> Result<(), EvalError> {
    if asset.skeleton.as_ref().is_none_or(|s| s.joints.is_empty()) {
        return Err(EvalError::NoSkeleton(side));
    }
    if asset.skin.is_none() {
        return Err(EvalError::NoSkin(side));
    }
    Ok(())
}

/// Evaluates `pred` against `gt` (both in their import space) by the protocol in the module docs; an
/// unrigged side is an error (the reference's first).
pub fn evaluate_asset(pred: &RiggedAsset, gt: &RiggedAsset) -> Result<AssetMetrics, EvalError> {
    check_rigged(gt, Side::Reference)?;
    check_rigged(pred, Side::Prediction)?;
    let (mut gt_full, mut pred_full) = (gt.clone(), pred.clone());
    let frame = gt_full.normalize();
    pred_full.transform(frame);
    let same_skeleton = pred_full.skeleton.is_some()
        && same_positions(&joint_positions(&pred_full), &joint_positions(&gt_full));
    let (gt, pred) = (gt_full.deform_skeleton(), pred_full.deform_skeleton());
    let mut out = AssetMetrics::default();

    let gt_points = gt.skeleton.as_ref().map(SkeletonPoints::from_skeleton).unwrap_or_default();
    let pred_points = pred.skeleton.as_ref().map(SkeletonPoints::from_skeleton).unwrap_or_default();
    (out.pred_joints, out.gt_joints) = (pred_points.joints.len(), gt_points.joints.len());
    (out.pred_bones, out.gt_bones) = (pred_points.bones.len(), gt_points.bones.len());
    if let Some(d) = skeleton_distances(&pred_points, &gt_points) {
        (out.j2j, out.j2b, out.b2b) = (Some(d.j2j), Some(d.j2b), Some(d.b2b));
    }
    if !pred_points.joints.is_empty() && !gt_points.joints.is_empty() {
        let m = match_joints(&pred_points.joints, &gt_points.joints, JOINT_THRESHOLD);
        (out.joint_precision, out.joint_recall, out.joint_iou) =
            (Some(m.precision), Some(m.recall), Some(m.iou));
    }
    if let Ok(d) = mesh_distance(&pred.mesh, &gt.mesh, MESH_SAMPLES, MESH_FSCORE_THRESHOLD, 0) {
        (out.mesh_chamfer, out.mesh_fscore) = (Some(d.chamfer), Some(d.fscore));
    }
    if let Some(skin) = skin_comparison(&pred_full, &gt_full, &pred, &gt, same_skeleton) {
        out.skin_l1 = Some(skin.metrics.l1_point);
        out.skin_l1_element = Some(skin.metrics.l1_element);
        out.skin_l2 = Some(skin.metrics.l2_point);
        out.skin_l2_element = Some(skin.metrics.l2_element);
        out.skin_kl = Some(skin.metrics.kl);
        out.skin_precision = Some(skin.metrics.precision);
        out.skin_recall = Some(skin.metrics.recall);
        out.skin_centroid = Some(skin.centroid);
        out.ot_w1 = skin.ot_w1;
        out.skin_alignment =
            Some(if same_skeleton { SkinAlignment::Index } else { SkinAlignment::OptimalTransport });
        out.weights_transferred = skin.transferred;
    }
    Ok(out)
}

struct SkinComparison {
    metrics: SkinMetrics,
    centroid: f64,
    ot_w1: Option<f64>,
    transferred: bool,
}

/// Step 3 of the protocol; `None` when either side has no usable skin.
fn skin_comparison(
    pred_full: &RiggedAsset,
    gt_full: &RiggedAsset,
    pred: &RiggedAsset,
    gt: &RiggedAsset,
    same_skeleton: bool,
) -> Option<SkinComparison> {
    // Columns and their carriers: full-skeleton indices when the rigs coincide, else each deform skeleton.
    let (pred_source, gt_source) = if same_skeleton { (pred_full, gt_full) } else { (pred, gt) };
    let gt_joints_all = joint_positions(gt_source);
    let pred_joints_all = joint_positions(pred_source);
    let mut pred_weights = DenseWeights::from_skin(pred_source.skin.as_ref()?, pred_joints_all.len()).ok()?;
    let mut gt_weights = DenseWeights::from_skin(gt_source.skin.as_ref()?, gt_joints_all.len()).ok()?;
    if gt_weights.points != gt.mesh.positions.len() || pred_weights.points != pred.mesh.positions.len() {
        return None;
    }
    let (mut pred_joints, mut gt_joints) = (pred_joints_all, gt_joints_all);
    if same_skeleton {
        let (gt_used, pred_used) = (gt_full.deform_joints(), pred_full.weighted_joints());
        let columns: Vec<usize> =
            (0..gt_joints.len()).filter(|&j| gt_used.contains(&j) || pred_used[j]).collect();
        pred_weights = pred_weights.select_columns(&columns);
        gt_weights = gt_weights.select_columns(&columns);
        gt_joints = columns.iter().map(|&j| gt_joints[j]).collect();
        pred_joints = gt_joints.clone();
    }
    let transferred = !same_positions(&pred.mesh.positions, &gt.mesh.positions);
    if transferred {
        let bvh = Bvh::build(&pred.mesh.positions, &pred.mesh.triangles).ok()?;
        pred_weights = transfer_weights(&pred.mesh, &bvh, &pred_weights, &gt.mesh.positions).ok()?;
    }
    let pred_centroids = centroids(&pred_weights, &pred_joints);
    let gt_centroids = centroids(&gt_weights, &gt_joints);
    let n = gt_centroids.len().max(1) as f64;
    let centroid =
        pred_centroids.iter().zip(&gt_centroids).map(|(p, g)| p.distance(*g) as f64).sum::<f64>() / n;
    let mut ot_w1 = None;
    if !same_skeleton {
        let aligned = align_weights_ot(&pred_weights, &pred_joints, &gt_joints).ok()?;
        pred_weights = aligned.weights;
        ot_w1 = Some(aligned.w1);
    }
    let metrics = skin_metrics(&pred_weights, &gt_weights).ok()?;
    Some(SkinComparison { metrics, centroid, ot_w1, transferred })
}
