//! Rig metrics for training and `rigel eval` (rigging.md section 1), in the frame of [`crate::rig`].
//!
//! - Skeleton distances ([`skeleton_distances`]): CD-J2J, CD-J2B and CD-B2B as RigNet / Seed3D define them:
//!   the symmetric mean of the two mean nearest-neighbour Euclidean distances, J2B and B2B on bone samples
//!   every [`BONE_STEP`] with both ends included, after merging joints within
//!   [`MERGE_TOLERANCE`] on both sides. Reported x100, as the Rigel3D paper quotes them.
//! - Joint matching ([`match_joints`]): Hungarian assignment on Euclidean distances, a matched pair counts
//!   when closer than the threshold (default [`JOINT_THRESHOLD`]); IoU = 2 TP / (|P| + |G|) (Anymate).
//! - Skinning ([`skin_metrics`]): on a common point set over a common joint set, weights as dense
//!   `points x joints` rows. `l1_point` = mean over points of the row's summed |p - g| (Anymate/Puppeteer
//!   `mean_l1_dist`); `l1_element` = mean over all point x joint entries (Anymate `L1 loss`); `l2_point` =
//!   mean over points of the row's Euclidean norm; `l2_element` = mean squared entry; `kl` = mean over
//!   points of KL(g || p) = sum_b g log((g + eps) / (p + eps)) with eps = [`KL_EPSILON`] (terms with g = 0
//!   contribute 0; eps also in the numerator so identical rows give exactly 0, within ~eps per point of
//!   rigging.md's g log(g / (p + eps))); precision / recall of the
//!   influence sets {w >= [`INFLUENCE_THRESHOLD`]} per point, points where either set is empty contribute 0
//!   but still count in the mean (Anymate).
//! - Different skeletons ([`align_weights_ot`]): the exact optimal transport plan T between uniform
//!   measures on the predicted and reference skin carriers (joint positions), cost the Euclidean distance;
//!   the predicted weights become W_pred * M with M = |A| T, whose rows still sum to 1 (rigging.md 1.10).
//! - Weight transfer ([`transfer_weights`]): when meshes differ, weights at reference points come from the
//!   closest point of the other mesh's surface, blending its triangle's corner weights barycentrically.
//! - Labels ([`label_accuracy`]): top-1 / top-3 accuracy of ranked predictions.
//! - Meshes ([`mesh_distance`]): Chamfer distance (not squared, same convention as J2J) and F-score at a
//!   threshold, from seeded surface samples on each mesh and exact point-to-surface distances (BVH).

use super::assignment::{hungarian, uniform_transport};
use super::tokenizer::MERGE_TOLERANCE;
use crate::asset::{Mesh, Skeleton, Skin};
use crate::geometry::{sample_surface, Bvh, GeometryError};
use glam::Vec3;

/// Bone sampling step (RigNet), in the longest-side-1 frame.
pub const BONE_STEP: f32 = 0.005;
/// Default joint-matching threshold in the longest-side-1 frame (Anymate's 0.1 at longest side 2).
pub const JOINT_THRESHOLD: f32 = 0.05;
/// Skin influence threshold (Anymate).
pub const INFLUENCE_THRESHOLD: f32 = 0.05;
/// Epsilon inside the KL logarithm.
pub const KL_EPSILON: f64 = 1e-6;

/// Why a metric cannot be computed.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum MetricError {
    #[error("weights have shape {pred:?} and {gt:?}; they must match")]
    ShapeMismatch { pred: (usize, usize), gt: (usize, usize) },
    #[error("vertex {vertex} has an influence on joint {joint}, but there are only {joints} joints")]
    InfluenceOutOfRange { vertex: usize, joint: usize, joints: usize },
    #[error("{carriers} skin carriers for {joints} weight columns")]
    CarrierCount { carriers: usize, joints: usize },
    #[error("{weights} weight rows for a mesh of {vertices} vertices")]
    WeightRows { weights: usize, vertices: usize },
    #[error(transparent)]
    Geometry(#[from] GeometryError),
}

/// Joint positions and bones (parent, child) of a skeleton, the input of the skeleton distances.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SkeletonPoints {
    pub joints: Vec<Vec3>,
    pub bones: Vec<[usize; 2]>,
}

impl SkeletonPoints {
    /// One bone per joint whose parent exists.
    pub fn from_skeleton(skeleton: &Skeleton) -> Self {
        let joints: Vec<Vec3> = skeleton.joints.iter().map(|j| j.rest_position).collect();
        let bones = skeleton
            .joints
            .iter()
            .enumerate()
            .filter_map(|(c, j)| j.parent.filter(|&p| p < joints.len() && p != c).map(|p| [p, c]))
            .collect();
        SkeletonPoints { joints, bones }
    }

    /// Merges joints closer than `tolerance`: each joint joins the first earlier kept joint in range (in
    /// index order), bones are remapped, self-loops and duplicate bones dropped (MagicArticulate's
    /// `merge_duplicate_joints_and_fix_bones`).
    pub fn merged(&self, tolerance: f32) -> Self {
        let mut kept: Vec<Vec3> = Vec::new();
        let mut representative = Vec::with_capacity(self.joints.len());
        for &p in &self.joints {
            match kept.iter().position(|&k| k.distance(p) < tolerance) {
                Some(k) => representative.push(k),
                None => {
                    representative.push(kept.len());
                    kept.push(p);
                }
            }
        }
        let mut bones: Vec<[usize; 2]> = Vec::new();
        for &[a, b] in &self.bones {
            let bone = [representative[a], representative[b]];
            if bone[0] != bone[1] && !bones.contains(&bone) {
                bones.push(bone);
            }
        }
        SkeletonPoints { joints: kept, bones }
    }

    /// RigNet's `sample_bone` for every bone: n = round(length / step), the n + 1 points at i / n of the
    /// way from head to tail (a bone shorter than step / 2 gives its head only). A joint on no bone (an
    /// isolated root of a forest) adds its own position, so that J2B(S, S) = 0 also for forests; RigNet's
    /// trees never have one, so this does not change its numbers.
    pub fn bone_samples(&self) -> Vec<Vec3> {
        let mut on_bone = vec![false; self.joints.len()];
        for &[a, b] in &self.bones {
            (on_bone[a], on_bone[b]) = (true, true);
        }
        let mut samples: Vec<Vec3> =
            (0..self.joints.len()).filter(|&j| !on_bone[j]).map(|j| self.joints[j]).collect();
        for &[head, tail] in &self.bones {
            let (p, c) = (self.joints[head], self.joints[tail]);
            let n = (p.distance(c) / BONE_STEP).round() as usize;
            if n == 0 {
                samples.push(p);
                continue;
            }
            samples.extend((0..n).map(|i| p + (c - p) * (i as f32 / n as f32)));
            samples.push(c); // exactly, so a skeleton's joints lie on its own samples
        }
        samples
    }
}

/// Mean over `from` of the distance to the nearest point of `to` (f64 accumulation).
fn mean_nearest(from: &[Vec3], to: &[Vec3]) -> f64 {
    let total: f64 = from
        .iter()
        .map(|&a| to.iter().map(|&b| a.distance_squared(b)).fold(f32::INFINITY, f32::min).sqrt() as f64)
        .sum();
    total / from.len() as f64
}

/// Symmetric Chamfer distance 0.5 (mean NN a->b + mean NN b->a), not squared; `None` if either is empty.
pub fn chamfer(a: &[Vec3], b: &[Vec3]) -> Option<f64> {
    if a.is_empty() || b.is_empty() {
        return None;
    }
    Some(0.5 * (mean_nearest(a, b) + mean_nearest(b, a)))
}

/// CD-J2J, CD-J2B, CD-B2B, each x100.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SkeletonDistances {
    pub j2j: f64,
    pub j2b: f64,
    pub b2b: f64,
}

/// Skeleton distances after merging both sides within [`MERGE_TOLERANCE`]; `None` when either side has
/// no joints (a failure case, to be counted as such).
pub fn skeleton_distances(pred: &SkeletonPoints, gt: &SkeletonPoints) -> Option<SkeletonDistances> {
    let (pred, gt) = (pred.merged(MERGE_TOLERANCE), gt.merged(MERGE_TOLERANCE));
    let (pred_samples, gt_samples) = (pred.bone_samples(), gt.bone_samples());
    let j2j = chamfer(&pred.joints, &gt.joints)?;
    if pred_samples.is_empty() || gt_samples.is_empty() {
        return None;
    }
    let j2b = 0.5 * (mean_nearest(&pred.joints, &gt_samples) + mean_nearest(&gt.joints, &pred_samples));
    let b2b = chamfer(&pred_samples, &gt_samples)?;
    Some(SkeletonDistances { j2j: 100.0 * j2j, j2b: 100.0 * j2b, b2b: 100.0 * b2b })
}

/// Joint precision / recall / IoU under a one-to-one matching.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointMatch {
    /// Matched pairs closer than the threshold.
    pub true_positives: usize,
    pub precision: f64,
    pub recall: f64,
    /// 2 TP / (|P| + |G|) (Anymate's "IoU", which is the Dice / F1 score).
    pub iou: f64,
}

/// Hungarian matching of predicted to reference joints on Euclidean distance; a pair counts when closer
/// than `threshold`. Empty sides give zeros (and 1 for an empty-vs-empty IoU).
///
/// Assignments of equal total distance can count different pairs (joints on a grid tie often), so the
/// cost is whole micro-units of distance, scaled so that one unit outweighs every pair's tie-break of 1
/// for reaching `threshold` or beyond: integer sums are exact in any order, and of the assignments with
/// the least (rounded) total distance the one with the most close pairs wins, whatever the joint order.
pub fn match_joints(pred: &[Vec3], gt: &[Vec3], threshold: f32) -> JointMatch {
    let unit = (pred.len().min(gt.len()) + 1) as f64;
    let cost: Vec<f64> = pred
        .iter()
        .flat_map(|&p| gt.iter().map(move |&g| p.distance(g)))
        .map(|d| (d as f64 * 1e6).round() * unit + if d < threshold { 0.0 } else { 1.0 })
        .collect();
    let assignment = hungarian(&cost, pred.len(), gt.len());
    let true_positives = assignment
        .iter()
        .enumerate()
        .filter(|&(p, g)| g.is_some_and(|g| pred[p].distance(gt[g]) < threshold))
        .count();
    let ratio = |num: usize, den: usize| if den == 0 { 0.0 } else { num as f64 / den as f64 };
    let iou =
        if pred.is_empty() && gt.is_empty() { 1.0 } else { ratio(2 * true_positives, pred.len() + gt.len()) };
    JointMatch {
        true_positives,
        precision: ratio(true_positives, pred.len()),
        recall: ratio(true_positives, gt.len()),
        iou,
    }
}

/// Dense skinning weights, `points x joints`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseWeights {
    pub points: usize,
    pub joints: usize,
    pub values: Vec<f32>,
}

impl DenseWeights {
    pub fn zeros(points: usize, joints: usize) -> Self {
        DenseWeights { points, joints, values: vec![0.0; points * joints] }
    }

    /// Scatters a sparse skin over `joints` columns; repeated influences on a joint add up.
    pub fn from_skin(skin: &Skin, joints: usize) -> Result<Self, MetricError> {
        let mut dense = DenseWeights::zeros(skin.influences.len(), joints);
        for (v, influences) in skin.influences.iter().enumerate() {
            for inf in influences {
                let j = inf.joint as usize;
                if j >= joints {
                    return Err(MetricError::InfluenceOutOfRange { vertex: v, joint: j, joints });
                }
                dense.values[v * joints + j] += inf.weight;
            }
        }
        Ok(dense)
    }

    pub fn row(&self, point: usize) -> &[f32] {
        &self.values[point * self.joints..(point + 1) * self.joints]
    }

    /// The columns listed in `columns`, in that order (for restricting to a deform skeleton).
    pub fn select_columns(&self, columns: &[usize]) -> Self {
        let values = (0..self.points).flat_map(|p| columns.iter().map(move |&c| self.row(p)[c])).collect();
        DenseWeights { points: self.points, joints: columns.len(), values }
    }
}

/// Skinning errors between a prediction and the reference on the same points and joints.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SkinMetrics {
    pub l1_point: f64,
    pub l1_element: f64,
    pub l2_point: f64,
    pub l2_element: f64,
    pub kl: f64,
    pub precision: f64,
    pub recall: f64,
}

/// The section-1.9 skinning metrics (definitions in the module docs). Zero points give all zeros.
pub fn skin_metrics(pred: &DenseWeights, gt: &DenseWeights) -> Result<SkinMetrics, MetricError> {
    if (pred.points, pred.joints) != (gt.points, gt.joints) {
        return Err(MetricError::ShapeMismatch {
            pred: (pred.points, pred.joints),
            gt: (gt.points, gt.joints),
        });
    }
    let (mut l1, mut l2_point, mut l2_sq, mut kl, mut precision, mut recall) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..gt.points {
        let (p, g) = (pred.row(i), gt.row(i));
        let mut row_sq = 0.0f64;
        let (mut both, mut in_pred, mut in_gt) = (0usize, 0usize, 0usize);
        for (&pb, &gb) in p.iter().zip(g) {
            let (pb, gb) = (pb as f64, gb as f64);
            l1 += (pb - gb).abs();
            row_sq += (pb - gb) * (pb - gb);
            if gb > 0.0 {
                kl += gb * ((gb + KL_EPSILON) / (pb.max(0.0) + KL_EPSILON)).ln();
            }
            let (ip, ig) = (pb >= INFLUENCE_THRESHOLD as f64, gb >= INFLUENCE_THRESHOLD as f64);
            both += (ip && ig) as usize;
            in_pred += ip as usize;
            in_gt += ig as usize;
        }
        l2_point += row_sq.sqrt();
        l2_sq += row_sq;
        if in_pred > 0 && in_gt > 0 {
            precision += both as f64 / in_pred as f64;
            recall += both as f64 / in_gt as f64;
        }
    }
    let points = gt.points.max(1) as f64;
    let entries = (gt.points * gt.joints).max(1) as f64;
    Ok(SkinMetrics {
        l1_point: l1 / points,
        l1_element: l1 / entries,
        l2_point: l2_point / points,
        l2_element: l2_sq / entries,
        kl: kl / points,
        precision: precision / points,
        recall: recall / points,
    })
}

/// Predicted weights carried onto the reference joints by optimal transport, and the W1 cost.
#[derive(Debug, Clone, PartialEq)]
pub struct OtAlignment {
    pub weights: DenseWeights,
    /// Wasserstein-1 distance between the uniform measures on the two carrier sets.
    pub w1: f64,
}

/// Aligns `pred` (columns carried at `pred_carriers`) to the reference carriers `gt_carriers`
/// (rigging.md 1.10, uniform masses, Euclidean cost, exact plan).
pub fn align_weights_ot(
    pred: &DenseWeights,
    pred_carriers: &[Vec3],
    gt_carriers: &[Vec3],
) -> Result<OtAlignment, MetricError> {
    if pred_carriers.len() != pred.joints {
        return Err(MetricError::CarrierCount { carriers: pred_carriers.len(), joints: pred.joints });
    }
    let (a, b) = (pred_carriers.len(), gt_carriers.len());
    let cost: Vec<f64> =
        pred_carriers.iter().flat_map(|&p| gt_carriers.iter().map(move |&g| p.distance(g) as f64)).collect();
    let plan = uniform_transport(&cost, a, b);
    let mut weights = DenseWeights::zeros(pred.points, b);
    for point in 0..pred.points {
        let row = pred.row(point);
        let out = &mut weights.values[point * b..(point + 1) * b];
        for (i, &w) in row.iter().enumerate().filter(|&(_, &w)| w != 0.0) {
            for (j, o) in out.iter_mut().enumerate() {
                *o += (w as f64 * a as f64 * plan.mass[i * b + j]) as f32;
            }
        }
    }
    Ok(OtAlignment { weights, w1: plan.cost })
}

/// Weights of `source` (rows = vertices of `source_mesh`) at each of `targets`, by the closest point on
/// `source_mesh` (its BVH) and barycentric interpolation of the three corner rows.
pub fn transfer_weights(
    source_mesh: &Mesh,
    source_bvh: &Bvh,
    source: &DenseWeights,
    targets: &[Vec3],
) -> Result<DenseWeights, MetricError> {
    if source.points != source_mesh.positions.len() {
        return Err(MetricError::WeightRows {
            weights: source.points,
            vertices: source_mesh.positions.len(),
        });
    }
    let mut out = DenseWeights::zeros(targets.len(), source.joints);
    for (t, &p) in targets.iter().enumerate() {
        let closest = source_bvh.closest_point(p);
        let Some(tri) = source_mesh.triangles.get(closest.triangle as usize) else { continue };
        let row = &mut out.values[t * source.joints..(t + 1) * source.joints];
        for (&corner, b) in tri.iter().zip(closest.barycentric.to_array()) {
            for (o, &w) in row.iter_mut().zip(source.row(corner as usize)) {
                *o += b * w;
            }
        }
    }
    Ok(out)
}

/// Surface distance between two meshes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MeshDistance {
    pub chamfer: f64,
    /// Fraction of samples on the prediction within the threshold of the reference surface.
    pub precision: f64,
    /// Fraction of samples on the reference within the threshold of the predicted surface.
    pub recall: f64,
    pub fscore: f64,
}

/// Chamfer distance and F-score at `threshold` between `pred` and `gt`, from `samples` seeded surface
/// samples per mesh and exact distances to the other surface.
pub fn mesh_distance(
    pred: &Mesh,
    gt: &Mesh,
    samples: usize,
    threshold: f32,
    seed: u64,
) -> Result<MeshDistance, MetricError> {
    let pred_bvh = Bvh::build(&pred.positions, &pred.triangles)?;
    let gt_bvh = Bvh::build(&gt.positions, &gt.triangles)?;
    let on_pred = sample_surface(&pred.positions, &pred.triangles, samples, seed)?;
    let on_gt = sample_surface(&gt.positions, &gt.triangles, samples, seed.wrapping_add(1))?;
    let distances = |points: &[Vec3], bvh: &Bvh| -> Vec<f32> {
        points.iter().map(|&p| bvh.closest_point(p).distance).collect()
    };
    let (to_gt, to_pred) = (distances(&on_pred.points, &gt_bvh), distances(&on_gt.points, &pred_bvh));
    let mean = |d: &[f32]| d.iter().map(|&x| x as f64).sum::<f64>() / d.len().max(1) as f64;
    let within = |d: &[f32]| d.iter().filter(|&&x| x <= threshold).count() as f64 / d.len().max(1) as f64;
    let (precision, recall) = (within(&to_gt), within(&to_pred));
    let fscore = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    Ok(MeshDistance { chamfer: 0.5 * (mean(&to_gt) + mean(&to_pred)), precision, recall, fscore })
}

/// Top-1 and top-3 accuracy: `ranked[j]` lists joint j's predicted labels, best first.
pub fn label_accuracy(ranked: &[Vec<String>], truth: &[String]) -> (f64, f64) {
    let n = ranked.len().min(truth.len());
    if n == 0 {
        return (0.0, 0.0);
    }
    let hits = |k: usize| ranked.iter().zip(truth).filter(|(r, t)| r.iter().take(k).any(|l| l == *t)).count();
    (hits(1) as f64 / n as f64, hits(3) as f64 / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A random tree on distinct lattice points 0.1 apart (so nearest neighbours are unambiguous).
    fn arb_points(max: usize) -> impl Strategy<Value = SkeletonPoints> {
        proptest::sample::subsequence((0..512).collect::<Vec<usize>>(), 2..=max)
            .prop_shuffle()
            .prop_flat_map(|cells| {
                let n = cells.len();
                let parents: Vec<BoxedStrategy<usize>> = (1..n).map(|j| (0..j).boxed()).collect();
                (Just(cells), parents)
            })
            .prop_map(|(cells, parents)| {
                let joints = cells
                    .iter()
                    .map(|&c| Vec3::new((c % 8) as f32, (c / 8 % 8) as f32, (c / 64) as f32) * 0.1 - 0.35)
                    .collect();
                let bones = parents.iter().enumerate().map(|(j, &p)| [p, j + 1]).collect();
                SkeletonPoints { joints, bones }
            })
    }

    fn reordered(s: &SkeletonPoints, perm: &[usize]) -> SkeletonPoints {
        let mut new_index = vec![0; perm.len()];
        for (i, &old) in perm.iter().enumerate() {
            new_index[old] = i;
        }
        SkeletonPoints {
            joints: perm.iter().map(|&old| s.joints[old]).collect(),
            bones: s.bones.iter().rev().map(|&[a, b]| [new_index[a], new_index[b]]).collect(),
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-4 * (1.0 + a.abs().max(b.abs()))
    }

    proptest! {
        #[test]
        fn identical_skeletons_are_at_distance_zero(s in arb_points(30)) {
            let d = skeleton_distances(&s, &s).unwrap();
            prop_assert_eq!((d.j2j, d.j2b, d.b2b), (0.0, 0.0, 0.0));
            let m = match_joints(&s.joints, &s.joints, JOINT_THRESHOLD);
            prop_assert_eq!((m.precision, m.recall, m.iou), (1.0, 1.0, 1.0));
        }

        #[test]
        fn distances_are_symmetric(a in arb_points(20), b in arb_points(20)) {
            let (ab, ba) = (skeleton_distances(&a, &b).unwrap(), skeleton_distances(&b, &a).unwrap());
            prop_assert!(close(ab.j2j, ba.j2j) && close(ab.j2b, ba.j2b) && close(ab.b2b, ba.b2b));
            let (m, n) = (match_joints(&a.joints, &b.joints, 0.15), match_joints(&b.joints, &a.joints, 0.15));
            prop_assert_eq!(m.true_positives, n.true_positives);
            prop_assert_eq!(m.precision, n.recall);
        }

        #[test]
        fn distances_do_not_depend_on_joint_order(a in arb_points(20), b in arb_points(20), seed in any::<u64>()) {
            let mut perm: Vec<usize> = (0..a.joints.len()).collect();
            let mut state = seed;
            for i in (1..perm.len()).rev() {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                perm.swap(i, (state >> 33) as usize % (i + 1));
            }
            let shuffled = reordered(&a, &perm);
            let (x, y) = (skeleton_distances(&a, &b).unwrap(), skeleton_distances(&shuffled, &b).unwrap());
            prop_assert!(close(x.j2j, y.j2j) && close(x.j2b, y.j2b) && close(x.b2b, y.b2b));
            let (m, n) = (match_joints(&a.joints, &b.joints, 0.15), match_joints(&shuffled.joints, &b.joints, 0.15));
            prop_assert_eq!(m.true_positives, n.true_positives);
        }

        /// Shifting every joint by a vector of length d < half the lattice spacing gives J2J = d exactly
        /// (x100), and the shifted joints all match within d + a hair.
        #[test]
        fn shifted_skeleton_has_j2j_equal_to_the_shift(s in arb_points(20), dir in proptest::array::uniform3(-1.0f32..1.0), d in 0.001f32..0.04) {
            let dir = Vec3::from(dir);
            prop_assume!(dir.length() > 0.1);
            let shift = dir.normalize() * d;
            let moved = SkeletonPoints { joints: s.joints.iter().map(|&p| p + shift).collect(), bones: s.bones.clone() };
            let dist = skeleton_distances(&moved, &s).unwrap();
            prop_assert!((dist.j2j - 100.0 * d as f64).abs() < 1e-4);
            prop_assert!(dist.j2b <= dist.j2j + 1e-4);
            prop_assert_eq!(match_joints(&moved.joints, &s.joints, d + 1e-4).true_positives, s.joints.len());
            prop_assert_eq!(match_joints(&moved.joints, &s.joints, d * 0.99).true_positives, 0);
        }
    }

    #[test]
    fn bone_samples_follow_rignet() {
        let s = SkeletonPoints {
            joints: vec![Vec3::ZERO, Vec3::X * 0.1, Vec3::X * 0.1 + Vec3::Y * 0.001],
            bones: vec![[0, 1], [1, 2]],
        };
        let samples = s.bone_samples();
        assert_eq!(samples.len(), 21 + 1);
        assert_eq!(samples[0], Vec3::ZERO);
        assert!((samples[20] - Vec3::X * 0.1).length() < 1e-7);
        let merged = s.merged(MERGE_TOLERANCE);
        assert_eq!(merged.joints.len(), 2);
        assert_eq!(merged.bones, vec![[0, 1]]);
    }

    fn weights(rows: &[&[f32]]) -> DenseWeights {
        DenseWeights { points: rows.len(), joints: rows[0].len(), values: rows.concat() }
    }

    #[test]
    fn skin_metrics_on_a_known_case() {
        let gt = weights(&[&[1.0, 0.0], &[0.5, 0.5]]);
        let same = skin_metrics(&gt, &gt).unwrap();
        assert_eq!((same.l1_point, same.l1_element, same.l2_point, same.kl), (0.0, 0.0, 0.0, 0.0));
        assert_eq!((same.precision, same.recall), (1.0, 1.0));
        let pred = weights(&[&[0.0, 1.0], &[0.5, 0.5]]);
        let m = skin_metrics(&pred, &gt).unwrap();
        assert!((m.l1_point - 1.0).abs() < 1e-12);
        assert!((m.l1_element - 0.5).abs() < 1e-12);
        assert!((m.l2_point - 2f64.sqrt() / 2.0).abs() < 1e-12);
        assert!((m.l2_element - 0.5).abs() < 1e-12);
        assert!((m.kl - 0.5 * ((1.0 + KL_EPSILON) / KL_EPSILON).ln()).abs() < 1e-6);
        assert_eq!((m.precision, m.recall), (0.5, 0.5));
        assert!(matches!(skin_metrics(&pred, &weights(&[&[1.0]])), Err(MetricError::ShapeMismatch { .. })));
    }

    #[test]
    fn ot_alignment_moves_weights_to_the_nearest_equivalent_joint() {
        let gt_carriers = [Vec3::ZERO, Vec3::X];
        // The prediction lists the same joints in the other order, plus nothing else.
        let pred = weights(&[&[0.0, 1.0], &[0.3, 0.7]]);
        let aligned = align_weights_ot(&pred, &[Vec3::X, Vec3::ZERO], &gt_carriers).unwrap();
        assert_eq!(aligned.weights, weights(&[&[1.0, 0.0], &[0.7, 0.3]]));
        assert_eq!(aligned.w1, 0.0);
        // Three predicted joints onto two: every row still sums to 1.
        let pred3 = weights(&[&[0.2, 0.3, 0.5]]);
        let aligned = align_weights_ot(&pred3, &[Vec3::ZERO, Vec3::X * 0.5, Vec3::X], &gt_carriers).unwrap();
        assert!((aligned.weights.values.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(aligned.w1 > 0.0);
    }

    fn quad(offset: Vec3) -> Mesh {
        let positions =
            vec![Vec3::ZERO, Vec3::X, Vec3::X + Vec3::Y, Vec3::Y].into_iter().map(|p| p + offset).collect();
        Mesh { positions, triangles: vec![[0, 1, 2], [0, 2, 3]], ..Default::default() }
    }

    #[test]
    fn transferred_weights_interpolate_barycentrically() {
        let mesh = quad(Vec3::ZERO);
        let bvh = Bvh::build(&mesh.positions, &mesh.triangles).unwrap();
        // Joint 0's weight is x, joint 1's is 1 - x: linear, so interpolation reproduces it exactly.
        let source = weights(&[&[0.0, 1.0], &[1.0, 0.0], &[1.0, 0.0], &[0.0, 1.0]]);
        let targets = [Vec3::new(0.25, 0.5, 0.1), Vec3::new(0.9, 0.2, -0.3), Vec3::new(2.0, 0.5, 0.0)];
        let moved = transfer_weights(&mesh, &bvh, &source, &targets).unwrap();
        for (t, expected) in [0.25f32, 0.9, 1.0].iter().enumerate() {
            assert!(
                (moved.row(t)[0] - expected).abs() < 1e-5
                    && (moved.row(t)[1] - (1.0 - expected)).abs() < 1e-5
            );
        }
    }

    #[test]
    fn mesh_distance_is_zero_for_identical_meshes_and_sees_a_shift() {
        let a = quad(Vec3::ZERO);
        let same = mesh_distance(&a, &a, 2000, 0.01, 7).unwrap();
        assert!(same.chamfer < 1e-6 && same.fscore == 1.0, "{same:?}");
        let shifted = mesh_distance(&quad(Vec3::Z * 0.02), &a, 2000, 0.01, 7).unwrap();
        assert!((shifted.chamfer - 0.02).abs() < 1e-5 && shifted.fscore == 0.0, "{shifted:?}");
        let ab = mesh_distance(&quad(Vec3::X * 0.5), &a, 2000, 0.01, 7).unwrap();
        let ba = mesh_distance(&a, &quad(Vec3::X * 0.5), 2000, 0.01, 7).unwrap();
        assert!((ab.precision - ba.recall).abs() < 0.05 && ab.chamfer > 0.0);
    }

    #[test]
    fn label_accuracy_counts_top_one_and_three() {
        let ranked: Vec<Vec<String>> = [["Hips", "Spine", "Neck"], ["Head", "Neck", "Spine"]]
            .iter()
            .map(|r| r.iter().map(|s| s.to_string()).collect())
            .collect();
        let truth = ["Hips".to_string(), "Spine".to_string()];
        assert_eq!(label_accuracy(&ranked, &truth), (0.5, 1.0));
    }
}
