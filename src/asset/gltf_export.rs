//! Rigged glTF 2.0 export (GLB, or glTF JSON with its buffer in a content-named `.bin` beside it),
//! following the glTF skinning rules (shared/spec/rigging.md section 4):
//! - node 0 holds the mesh and skin with an identity transform, at the scene root;
//! - joints are nodes 1..=J with local translation and rotation (rest rotations where the asset has them,
//!   identity otherwise), under one root: the single root joint, or a `VirtualRoot` node (not a joint)
//!   when the skeleton has several roots; `skin.skeleton` names that root;
//! - each inverse bind matrix is the exact affine inverse of the joint's global transform;
//! - a skeleton without skin weights (a RigNet rig without `skin` lines) is written the same way, but with
//!   the mesh static and the skin used by no node, which is how the importer recognises it;
//! - `JOINTS_0` u16 + `WEIGHTS_0` f32 hold the top 4 influences renormalised to sum to 1 (the residual
//!   folded into the largest so the f32 sum is 1 to within half an ulp); unused slots are joint 0, weight 0;
//! - optional vertex colours (`COLOR_0`, clamped to [0, 1]), the base-colour texture (as an embedded PNG,
//!   when the mesh has UVs);
//! - the asset's clips ([`super::Animation`], already in the joint frames written here) as glTF
//!   animations, and optionally a 2-second clip swinging every joint about its local X axis so viewers show
//!   the rig moving (named `swing`, or `swing_2`, ... when a clip already has that name).
//!
//! The asset is checked first ([`super::sanity::check_asset`]); anything that would make an invalid file
//! (NaN, empty mesh, bad weights, a cyclic hierarchy) is an error and nothing is written.

use super::animation::unique_name;
use super::container::{percent_encode, write_glb};
use super::sanity::{check_asset, Limits};
use super::{Animation, AssetError, RiggedAsset};
use glam::{Affine3A, Mat4, Quat, Vec3};
use serde_json::{json, Value};

/// Export choices.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// Add an animation clip that swings every joint.
    pub animate: bool,
    /// Write `COLOR_0` when the mesh has vertex colours.
    pub vertex_colors: bool,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions { animate: false, vertex_colors: true }
    }
}

/// Swing amplitude of the preview clip.
const SWING_RADIANS: f32 = 0.35;
const SWING_TIMES: [f32; 5] = [0.0, 0.5, 1.0, 1.5, 2.0];
const SWING_FACTORS: [f32; 5] = [0.0, 1.0, 0.0, -1.0, 0.0];

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;

/// The binary buffer and the JSON arrays describing it.
#[derive(Default)]
struct BufferBuilder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl BufferBuilder {
    /// Appends a 4-byte aligned buffer view; returns its index.
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        self.bin.resize(self.bin.len().next_multiple_of(4), 0);
        let mut view = json!({ "buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len() });
        if let Some(t) = target {
            view["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(view);
        self.views.len() - 1
    }

    /// Appends one accessor over a fresh buffer view; returns the accessor index.
    fn accessor(&mut self, bytes: &[u8], target: Option<u32>, mut accessor: Value) -> usize {
        accessor["bufferView"] = json!(self.view(bytes, target));
        self.accessors.push(accessor);
        self.accessors.len() - 1
    }

    fn floats(&mut self, values: &[f32], kind: &str, count: usize, target: Option<u32>) -> usize {
        self.accessor(
            bytemuck::cast_slice(values),
            target,
            json!({ "componentType": FLOAT, "count": count, "type": kind }),
        )
    }
}

fn min_max(values: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let mut lo = vec![f32::INFINITY; width];
    let mut hi = vec![f32::NEG_INFINITY; width];
    for chunk in values.chunks_exact(width) {
        for k in 0..width {
            lo[k] = lo[k].min(chunk[k]);
            hi[k] = hi[k].max(chunk[k]);
        }
    }
    (lo, hi)
}

/// Unit normals for every vertex: the given ones, with zero or missing ones replaced by the
/// area-weighted normal of the adjacent faces (+Y for a vertex with only degenerate faces).
fn unit_normals(asset: &RiggedAsset) -> Vec<Vec3> {
    let mesh = &asset.mesh;
    let mut normals: Vec<Vec3> = mesh.normals.iter().map(|n| n.normalize_or_zero()).collect();
    if normals.contains(&Vec3::ZERO) {
        let mut face = vec![Vec3::ZERO; mesh.positions.len()];
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            let n = (b - a).cross(c - a);
            for &i in t {
                face[i as usize] += n;
            }
        }
        for (n, f) in normals.iter_mut().zip(face) {
            if *n == Vec3::ZERO {
                *n = f.try_normalize().unwrap_or(Vec3::Y);
            }
        }
    }
    normals
}

/// The top 4 influences of each vertex as (joints, weights), weights summing to 1.
fn top4(asset: &RiggedAsset) -> (Vec<u16>, Vec<f32>) {
    let influences = asset.skin.as_ref().map(|s| s.influences.as_slice()).unwrap_or_default();
    let mut joints = Vec::with_capacity(influences.len() * 4);
    let mut weights = Vec::with_capacity(influences.len() * 4);
    for vertex in influences {
        // Sorted by decreasing weight by check_asset.
        let kept = &vertex[..vertex.len().min(4)];
        let total: f64 = kept.iter().map(|i| i.weight as f64).sum();
        let mut w = [0f32; 4];
        let mut j = [0u16; 4];
        for (k, inf) in kept.iter().enumerate() {
            w[k] = (inf.weight as f64 / total) as f32;
            j[k] = inf.joint as u16;
        }
        let rest: f64 = w[1..].iter().map(|&x| x as f64).sum();
        w[0] = (1.0 - rest) as f32;
        joints.extend_from_slice(&j);
        weights.extend_from_slice(&w);
    }
    (joints, weights)
}

/// Builds the glTF JSON (without `buffers`) and the binary buffer.
fn build(asset: &RiggedAsset, options: &ExportOptions) -> Result<(Value, Vec<u8>), AssetError> {
    let mut asset = asset.clone();
    let unlimited = Limits { max_vertices: usize::MAX, max_triangles: usize::MAX };
    check_asset(&mut asset, &unlimited, &mut Vec::new())?;
    let vertices = asset.mesh.positions.len();
    if asset.skin.is_some() && asset.skeleton.is_none() {
        return Err(AssetError::Export("a skin needs a skeleton".into()));
    }
    let joint_count = asset.skeleton.as_ref().map_or(0, |s| s.joints.len());
    if joint_count > u16::MAX as usize {
        return Err(AssetError::Export(format!(
            "{joint_count} joints exceed the 65535 that JOINTS_0 u16 holds"
        )));
    }
    if asset.skeleton.is_some() && joint_count == 0 {
        return Err(AssetError::Export("the skeleton has no joints".into()));
    }

    let mut buffers = BufferBuilder::default();
    let positions: Vec<f32> = asset.mesh.positions.iter().flat_map(|p| p.to_array()).collect();
    let position = buffers.floats(&positions, "VEC3", vertices, Some(ARRAY_BUFFER));
    let (lo, hi) = min_max(&positions, 3);
    buffers.accessors[position]["min"] = json!(lo);
    buffers.accessors[position]["max"] = json!(hi);
    let mut attributes = json!({ "POSITION": position });
    if !asset.mesh.normals.is_empty() {
        let normals: Vec<f32> = unit_normals(&asset).iter().flat_map(|n| n.to_array()).collect();
        attributes["NORMAL"] = json!(buffers.floats(&normals, "VEC3", vertices, Some(ARRAY_BUFFER)));
    }
    if !asset.mesh.uvs.is_empty() {
        let uvs: Vec<f32> = asset.mesh.uvs.iter().flat_map(|t| t.to_array()).collect();
        attributes["TEXCOORD_0"] = json!(buffers.floats(&uvs, "VEC2", vertices, Some(ARRAY_BUFFER)));
    }
    if options.vertex_colors && !asset.mesh.colors.is_empty() {
        let colors: Vec<f32> = asset
            .mesh
            .colors
            .iter()
            .flat_map(|c| c.clamp(glam::Vec4::ZERO, glam::Vec4::ONE).to_array())
            .collect();
        attributes["COLOR_0"] = json!(buffers.floats(&colors, "VEC4", vertices, Some(ARRAY_BUFFER)));
    }
    if asset.skin.is_some() {
        let (joints, weights) = top4(&asset);
        attributes["JOINTS_0"] = json!(buffers.accessor(
            bytemuck::cast_slice(&joints),
            Some(ARRAY_BUFFER),
            json!({ "componentType": UNSIGNED_SHORT, "count": vertices, "type": "VEC4" })
        ));
        attributes["WEIGHTS_0"] = json!(buffers.floats(&weights, "VEC4", vertices, Some(ARRAY_BUFFER)));
    }
    let flat: Vec<u32> = asset.mesh.triangles.iter().flatten().copied().collect();
    // u16 indices when every index is below 65535 (the primitive-restart value is forbidden).
    let indices = if vertices <= u16::MAX as usize {
        let small: Vec<u16> = flat.iter().map(|&i| i as u16).collect();
        buffers.accessor(
            bytemuck::cast_slice(&small),
            Some(ELEMENT_ARRAY_BUFFER),
            json!({ "componentType": UNSIGNED_SHORT, "count": flat.len(), "type": "SCALAR" }),
        )
    } else {
        buffers.accessor(
            bytemuck::cast_slice(&flat),
            Some(ELEMENT_ARRAY_BUFFER),
            json!({ "componentType": UNSIGNED_INT, "count": flat.len(), "type": "SCALAR" }),
        )
    };

    let mut primitive = json!({ "attributes": attributes, "indices": indices, "mode": 4 });
    let mut texture_arrays = None;
    if let Some(texture) = asset.mesh.base_color_texture.as_ref().filter(|t| t.width() > 0 && t.height() > 0)
    {
        if !asset.mesh.uvs.is_empty() {
            let mut png = Vec::new();
            image::DynamicImage::ImageRgba8(texture.clone())
                .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                .map_err(|e| AssetError::Export(format!("cannot encode the base colour texture: {e}")))?;
            let view = buffers.view(&png, None);
            texture_arrays = Some(json!({
                "images": [{ "bufferView": view, "mimeType": "image/png" }],
                "textures": [{ "source": 0 }],
                "materials": [{ "pbrMetallicRoughness": { "baseColorTexture": { "index": 0 }, "metallicFactor": 0.0 } }],
            }));
            primitive["material"] = json!(0);
        }
    }

    let mut mesh_node = json!({ "name": "mesh", "mesh": 0 });
    let mut nodes = vec![];
    let mut scene_nodes = vec![json!(0)];
    let mut skins = vec![];
    let mut animations = vec![];
    if let Some(skeleton) = &asset.skeleton {
        let roots = skeleton.roots();
        let children = skeleton.children();
        let world_rotation: Vec<Quat> = skeleton.joints.iter().map(|j| j.rest_orientation()).collect();
        let mut local = vec![(Vec3::ZERO, Quat::IDENTITY); joint_count];
        for (j, joint) in skeleton.joints.iter().enumerate() {
            let (parent_position, parent_rotation) = match joint.parent {
                Some(p) => (skeleton.joints[p].rest_position, world_rotation[p]),
                None => (Vec3::ZERO, Quat::IDENTITY),
            };
            let inverse = parent_rotation.inverse();
            local[j] = (
                inverse * (joint.rest_position - parent_position),
                (inverse * world_rotation[j]).normalize(),
            );
        }
        // Globals composed from the written local transforms, so the IBMs match the file exactly.
        let mut global: Vec<Option<Affine3A>> = vec![None; joint_count];
        let mut order: Vec<usize> = roots.clone();
        let mut i = 0;
        while i < order.len() {
            let j = order[i];
            let (t, r) = local[j];
            let own = Affine3A::from_rotation_translation(r, t);
            global[j] = Some(match skeleton.joints[j].parent.and_then(|p| global[p]) {
                Some(parent) => parent * own,
                None => own,
            });
            order.extend(children[j].iter().copied());
            i += 1;
        }
        let mut ibms = Vec::with_capacity(joint_count * 16);
        for g in &global {
            let g = g.ok_or_else(|| AssetError::Export("a joint is unreachable from the roots".into()))?;
            ibms.extend_from_slice(&Mat4::from(g.inverse()).to_cols_array());
        }
        let ibm = buffers.floats(&ibms, "MAT4", joint_count, None);
        for (j, joint) in skeleton.joints.iter().enumerate() {
            let (t, r) = local[j];
            let mut node =
                json!({ "name": joint.name, "translation": t.to_array(), "rotation": r.to_array() });
            if !children[j].is_empty() {
                node["children"] = json!(children[j].iter().map(|&c| c + 1).collect::<Vec<_>>());
            }
            nodes.push(node);
        }
        let skeleton_root = if roots.len() == 1 {
            roots[0] + 1
        } else {
            nodes.push(json!({ "name": "VirtualRoot", "children": roots.iter().map(|&r| r + 1).collect::<Vec<_>>() }));
            joint_count + 1
        };
        scene_nodes.push(json!(skeleton_root));
        skins.push(json!({
            "name": "skin",
            "joints": (1..=joint_count).collect::<Vec<_>>(),
            "inverseBindMatrices": ibm,
            "skeleton": skeleton_root,
        }));
        if asset.skin.is_some() {
            mesh_node["skin"] = json!(0);
        }
        for animation in &asset.animations {
            animations.push(clip_json(animation, &mut buffers, joint_count)?);
        }
        if options.animate {
            let times = buffers.floats(&SWING_TIMES, "SCALAR", SWING_TIMES.len(), None);
            buffers.accessors[times]["min"] = json!([SWING_TIMES[0]]);
            buffers.accessors[times]["max"] = json!([SWING_TIMES[SWING_TIMES.len() - 1]]);
            let mut samplers = vec![];
            let mut channels = vec![];
            for (j, &(_, rest)) in local.iter().enumerate() {
                let keys: Vec<f32> = SWING_FACTORS
                    .iter()
                    .flat_map(|f| (rest * Quat::from_rotation_x(f * SWING_RADIANS)).normalize().to_array())
                    .collect();
                let output = buffers.floats(&keys, "VEC4", SWING_TIMES.len(), None);
                channels.push(
                    json!({ "sampler": samplers.len(), "target": { "node": j + 1, "path": "rotation" } }),
                );
                samplers.push(json!({ "input": times, "output": output, "interpolation": "LINEAR" }));
            }
            let taken: Vec<&str> = asset.animations.iter().map(|a| a.name.as_str()).collect();
            let name = unique_name("swing", &taken);
            animations.push(json!({ "name": name, "samplers": samplers, "channels": channels }));
        }
    }
    if asset.skeleton.is_none() && !asset.animations.is_empty() {
        return Err(AssetError::Export(format!("{} clips but no skeleton to drive", asset.animations.len())));
    }
    nodes.insert(0, mesh_node);

    let mut root = json!({
        "asset": { "version": "2.0", "generator": concat!("Rigel ", env!("CARGO_PKG_VERSION")) },
        "scene": 0,
        "scenes": [{ "nodes": scene_nodes }],
        "nodes": nodes,
        "meshes": [{ "name": "mesh", "primitives": [primitive] }],
        "bufferViews": buffers.views,
        "accessors": buffers.accessors,
    });
    if !skins.is_empty() {
        root["skins"] = json!(skins);
    }
    if !animations.is_empty() {
        root["animations"] = json!(animations);
    }
    if let Some(Value::Object(arrays)) = texture_arrays {
        for (key, value) in arrays {
            root[key] = value;
        }
    }
    Ok((root, buffers.bin))
}

/// One clip as a glTF animation: a sampler per channel (channels with equal key times share the input
/// accessor), joint `j` being node `j + 1`. Checked first, so a bad clip is an error, not an invalid file.
fn clip_json(animation: &Animation, buffers: &mut BufferBuilder, joints: usize) -> Result<Value, AssetError> {
    let mut samplers = Vec::with_capacity(animation.channels.len());
    let mut channels = Vec::with_capacity(animation.channels.len());
    let mut targets = Vec::new();
    let mut last_times: Option<(&[f32], usize)> = None;
    for (c, channel) in animation.channels.iter().enumerate() {
        let bad =
            |reason: String| AssetError::Export(format!("clip {:?} channel {c} {reason}", animation.name));
        if let Some(reason) = channel.invalid_reason(joints) {
            return Err(bad(reason));
        }
        if targets.contains(&(channel.joint, channel.property)) {
            return Err(bad(format!(
                "drives joint {} {} a second time",
                channel.joint,
                channel.property.gltf_name()
            )));
        }
        targets.push((channel.joint, channel.property));
        let input = match last_times {
            Some((times, accessor)) if times == channel.times.as_slice() => accessor,
            _ => {
                let keys = channel.times.len();
                let accessor = buffers.floats(&channel.times, "SCALAR", keys, None);
                buffers.accessors[accessor]["min"] = json!([channel.times[0]]);
                buffers.accessors[accessor]["max"] = json!([channel.times[keys - 1]]);
                last_times = Some((&channel.times, accessor));
                accessor
            }
        };
        let width = channel.property.width();
        let kind = if width == 4 { "VEC4" } else { "VEC3" };
        let output = buffers.floats(&channel.values, kind, channel.values.len() / width, None);
        channels.push(json!({
            "sampler": samplers.len(),
            "target": { "node": channel.joint + 1, "path": channel.property.gltf_name() },
        }));
        samplers.push(json!({
            "input": input,
            "output": output,
            "interpolation": channel.interpolation.gltf_name(),
        }));
    }
    Ok(json!({ "name": animation.name, "samplers": samplers, "channels": channels }))
}

/// The asset as a GLB file.
pub fn to_glb(asset: &RiggedAsset, options: &ExportOptions) -> Result<Vec<u8>, AssetError> {
    let (mut root, bin) = build(asset, options)?;
    root["buffers"] = json!([{ "byteLength": bin.len() }]);
    let json = serde_json::to_vec(&root).map_err(|e| AssetError::Export(e.to_string()))?;
    Ok(write_glb(&json, &bin))
}

/// The asset as glTF JSON plus its binary buffer, which the JSON references as `bin_name(buffer)` (a file
/// name beside the `.gltf`, percent-encoded into the URI): returns (JSON, buffer bytes).
pub fn to_gltf(
    asset: &RiggedAsset,
    options: &ExportOptions,
    bin_name: impl FnOnce(&[u8]) -> Result<String, AssetError>,
) -> Result<(Vec<u8>, Vec<u8>), AssetError> {
    let (mut root, bin) = build(asset, options)?;
    root["buffers"] = json!([{ "byteLength": bin.len(), "uri": percent_encode(&bin_name(&bin)?) }]);
    let json = serde_json::to_vec(&root).map_err(|e| AssetError::Export(e.to_string()))?;
    Ok((json, bin))
}
