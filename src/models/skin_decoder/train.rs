//! Training D_skin on dataset records ([`crate::dataset::Record`]) with the shared trainer: the bones are
//! the record's joints (ground truth, teacher forcing), the points a fresh random subset of its surface
//! samples each step, the loss the soft cross-entropy `-(1/N) Σ_i Σ_b w_ib log(ŵ_ib + 1e-6)` (rigel3d.md
//! §5); validation reports that loss and the per-point skin L1 (`Σ_b |ŵ - w|`, mean over all samples).

use std::sync::Arc;

use super::{joint_bones, points_tensor, voronoi_bone_features, SkinContext, SkinDecoder};
use crate::dataset::Record;
use crate::rng::Rng;
use crate::tensor::Tensor;
use crate::train::{BoxError, LossTerms, Task};

/// A record's tensors as D_skin reads them, prepared once.
#[derive(Clone)]
pub struct SkinExample {
    pub context: SkinContext,
    /// `[N, 3]` surface samples and normals, `[N, B]` their ground-truth weights.
    pub samples: Tensor,
    pub normals: Tensor,
    pub weights: Tensor,
}

impl SkinExample {
    pub fn from_record(record: &Record) -> Result<Arc<SkinExample>, BoxError> {
        let (heads, tails) = joint_bones(&record.joint_positions, &record.joint_parents);
        let c = record.feature_width;
        let centres: Vec<glam::Vec3> = record
            .surface_coords
            .iter()
            .map(|&v| crate::geometry::voxel::voxel_centre(v, record.config.resolution))
            .collect();
        let context = SkinContext {
            bone_heads: points_tensor(&heads)?,
            bone_tails: points_tensor(&tails)?,
            bone_features: Tensor::from_vec(
                voronoi_bone_features(&record.vertex_positions, &record.vertex_features, &heads, &tails, c),
                &[record.joints(), c],
            )?,
            surface_positions: points_tensor(&centres)?,
            surface_features: Tensor::from_vec(record.surface_features.clone(), &[centres.len(), c])?,
        };
        Ok(Arc::new(SkinExample {
            samples: points_tensor(&record.sample_points)?,
            normals: points_tensor(&record.sample_normals)?,
            weights: Tensor::from_vec(
                record.sample_weights.clone(),
                &[record.sample_points.len(), record.joints()],
            )?,
            context,
        }))
    }
}

/// The D_skin training task.
pub struct SkinTask {
    pub model: SkinDecoder,
    /// Surface samples per asset per step.
    pub points_per_step: usize,
}

/// Soft cross-entropy of predicted log-weights against target weights, mean over points.
fn soft_cross_entropy(log_weights: &Tensor, weights: &Tensor) -> crate::tensor::Result<Tensor> {
    let log_eps = log_weights.exp().add_scalar(1e-6).log();
    Ok(weights.mul(&log_eps)?.sum(-1, false)?.mean_all().neg())
}

impl Task for SkinTask {
    type Example = Arc<SkinExample>;

    fn loss(&self, examples: &[Self::Example], rng: &mut Rng) -> Result<LossTerms, BoxError> {
        let mut total: Option<Tensor> = None;
        for example in examples {
            let n = example.samples.shape()[0];
            let mut order: Vec<usize> = (0..n).collect();
            rng.shuffle(&mut order);
            order.truncate(self.points_per_step.min(n));
            let pick = crate::tensor::IndexTensor::from_slice(&order);
            let (surface, bones) = self.model.encode_context(&example.context)?;
            let points = example.samples.index_select(0, &pick)?;
            let normals = example.normals.index_select(0, &pick)?;
            let log_w = self.model.log_weights(&points, &normals, &surface, &bones)?;
            let loss = soft_cross_entropy(&log_w, &example.weights.index_select(0, &pick)?)?;
            total = Some(match total {
                Some(t) => t.add(&loss)?,
                None => loss,
            });
        }
        let total = total.ok_or("an empty micro-batch")?.scale(1.0 / examples.len() as f32);
        Ok(LossTerms::new().with("skin_ce", total))
    }

    fn validate(&self, examples: &[Self::Example], _rng: &mut Rng) -> Result<Vec<(String, f64)>, BoxError> {
        let (mut ce, mut l1) = (0.0, 0.0);
        for example in examples {
            let (surface, bones) = self.model.encode_context(&example.context)?;
            let log_w = self.model.log_weights(&example.samples, &example.normals, &surface, &bones)?;
            ce += soft_cross_entropy(&log_w, &example.weights)?.item()? as f64;
            l1 += log_w.exp().sub(&example.weights)?.abs().sum(-1, false)?.mean_all().item()? as f64;
        }
        let n = examples.len() as f64;
        Ok(vec![("skin_ce".into(), ce / n), ("skin_l1".into(), l1 / n)])
    }
}
