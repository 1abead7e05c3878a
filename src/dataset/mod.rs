//! Training records of the rig-aware autoencoder (rigel3d.md §2.1-2.4, §14): one record per (source
//! asset, augmentation), built from a rigged asset by [`build_record`] and stored as one safetensors file
//! ([`Record::save`], [`Record::load`]); `rigel dataset build` writes a folder of them with a manifest.
//!
//! A record, everything in the TRELLIS frame of the augmented asset (`C` = the lifter's feature width,
//! `J` joints of the deform skeleton in token order, `N` surface samples):
//! - `to_frame [4, 4]`: the row-major affine map from the augmented asset's space to the frame;
//! - `surface_coords [Ns, 3]`, `surface_features [Ns, C]`: the surface voxels at the record's resolution
//!   and their lifted features (the input of E_surf);
//! - `vertex_positions [V, 3]`, `triangles [T, 3]`, `vertex_features [V, C]` (f_v);
//! - `joint_positions [J, 3]`, `joint_parents [J]` (-1 for the root), `joint_features [J, C]`: joint `j`'s
//!   f_b, the weight-averaged vertex features of the vertices it moves (ε = 1e-8, rigel3d.md §2.3);
//! - `skeleton_tokens [4J + 2]`: the tokenizer's sequence, whose joint order the joint tensors follow;
//! - `bone_coords [Nb, 3]`, `bone_features [Nb, C]`: the rasterised bones (the input of E_skel);
//! - `sample_points [N, 3]`, `sample_normals [N, 3]`, `sample_weights [N, J]`: area-uniform surface samples
//!   with their barycentrically interpolated ground-truth weights (rows sum to 1).
//!
//! Integer tensors are stored as f32 (exact below 2^24). Metadata: the source id, licence, split,
//! augmentation index, the build config (grid side, lifting views and size, ...), joint names, the source's content hash and the config hash that decide whether a
//! stored record is up to date.
//!
//! Bones (our definition, rigel3d.md §2.4 rule 5): every parent-child edge is a segment carrying the
//! parent joint's feature (the parent's weights move the geometry along it), and every leaf joint adds a
//! zero-length segment at its head carrying its own, so each joint's weights reach the bone grid.
//!
//! Augmentation `0` is the asset as given; augmentation `a > 0` poses it through its skin with a random
//! pose (every non-root joint rotated by up to `max_pose_degrees`) and then stretches each axis by a
//! factor in `1 ± aspect_jitter`, both seeded by (seed, source id, a).

pub mod build;
pub mod split;

use std::collections::HashMap;
use std::path::Path;

use glam::{Mat4, Vec3};
use serde::{Deserialize, Serialize};

use crate::asset::{RiggedAsset, Skeleton, Skin};
use crate::features::{FeatureBackbone, LiftConfig, LiftTimings, Lifter};
use crate::fs::fnv1a;
use crate::geometry::pose::{pose_asset, Pose};
use crate::geometry::voxel::voxel_centre;
use crate::geometry::{rasterize_bones, sample_surface, voxelize_surface, GeometryError};
use crate::nn::io::{parse_tensors, save_tensors, IoError, StoredTensor};
use crate::render::RenderError;
use crate::rig::tokenizer::{EncodeError, Tokenizer};
use crate::rng::Rng;
use crate::tensor::Tensor;
pub use split::Split;

/// Version of the record layout; a stored record of another version is rebuilt.
pub const RECORD_VERSION: u32 = 3;

/// Why a record could not be built or read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{source_id}: no skeleton with skin weights to learn from")]
    Unrigged { source_id: String },
    #[error("{source_id}: {source}")]
    Geometry { source_id: String, source: GeometryError },
    #[error("{source_id}: feature lifting: {source}")]
    Render { source_id: String, source: RenderError },
    #[error("{source_id}: skeleton tokens: {source}")]
    Tokens { source_id: String, source: EncodeError },
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{path}: not a record of layout version {RECORD_VERSION}: {detail}")]
    Layout { path: String, detail: String },
}

/// Everything that decides a record's contents besides its source.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordConfig {
    /// Voxel grid side: 64 (TRELLIS) or 32 (the tiny profile).
    pub resolution: u32,
    /// Surface samples with ground-truth weights.
    pub samples: usize,
    /// Joint limit of the tokenizer; larger skeletons fail with a reason.
    pub max_joints: usize,
    pub max_pose_degrees: f32,
    pub aspect_jitter: f32,
    /// Feature views and render size of the lifting.
    pub views: u32,
    pub image_size: u32,
    /// Octaves of the lifted position encoding.
    pub frequencies: usize,
    pub seed: u64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        RecordConfig {
            resolution: 64,
            samples: 2048,
            max_joints: 96,
            max_pose_degrees: 30.0,
            aspect_jitter: 0.1,
            views: 24,
            image_size: 256,
            frequencies: 4,
            seed: 0,
        }
    }
}

impl RecordConfig {
    /// A stable hash of the config and the record layout (with the backbone's name), stored in every
    /// record so a changed config rebuilds it.
    pub fn hash(&self, backbone: &str) -> u64 {
        let text = serde_json::to_string(self).expect("config serialises");
        fnv1a(format!("v{RECORD_VERSION} {backbone} {text}").into_bytes())
    }

    /// The lifting of this config with TRELLIS's per-object view offset (random in training records).
    pub fn lift_config(&self, view_offset: glam::Vec2) -> LiftConfig {
        LiftConfig {
            views: self.views,
            image_size: self.image_size,
            view_offset,
            frequencies: self.frequencies,
            visibility_tolerance: 2.0 / self.resolution as f32,
        }
    }
}

/// A rigged asset to build records from, with what the manifest says about it.
#[derive(Clone, Debug)]
pub struct SourceAsset {
    /// Stable identifier (`0ad/skeletal__horse`, `synth/bird/3`).
    pub id: String,
    pub license: String,
    pub split: Split,
    /// Hash of the source's content (file bytes, or a synthetic creature's recipe).
    pub content_hash: u64,
    pub asset: RiggedAsset,
}

/// One training record (see the module doc for the meaning and shape of each field).
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    pub source_id: String,
    pub license: String,
    pub split: Split,
    pub augmentation: usize,
    pub content_hash: u64,
    pub config_hash: u64,
    /// What the record was built with (grid side, lifting views, ...): a model trained on records
    /// prepares its inputs the same way at inference.
    pub config: RecordConfig,
    pub feature_width: usize,
    pub to_frame: Mat4,
    pub surface_coords: Vec<[u32; 3]>,
    pub surface_features: Vec<f32>,
    pub vertex_positions: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    pub vertex_features: Vec<f32>,
    pub joint_names: Vec<String>,
    pub joint_positions: Vec<Vec3>,
    pub joint_parents: Vec<Option<usize>>,
    pub joint_features: Vec<f32>,
    pub skeleton_tokens: Vec<u32>,
    pub bone_coords: Vec<[u32; 3]>,
    pub bone_features: Vec<f32>,
    pub sample_points: Vec<Vec3>,
    pub sample_normals: Vec<Vec3>,
    /// `[N, J]` row-major.
    pub sample_weights: Vec<f32>,
    /// Time of the lifting phases (not stored).
    pub lift_timings: LiftTimings,
}

/// Builds augmentation `augmentation` of `source` (see the module doc).
pub fn build_record(
    source: &SourceAsset,
    augmentation: usize,
    config: &RecordConfig,
    backbone: &dyn FeatureBackbone,
    backbone_name: &str,
) -> Result<Record, DatasetError> {
    let source_id = || source.id.clone();
    let geometry = |e: GeometryError| DatasetError::Geometry { source_id: source_id(), source: e };
    let mut rigged = source.asset.deform_skeleton();
    rigged.skeleton = rigged.skeleton.as_ref().map(joined_into_one_tree);
    let (Some(skeleton), Some(skin)) = (&rigged.skeleton, &rigged.skin) else {
        return Err(DatasetError::Unrigged { source_id: source_id() });
    };
    if skeleton.joints.is_empty() || !skin.influences.iter().flatten().any(|i| i.weight > 0.0) {
        return Err(DatasetError::Unrigged { source_id: source_id() });
    }
    let mut rng = Rng::new(config.seed).split(fnv1a(source.id.bytes())).split(augmentation as u64);
    let mut asset = if augmentation == 0 {
        rigged.clone()
    } else {
        let pose = Pose::random(skeleton, rng.next_u64(), config.max_pose_degrees.to_radians());
        let mut posed = pose_asset(&rigged, &pose).map_err(geometry)?;
        let jitter = config.aspect_jitter;
        let stretch = Vec3::new(rng.uniform(), rng.uniform(), rng.uniform()) * 2.0 * jitter + (1.0 - jitter);
        posed.transform(Mat4::from_scale(stretch));
        posed
    };
    let to_frame = asset.normalize();
    let tokenizer = Tokenizer::new(config.max_joints);
    let skeleton = asset.skeleton.as_ref().expect("rigged above");
    let encoded =
        tokenizer.encode(skeleton).map_err(|e| DatasetError::Tokens { source_id: source_id(), source: e })?;
    let (skeleton, skin) =
        in_sequence_order(skeleton, asset.skin.as_ref().expect("rigged above"), &encoded.order);
    let mesh = &asset.mesh;
    let resolution = config.resolution;
    let surface_coords = voxelize_surface(&mesh.positions, &mesh.triangles, resolution).map_err(geometry)?;
    let centres: Vec<Vec3> = surface_coords.iter().map(|&c| voxel_centre(c, resolution)).collect();
    let view_offset = glam::Vec2::new(rng.uniform(), rng.uniform());
    let lifter = Lifter { backbone, config: config.lift_config(view_offset) };
    let width = lifter.width();
    let (mut lifted, lift_timings) = lifter
        .lift(mesh, &[&centres, &mesh.positions])
        .map_err(|e| DatasetError::Render { source_id: source_id(), source: e })?;
    let vertex_features = lifted.pop().expect("two point sets");
    let surface_features = lifted.pop().expect("two point sets");
    let joints = skeleton.joints.len();
    let joint_features = joint_features(&skin, &vertex_features, width, joints);
    let (segments, segment_joint) = bone_segments(&skeleton);
    let bone_voxels = rasterize_bones(&segments, resolution).map_err(geometry)?;
    let mut bone_features = vec![0.0; bone_voxels.len() * width];
    for (voxel, out) in bone_voxels.iter().zip(bone_features.chunks_exact_mut(width)) {
        for &b in &voxel.bones {
            let j = segment_joint[b as usize];
            for (o, f) in out.iter_mut().zip(&joint_features[j * width..(j + 1) * width]) {
                *o += f / voxel.bones.len() as f32;
            }
        }
    }
    let samples =
        sample_surface(&mesh.positions, &mesh.triangles, config.samples, rng.next_u64()).map_err(geometry)?;
    let mut sample_weights = vec![0.0; samples.len() * joints];
    for (row, influences) in
        sample_weights.chunks_exact_mut(joints).zip(samples.interpolate_skin(&skin).map_err(geometry)?)
    {
        for inf in influences {
            row[inf.joint as usize] += inf.weight;
        }
    }
    Ok(Record {
        source_id: source.id.clone(),
        license: source.license.clone(),
        split: source.split,
        augmentation,
        content_hash: source.content_hash,
        config_hash: config.hash(backbone_name),
        config: *config,
        feature_width: width,
        to_frame,
        surface_coords,
        surface_features,
        vertex_positions: mesh.positions.clone(),
        triangles: mesh.triangles.clone(),
        vertex_features,
        joint_names: skeleton.joints.iter().map(|j| j.name.clone()).collect(),
        joint_positions: skeleton.joints.iter().map(|j| j.rest_position).collect(),
        joint_parents: skeleton.joints.iter().map(|j| j.parent).collect(),
        joint_features,
        skeleton_tokens: encoded.tokens,
        bone_coords: bone_voxels.iter().map(|v| v.coord).collect(),
        bone_features,
        sample_points: samples.points.clone(),
        sample_normals: samples.normals.clone(),
        sample_weights,
        lift_timings,
    })
}

/// A forest joined into one tree, as the tokenizer needs (some recovered hierarchies of the shared data
/// are forests): the largest tree keeps its root, and every other root, nearest first, takes as parent
/// the nearest joint already in the tree (ties to the lower indices).
pub fn joined_into_one_tree(skeleton: &Skeleton) -> Skeleton {
    let roots = skeleton.roots();
    if roots.len() <= 1 {
        return skeleton.clone();
    }
    let joints = &skeleton.joints;
    // The root of each joint's tree; parent links that loop leave a joint without one.
    let root_of: Vec<Option<usize>> = (0..joints.len())
        .map(|mut j| {
            for _ in 0..=joints.len() {
                match joints[j].parent {
                    None => return Some(j),
                    Some(p) if p < joints.len() => j = p,
                    Some(_) => return None,
                }
            }
            None
        })
        .collect();
    let size = |r: usize| root_of.iter().filter(|&&x| x == Some(r)).count();
    let main = *roots.iter().max_by_key(|&&r| (size(r), std::cmp::Reverse(r))).expect("several roots");
    let mut in_tree: Vec<bool> = root_of.iter().map(|&r| r == Some(main)).collect();
    let mut pending: Vec<usize> = roots.into_iter().filter(|&r| r != main).collect();
    let mut joined = skeleton.clone();
    while !pending.is_empty() {
        let (k, parent) = pending
            .iter()
            .enumerate()
            .flat_map(|(k, &r)| {
                let in_tree = &in_tree;
                (0..joints.len()).filter(move |&j| in_tree[j]).map(move |j| (k, r, j))
            })
            .map(|(k, r, j)| (joints[r].rest_position.distance_squared(joints[j].rest_position), r, j, k))
            .min_by(|a, b| a.0.total_cmp(&b.0).then((a.1, a.2).cmp(&(b.1, b.2))))
            .map(|(_, _, j, k)| (k, j))
            .expect("the main tree is not empty");
        let root = pending.remove(k);
        joined.joints[root].parent = Some(parent);
        for (j, r) in root_of.iter().enumerate() {
            if *r == Some(root) {
                in_tree[j] = true;
            }
        }
    }
    joined
}

/// The skeleton and skin with joint `k` being input joint `order[k]` (parents and influences remapped).
fn in_sequence_order(skeleton: &Skeleton, skin: &Skin, order: &[usize]) -> (Skeleton, Skin) {
    let mut new_index = vec![0; order.len()];
    for (k, &j) in order.iter().enumerate() {
        new_index[j] = k;
    }
    let joints = order
        .iter()
        .map(|&j| {
            let mut joint = skeleton.joints[j].clone();
            joint.parent = joint.parent.map(|p| new_index[p]);
            joint
        })
        .collect();
    let mut skin = skin.clone();
    for inf in skin.influences.iter_mut().flatten() {
        inf.joint = new_index[inf.joint as usize] as u32;
    }
    (Skeleton { joints }, skin)
}

/// Per joint, the weight-averaged features of the vertices it moves, `[joints, width]`.
fn joint_features(skin: &Skin, vertex_features: &[f32], width: usize, joints: usize) -> Vec<f32> {
    /// ε of rigel3d.md §2.3.
    const EPSILON: f64 = 1e-8;
    let mut sums = vec![0.0f64; joints * width];
    let mut totals = vec![0.0f64; joints];
    for (v, influences) in skin.influences.iter().enumerate() {
        for inf in influences.iter().filter(|i| i.weight > 0.0) {
            let j = inf.joint as usize;
            totals[j] += inf.weight as f64;
            for (s, f) in
                sums[j * width..(j + 1) * width].iter_mut().zip(&vertex_features[v * width..(v + 1) * width])
            {
                *s += inf.weight as f64 * *f as f64;
            }
        }
    }
    sums.chunks_exact(width)
        .zip(&totals)
        .flat_map(|(row, total)| row.iter().map(move |s| (s / (total + EPSILON)) as f32))
        .collect()
}

/// The bone segments of the module doc and, for each, the joint whose feature it carries.
fn bone_segments(skeleton: &Skeleton) -> (Vec<(Vec3, Vec3)>, Vec<usize>) {
    let children = skeleton.children();
    let mut segments = Vec::new();
    let mut carrier = Vec::new();
    for (j, joint) in skeleton.joints.iter().enumerate() {
        if let Some(p) = joint.parent {
            segments.push((skeleton.joints[p].rest_position, joint.rest_position));
            carrier.push(p);
        }
        if children[j].is_empty() {
            segments.push((joint.rest_position, joint.rest_position));
            carrier.push(j);
        }
    }
    (segments, carrier)
}

fn rows<const N: usize>(values: impl IntoIterator<Item = [f32; N]>) -> Vec<f32> {
    values.into_iter().flatten().collect()
}

impl Record {
    pub fn joints(&self) -> usize {
        self.joint_positions.len()
    }

    /// Writes the record (atomically) as safetensors with its metadata.
    pub fn save(&self, path: &Path) -> Result<(), DatasetError> {
        let c = self.feature_width;
        let coords = |v: &[[u32; 3]]| rows(v.iter().map(|c| c.map(|x| x as f32)));
        let points = |v: &[Vec3]| rows(v.iter().map(|p| p.to_array()));
        let named: Vec<(&str, Vec<f32>, Vec<usize>)> = vec![
            ("to_frame", self.to_frame.transpose().to_cols_array().to_vec(), vec![4, 4]),
            ("surface_coords", coords(&self.surface_coords), vec![self.surface_coords.len(), 3]),
            ("surface_features", self.surface_features.clone(), vec![self.surface_coords.len(), c]),
            ("vertex_positions", points(&self.vertex_positions), vec![self.vertex_positions.len(), 3]),
            ("triangles", coords(&self.triangles), vec![self.triangles.len(), 3]),
            ("vertex_features", self.vertex_features.clone(), vec![self.vertex_positions.len(), c]),
            ("joint_positions", points(&self.joint_positions), vec![self.joints(), 3]),
            (
                "joint_parents",
                self.joint_parents.iter().map(|p| p.map_or(-1.0, |p| p as f32)).collect(),
                vec![self.joints()],
            ),
            ("joint_features", self.joint_features.clone(), vec![self.joints(), c]),
            (
                "skeleton_tokens",
                self.skeleton_tokens.iter().map(|&t| t as f32).collect(),
                vec![self.skeleton_tokens.len()],
            ),
            ("bone_coords", coords(&self.bone_coords), vec![self.bone_coords.len(), 3]),
            ("bone_features", self.bone_features.clone(), vec![self.bone_coords.len(), c]),
            ("sample_points", points(&self.sample_points), vec![self.sample_points.len(), 3]),
            ("sample_normals", points(&self.sample_normals), vec![self.sample_normals.len(), 3]),
            ("sample_weights", self.sample_weights.clone(), vec![self.sample_points.len(), self.joints()]),
        ];
        let tensors = named
            .into_iter()
            .map(|(name, data, shape)| {
                let t = Tensor::from_vec(data, &shape).expect("record tensors match their shapes");
                (name.to_string(), t)
            })
            .collect::<Vec<_>>();
        let metadata = HashMap::from([
            ("record_version".to_string(), RECORD_VERSION.to_string()),
            ("source".to_string(), self.source_id.clone()),
            ("license".to_string(), self.license.clone()),
            ("split".to_string(), self.split.name().to_string()),
            ("augmentation".to_string(), self.augmentation.to_string()),
            ("content_hash".to_string(), format!("{:016x}", self.content_hash)),
            ("config_hash".to_string(), format!("{:016x}", self.config_hash)),
            ("config".to_string(), serde_json::to_string(&self.config).expect("config serialises")),
            ("joint_names".to_string(), serde_json::to_string(&self.joint_names).expect("names serialise")),
        ]);
        save_tensors(path, &tensors, metadata)?;
        Ok(())
    }

    /// Reads a record written by [`Record::save`], checking its layout.
    pub fn load(path: &Path) -> Result<Record, DatasetError> {
        let bytes = std::fs::read(path).map_err(|source| IoError::Io { path: path.to_path_buf(), source })?;
        Record::parse(&bytes, path)
    }

    /// Parses record bytes; `path` names the file in errors.
    pub fn parse(bytes: &[u8], path: &Path) -> Result<Record, DatasetError> {
        let (tensors, meta) = parse_tensors(bytes, path)?;
        let layout = |detail: String| DatasetError::Layout { path: path.display().to_string(), detail };
        if meta.get("record_version").map(String::as_str) != Some(&RECORD_VERSION.to_string()) {
            return Err(layout(format!("record_version {:?}", meta.get("record_version"))));
        }
        let text = |key: &str| meta.get(key).cloned().ok_or_else(|| layout(format!("no `{key}` metadata")));
        let hex =
            |key: &str| u64::from_str_radix(&text(key)?, 16).map_err(|e| layout(format!("`{key}`: {e}")));
        let tensor = |name: &str, cols: Option<usize>| -> Result<&StoredTensor, DatasetError> {
            let t = tensors.get(name).ok_or_else(|| layout(format!("no tensor `{name}`")))?;
            let ok = match cols {
                Some(cols) => t.shape.len() == 2 && t.shape[1] == cols,
                None => t.shape.len() == 1,
            };
            if !ok {
                return Err(layout(format!("`{name}` has shape {:?}", t.shape)));
            }
            Ok(t)
        };
        let features_width = tensors
            .get("vertex_features")
            .and_then(|t| t.shape.get(1).copied())
            .ok_or_else(|| layout("no tensor `vertex_features`".into()))?;
        let count = |name: &str| -> Result<usize, DatasetError> {
            tensors.get(name).map(|t| t.shape[0]).ok_or_else(|| layout(format!("no tensor `{name}`")))
        };
        let joints = count("joint_positions")?;
        let integer = |x: f32| -> Result<u32, DatasetError> {
            (x >= 0.0 && x.fract() == 0.0 && x < 16_777_216.0)
                .then_some(x as u32)
                .ok_or_else(|| layout(format!("{x} is not an index")))
        };
        let coords = |name: &str| -> Result<Vec<[u32; 3]>, DatasetError> {
            tensor(name, Some(3))?
                .data
                .chunks_exact(3)
                .map(|c| Ok([integer(c[0])?, integer(c[1])?, integer(c[2])?]))
                .collect()
        };
        let points = |name: &str| -> Result<Vec<Vec3>, DatasetError> {
            Ok(tensor(name, Some(3))?.data.chunks_exact(3).map(Vec3::from_slice).collect())
        };
        let features = |name: &str, cols: usize| -> Result<Vec<f32>, DatasetError> {
            Ok(tensor(name, Some(cols))?.data.clone())
        };
        let parents = tensor("joint_parents", None)?
            .data
            .iter()
            .map(|&p| if p == -1.0 { Ok(None) } else { integer(p).map(|p| Some(p as usize)) })
            .collect::<Result<Vec<_>, _>>()?;
        let to_frame_rows = tensor("to_frame", Some(4))?;
        let record = Record {
            source_id: text("source")?,
            license: text("license")?,
            split: serde_json::from_value(serde_json::Value::String(text("split")?))
                .map_err(|e| layout(format!("split: {e}")))?,
            augmentation: text("augmentation")?.parse().map_err(|e| layout(format!("augmentation: {e}")))?,
            content_hash: hex("content_hash")?,
            config_hash: hex("config_hash")?,
            config: serde_json::from_str(&text("config")?).map_err(|e| layout(format!("config: {e}")))?,
            feature_width: features_width,
            to_frame: Mat4::from_cols_slice(&to_frame_rows.data).transpose(),
            surface_coords: coords("surface_coords")?,
            surface_features: features("surface_features", features_width)?,
            vertex_positions: points("vertex_positions")?,
            triangles: coords("triangles")?,
            vertex_features: features("vertex_features", features_width)?,
            joint_names: serde_json::from_str(&text("joint_names")?)
                .map_err(|e| layout(format!("joint_names: {e}")))?,
            joint_positions: points("joint_positions")?,
            joint_parents: parents,
            joint_features: features("joint_features", features_width)?,
            skeleton_tokens: tensor("skeleton_tokens", None)?
                .data
                .iter()
                .map(|&t| integer(t))
                .collect::<Result<_, _>>()?,
            bone_coords: coords("bone_coords")?,
            bone_features: features("bone_features", features_width)?,
            sample_points: points("sample_points")?,
            sample_normals: points("sample_normals")?,
            sample_weights: features("sample_weights", joints)?,
            lift_timings: LiftTimings::default(),
        };
        record.check_consistent().map_err(layout)?;
        Ok(record)
    }

    /// Every per-row tensor has the row count of what it describes, and every index is in range.
    fn check_consistent(&self) -> Result<(), String> {
        let (c, j, v) = (self.feature_width, self.joints(), self.vertex_positions.len());
        let expect = [
            ("surface_features", self.surface_features.len(), self.surface_coords.len() * c),
            ("vertex_features", self.vertex_features.len(), v * c),
            ("joint_features", self.joint_features.len(), j * c),
            ("joint_names", self.joint_names.len(), j),
            ("joint_parents", self.joint_parents.len(), j),
            ("bone_features", self.bone_features.len(), self.bone_coords.len() * c),
            ("sample_normals", self.sample_normals.len(), self.sample_points.len()),
            ("sample_weights", self.sample_weights.len(), self.sample_points.len() * j),
            ("skeleton_tokens", self.skeleton_tokens.len(), 4 * j + 2),
        ];
        for (name, got, want) in expect {
            if got != want {
                return Err(format!("`{name}` has {got} values, expected {want}"));
            }
        }
        if [&self.surface_coords, &self.bone_coords]
            .iter()
            .any(|c| c.iter().flatten().any(|&x| x >= self.config.resolution))
        {
            return Err(format!("a voxel lies outside the {}^3 grid", self.config.resolution));
        }
        if self.triangles.iter().flatten().any(|&i| i as usize >= v) {
            return Err("a triangle index is out of range".into());
        }
        if self.joint_parents.iter().flatten().any(|&p| p >= j)
            || self.joint_parents.iter().filter(|p| p.is_none()).count() != 1
        {
            return Err("joint parents do not form one tree".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
