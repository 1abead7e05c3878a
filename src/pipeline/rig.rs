//! Learned rigging of a user's mesh (`rigel rig`). Today: skin-only mode, D_skin
//! ([`crate::models::skin_decoder`]) weighting the mesh's own vertices for a given skeleton, beside the
//! bone-heat [`super::skin`]. Mesh-only mode (a skeleton decoded from the mesh) needs D_skel, which does
//! not exist yet.
//!
//! Steps: the skinned joints are chosen as [`super::skin`] chooses them; mesh and skeleton move into the
//! TRELLIS frame by the mesh's normalisation (the result maps back: the output keeps the user's geometry
//! and placement); the surface is voxelised and the model's feature lifting runs on the voxel centres and
//! the vertices (the config the model was trained with: [`RigModel::records`]); bone features are the
//! Voronoi means of the vertex features; D_skin weights the vertices in chunks of [`VERTEX_CHUNK`] (no
//! point attends to another, so the chunking changes nothing); each vertex keeps its top 4 weights,
//! renormalised.
//!
//! A model file is one safetensors file: the weights (any of F32/F16/BF16) and, in its metadata, the
//! decoder's config (`skin_decoder`) and the records' build config (`record_config`).

use std::collections::HashMap;
use std::path::Path;

use glam::{Vec2, Vec3};

use super::skin::{bind, skinned_joints, SkinReport};
use crate::asset::{Influence, RiggedAsset, Skin};
use crate::dataset::RecordConfig;
use crate::features::{GeometricBackbone, Lifter};
use crate::geometry::voxel::voxel_centre;
use crate::geometry::{vertex_normals, voxelize_surface, GeometryError};
use crate::models::skin_decoder::{
    joint_bones, points_tensor, voronoi_bone_features, SkinContext, SkinDecoder, SkinDecoderConfig,
};
use crate::nn::io::{parse_tensors, save_tensors_as, IoError, StorageDtype};
use crate::nn::{BuildError, Module, ParamStore, VarBuilder};
use crate::render::RenderError;
use crate::rig::heat::HeatReport;
use crate::tensor::{Tensor, TensorError};

/// Vertices per D_skin call.
pub const VERTEX_CHUNK: usize = 4096;
/// Influences kept per vertex (glTF's JOINTS_0 / WEIGHTS_0).
pub const MAX_INFLUENCES: usize = 4;
/// A joint "moves" a vertex in the report when its weight there is above this.
pub const REPORT_MIN_WEIGHT: f32 = 0.01;

/// Why a mesh could not be rigged.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error("the skeleton source has no skeleton")]
    NoSkeleton,
    #[error("the skeleton has no joints to weight")]
    NoJoints,
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    #[error("feature lifting: {0}")]
    Render(#[from] RenderError),
    #[error(transparent)]
    Tensor(#[from] TensorError),
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{path}: {detail}")]
    Model { path: String, detail: String },
    #[error(transparent)]
    Build(#[from] BuildError),
    #[error("the model gave a non-finite weight")]
    NonFinite,
}

/// A trained D_skin with the feature config it was trained on.
pub struct RigModel {
    pub decoder: SkinDecoder,
    pub records: RecordConfig,
    params: ParamStore,
}

impl RigModel {
    /// Reads a model file (see the module doc); `path` names it in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<RigModel, RigError> {
        let (tensors, meta) = parse_tensors(bytes, path)?;
        let bad = |detail: String| RigError::Model { path: path.display().to_string(), detail };
        let field =
            |key: &str| meta.get(key).ok_or_else(|| bad(format!("no `{key}` metadata: not a rig model")));
        let config: SkinDecoderConfig =
            serde_json::from_str(field("skin_decoder")?).map_err(|e| bad(format!("skin_decoder: {e}")))?;
        let records: RecordConfig =
            serde_json::from_str(field("record_config")?).map_err(|e| bad(format!("record_config: {e}")))?;
        let vb = VarBuilder::from_tensors(tensors, path);
        let decoder = SkinDecoder::new(&vb, config)?;
        let params = vb.finish()?;
        Ok(RigModel { decoder, records, params })
    }

    pub fn load(path: &Path) -> Result<RigModel, RigError> {
        let bytes = std::fs::read(path).map_err(|source| IoError::Io { path: path.to_path_buf(), source })?;
        RigModel::from_bytes(&bytes, path)
    }

    /// A model made of `decoder` (whose parameters are `params`) and its records' config.
    pub fn new(decoder: SkinDecoder, params: ParamStore, records: RecordConfig) -> RigModel {
        RigModel { decoder, records, params }
    }

    /// Writes the model file in `dtype`.
    pub fn save(&self, path: &Path, dtype: StorageDtype) -> Result<(), RigError> {
        let named: Vec<(String, Tensor)> =
            self.params.named_params().into_iter().map(|(n, p)| (n, p.get())).collect();
        let meta = HashMap::from([
            ("skin_decoder".to_string(), serde_json::to_string(&self.decoder.config).expect("serialises")),
            ("record_config".to_string(), serde_json::to_string(&self.records).expect("serialises")),
        ]);
        Ok(save_tensors_as(path, &named, meta, dtype)?)
    }
}

/// `mesh` (its own rig, if any, is replaced) weighted by `model` for `skeleton_source`'s skeleton, with
/// that asset's clips; `all_joints` as in [`super::skin::SkinOptions`].
pub fn skin_learned(
    mesh: &RiggedAsset,
    skeleton_source: &RiggedAsset,
    model: &RigModel,
    all_joints: bool,
) -> Result<(RiggedAsset, SkinReport), RigError> {
    let (skeleton, part, part_joints) =
        skinned_joints(skeleton_source, all_joints).ok_or(RigError::NoSkeleton)?;
    if part.joints.is_empty() {
        return Err(RigError::NoJoints);
    }
    crate::geometry::validate_mesh(&mesh.mesh.positions, &mesh.mesh.triangles)?;
    let mut frame = RiggedAsset::from_mesh(mesh.mesh.clone());
    let to_frame = frame.normalize();
    let positions = &frame.mesh.positions;
    let heads: Vec<Vec3> = part.joints.iter().map(|j| to_frame.transform_point3(j.rest_position)).collect();
    let parents: Vec<Option<usize>> = part.joints.iter().map(|j| j.parent).collect();
    let (heads, tails) = joint_bones(&heads, &parents);

    let records = &model.records;
    let voxels = voxelize_surface(positions, &frame.mesh.triangles, records.resolution)?;
    let centres: Vec<Vec3> = voxels.iter().map(|&v| voxel_centre(v, records.resolution)).collect();
    let lifter = Lifter { backbone: &GeometricBackbone, config: records.lift_config(Vec2::ZERO) };
    let width = lifter.width();
    let (mut lifted, _) = lifter.lift(&frame.mesh, &[&centres, positions])?;
    let vertex_features = lifted.pop().expect("two point sets");
    let surface_features = lifted.pop().expect("two point sets");
    let inputs = SkinContext {
        bone_features: Tensor::from_vec(
            voronoi_bone_features(positions, &vertex_features, &heads, &tails, width),
            &[heads.len(), width],
        )?,
        bone_heads: points_tensor(&heads)?,
        bone_tails: points_tensor(&tails)?,
        surface_positions: points_tensor(&centres)?,
        surface_features: Tensor::from_vec(surface_features, &[centres.len(), width])?,
    };
    let normals = vertex_normals(positions, &frame.mesh.triangles);
    let decoder = &model.decoder;
    let influences = crate::tensor::no_grad(|| -> Result<Vec<Vec<Influence>>, RigError> {
        let (surface, bones) = decoder.encode_context(&inputs)?;
        let mut influences = Vec::with_capacity(positions.len());
        for (points, normals) in positions.chunks(VERTEX_CHUNK).zip(normals.chunks(VERTEX_CHUNK)) {
            let log_w =
                decoder.log_weights(&points_tensor(points)?, &points_tensor(normals)?, &surface, &bones)?;
            for row in log_w.exp().to_vec().chunks_exact(heads.len()) {
                influences.push(top_influences(row)?);
            }
        }
        Ok(influences)
    })?;
    let (asset, vertices_per_joint) =
        bind(mesh, skeleton_source, skeleton, Skin { influences }, &part_joints, REPORT_MIN_WEIGHT);
    Ok((asset, SkinReport { heat: HeatReport::default(), heated: part_joints, vertices_per_joint }))
}

/// The [`MAX_INFLUENCES`] largest weights of a row, renormalised to sum 1.
fn top_influences(row: &[f32]) -> Result<Vec<Influence>, RigError> {
    if row.iter().any(|w| !w.is_finite()) {
        return Err(RigError::NonFinite);
    }
    let mut order: Vec<usize> = (0..row.len()).collect();
    order.sort_by(|&a, &b| row[b].total_cmp(&row[a]).then(a.cmp(&b)));
    order.truncate(MAX_INFLUENCES);
    let total: f32 = order.iter().map(|&j| row[j].max(0.0)).sum();
    Ok(order
        .into_iter()
        .filter(|&j| row[j] > 0.0)
        .map(|j| Influence { joint: j as u32, weight: if total > 0.0 { row[j] / total } else { 0.0 } })
        .collect())
}
