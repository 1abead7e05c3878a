//! glTF 2.0 / GLB import into a [`RiggedAsset`].
//!
//! The gltf crate parses the JSON into typed structs; every reference the import follows is checked here
//! first ([`check_references`]), and the GLB container, buffers and accessor data are read by this crate's
//! bounds-checked code ([`super::container`], [`super::accessor`]), so bad input is an error, never a panic.
//! External buffer and image URIs are read only from regular files inside the asset's folder, at most a
//! buffer's `byteLength` or [`MAX_IMAGE_FILE_BYTES`] ([`crate::fs::read_contained`]), so an untrusted file
//! cannot copy other files into the output or read a device until memory runs out.
//!
//! What comes out, for the default scene (else the first, else every parentless node):
//! - every triangle primitive of every mesh node, merged into one mesh. Static meshes have their node's
//!   global transform baked in; skinned meshes are already in bind space (the glTF rules say the skinned
//!   mesh node's transform is ignored).
//! - the skeleton of the skins those meshes use: skins sharing a node tree are merged, otherwise the skin
//!   with the most joints wins (with a warning) and meshes bound to the others are left out. When no mesh
//!   is skinned, the skins of the scene give a skeleton without skin weights (how Rigel writes one).
//!   Joint `k`'s rest frame is the inverse of its inverse bind matrix (its global node transform when the
//!   skin has none); its parent is the nearest ancestor node that is also a joint.
//! - the base-colour texture of the first textured material (PNG or JPEG), decoded to RGBA8.
//! - the animations' translation / rotation / scale channels on the skeleton's joints, re-expressed in the
//!   data model's joint frames ([`super::animation`]; unchanged when the file's node frames are the rest
//!   frames). Channels on other nodes (the mesh node, non-joint group nodes) and morph-weight channels are
//!   left out with a warning that lists them.
//! - the skin from JOINTS_n / WEIGHTS_n (all sets). Static meshes in a rigged scene are bound rigidly to
//!   their nearest ancestor joint, or to the first root joint (with a warning).

use super::accessor::Buffers;
use super::container::{decode_data_uri, gltf_parts, percent_decode};
use super::sanity::{check_asset, find_cycle, Limits};
use super::{
    Animation, AssetError, Channel, Influence, Interpolation, Joint, Mesh, Property, RiggedAsset, Similarity,
    Skeleton, Skin,
};
use crate::fs::{self, Oversize};
use glam::{Mat3, Mat4, Vec2, Vec3, Vec4};
use gltf::accessor::Dimensions;
use gltf::mesh::{Mode, Semantic};
use gltf::Document;
use std::collections::HashMap;
use std::path::Path;

/// Imports glTF JSON or GLB bytes; `base_dir` resolves external buffer and image URIs (none: they are an
/// error), and only files inside it are read.
pub fn import(
    bytes: &[u8],
    base_dir: Option<&Path>,
    limits: &Limits,
    warnings: &mut Vec<String>,
) -> Result<RiggedAsset, AssetError> {
    let (json, bin) = gltf_parts(bytes)?;
    let root: gltf::json::Root = gltf::json::deserialize::from_slice(json)
        .map_err(|e| AssetError::InvalidGltf(format!("JSON: {e}")))?;
    check_references(&root)?;
    let document = Document::from_json_without_validation(root);
    if let Some(ext) = document.extensions_required().next() {
        return Err(AssetError::InvalidGltf(format!("requires the unsupported extension {ext}")));
    }
    let buffers = load_buffers(&document, bin, base_dir)?;
    let nodes = NodeGraph::new(&document)?;
    let scene_nodes = nodes.scene_nodes(&document)?;
    let gltf_nodes: Vec<gltf::Node> = document.nodes().collect();
    let gltf_skins: Vec<gltf::Skin> = document.skins().collect();
    // Joint node indices per skin, from the JSON (the document API's joint iterator is linear per joint).
    let joint_nodes_of_skin: Vec<Vec<usize>> =
        document.as_json().skins.iter().map(|s| s.joints.iter().map(|j| j.value()).collect()).collect();
    let rig =
        Rig::build(&gltf_nodes, &gltf_skins, &joint_nodes_of_skin, &nodes, &scene_nodes, &buffers, warnings)?;
    let mut builder = MeshBuilder::default();
    let mut texture_used = None;
    for &node_index in &scene_nodes {
        let node = &gltf_nodes[node_index];
        let Some(mesh) = node.mesh() else { continue };
        let skin = node.skin().map(|s| s.index());
        if let Some(s) = skin.filter(|s| !rig.as_ref().is_some_and(|r| r.skins.contains(s))) {
            warnings
                .push(format!("left out mesh node {node_index}: its skin {s} is not the selected skeleton"));
            continue;
        }
        for primitive in mesh.primitives() {
            let texture = primitive.material().pbr_metallic_roughness().base_color_texture();
            if let Some(index) = texture.map(|info| info.texture().index()) {
                match texture_used {
                    None => {
                        texture_used = Some(index);
                        builder.mesh.base_color_texture =
                            decode_texture(&document, index, &buffers, base_dir, warnings);
                    }
                    Some(first) if first != index => warnings
                        .push(format!("primitives use several base colour textures; kept texture {first}")),
                    Some(_) => {}
                }
            }
            builder.add_primitive(
                &primitive,
                node_index,
                skin,
                &nodes,
                rig.as_ref(),
                &buffers,
                limits,
                warnings,
            )?;
        }
    }
    let animations = match &rig {
        Some(rig) => import_animations(&document, rig, &nodes, &buffers, warnings)?,
        None => {
            if !document.as_json().animations.is_empty() {
                warnings.push("left out the animations: the file has no skinned skeleton to drive".into());
            }
            Vec::new()
        }
    };
    let mut asset = builder.finish(rig, warnings);
    asset.animations = animations;
    check_asset(&mut asset, limits, warnings)?;
    Ok(asset)
}

/// Checks every reference and enum the import reads, so the gltf crate's document API (which unwraps
/// them) cannot panic. The crate's own validation is not used: it indexes unchecked references itself.
fn check_references(root: &gltf::json::Root) -> Result<(), AssetError> {
    use gltf::json::validation::Checked;
    let check = |what: &str, index: usize, len: usize, at: String| {
        if index < len {
            Ok(())
        } else {
            Err(AssetError::InvalidGltf(format!("{at} refers to {what} {index}, but there are {len}")))
        }
    };
    let invalid = |at: String| Err(AssetError::InvalidGltf(format!("{at} has an invalid value")));
    if let Some(scene) = root.scene {
        check("scene", scene.value(), root.scenes.len(), "the default scene".into())?;
    }
    for (s, scene) in root.scenes.iter().enumerate() {
        for n in &scene.nodes {
            check("node", n.value(), root.nodes.len(), format!("scene {s}"))?;
        }
    }
    for (n, node) in root.nodes.iter().enumerate() {
        for c in node.children.iter().flatten() {
            check("node", c.value(), root.nodes.len(), format!("node {n} children"))?;
        }
        if let Some(mesh) = node.mesh {
            check("mesh", mesh.value(), root.meshes.len(), format!("node {n}"))?;
        }
        if let Some(skin) = node.skin {
            check("skin", skin.value(), root.skins.len(), format!("node {n}"))?;
        }
    }
    for (s, skin) in root.skins.iter().enumerate() {
        for j in &skin.joints {
            check("node", j.value(), root.nodes.len(), format!("skin {s} joints"))?;
        }
        if let Some(ibm) = skin.inverse_bind_matrices {
            check("accessor", ibm.value(), root.accessors.len(), format!("skin {s}"))?;
        }
    }
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            let at = || format!("mesh {m} primitive {p}");
            for accessor in primitive.attributes.values().chain(primitive.indices.iter()) {
                check("accessor", accessor.value(), root.accessors.len(), at())?;
            }
            if let Some(material) = primitive.material {
                check("material", material.value(), root.materials.len(), at())?;
            }
            if matches!(primitive.mode, Checked::Invalid) {
                return invalid(format!("{} mode", at()));
            }
        }
    }
    for (m, material) in root.materials.iter().enumerate() {
        if let Some(info) = &material.pbr_metallic_roughness.base_color_texture {
            check("texture", info.index.value(), root.textures.len(), format!("material {m}"))?;
        }
    }
    for (a, accessor) in root.accessors.iter().enumerate() {
        let at = || format!("accessor {a}");
        if matches!(accessor.component_type, Checked::Invalid) || matches!(accessor.type_, Checked::Invalid) {
            return invalid(format!("{} componentType or type", at()));
        }
        let views = accessor.buffer_view.iter().copied().chain(
            accessor.sparse.iter().flat_map(|sparse| [sparse.indices.buffer_view, sparse.values.buffer_view]),
        );
        for view in views {
            check("buffer view", view.value(), root.buffer_views.len(), at())?;
        }
        if let Some(sparse) = &accessor.sparse {
            if matches!(sparse.indices.component_type, Checked::Invalid) {
                return invalid(format!("{} sparse index componentType", at()));
            }
        }
    }
    for (a, animation) in root.animations.iter().enumerate() {
        for (s, sampler) in animation.samplers.iter().enumerate() {
            let at = || format!("animation {a} sampler {s}");
            for accessor in [sampler.input, sampler.output] {
                check("accessor", accessor.value(), root.accessors.len(), at())?;
            }
            if matches!(sampler.interpolation, Checked::Invalid) {
                return invalid(format!("{} interpolation", at()));
            }
        }
        for (c, channel) in animation.channels.iter().enumerate() {
            let at = || format!("animation {a} channel {c}");
            check("sampler", channel.sampler.value(), animation.samplers.len(), at())?;
            check("node", channel.target.node.value(), root.nodes.len(), at())?;
            if matches!(channel.target.path, Checked::Invalid) {
                return invalid(format!("{} target path", at()));
            }
        }
    }
    for (v, view) in root.buffer_views.iter().enumerate() {
        check("buffer", view.buffer.value(), root.buffers.len(), format!("buffer view {v}"))?;
    }
    Ok(())
}

fn load_buffers(
    document: &Document,
    bin: Option<&[u8]>,
    base_dir: Option<&Path>,
) -> Result<Buffers, AssetError> {
    let mut data = Vec::new();
    for buffer in document.buffers() {
        let index = buffer.index();
        let missing = |reason: String| AssetError::MissingBuffer { index, reason };
        let bytes = match buffer.source() {
            gltf::buffer::Source::Bin => {
                bin.ok_or_else(|| missing("the file has no GLB BIN chunk".into()))?.to_vec()
            }
            gltf::buffer::Source::Uri(uri) => {
                read_uri(uri, base_dir, buffer.length() as u64, Oversize::ReadPrefix).map_err(missing)?
            }
        };
        if bytes.len() < buffer.length() {
            return Err(missing(format!(
                "it has {} bytes but byteLength is {}",
                bytes.len(),
                buffer.length()
            )));
        }
        data.push(bytes);
    }
    Ok(Buffers { data })
}

/// Largest image file read from an external URI (an uncompressed 8k x 8k RGBA image is this size).
const MAX_IMAGE_FILE_BYTES: u64 = 256 << 20;

/// The bytes behind a buffer or image URI: a base64 data URI, or a file inside `base_dir` read by
/// [`fs::read_contained`] (at most `max_bytes`: a buffer's `byteLength`, or [`MAX_IMAGE_FILE_BYTES`]).
fn read_uri(
    uri: &str,
    base_dir: Option<&Path>,
    max_bytes: u64,
    oversize: Oversize,
) -> Result<Vec<u8>, String> {
    if let Some(decoded) = decode_data_uri(uri) {
        return decoded;
    }
    if uri.contains("://") {
        return Err(format!("remote URI {uri} is not fetched"));
    }
    let Some(dir) = base_dir else {
        return Err(format!("external file {uri} cannot be resolved from bytes alone"));
    };
    let relative = percent_decode(uri).ok_or_else(|| format!("malformed URI {uri}"))?;
    fs::read_contained(dir, &relative, max_bytes, oversize).map_err(|e| e.to_string())
}

/// Texture `index` decoded to RGBA8. A texture that cannot be read or decoded is left out with a warning:
/// the geometry and rig are still usable.
fn decode_texture(
    document: &Document,
    index: usize,
    buffers: &Buffers,
    base_dir: Option<&Path>,
    warnings: &mut Vec<String>,
) -> Option<image::RgbaImage> {
    // The image's JSON is read directly: the document API panics on an image without a source.
    let json = document.as_json();
    let image = json.images.get(json.textures.get(index)?.source.value());
    let bytes = match image.map(|i| (i.buffer_view, i.uri.as_deref())) {
        Some((Some(view), _)) => document
            .views()
            .nth(view.value())
            .and_then(|view| buffers.view(&view).map(<[u8]>::to_vec))
            .ok_or_else(|| format!("buffer view {} is missing or runs past its buffer", view.value())),
        Some((None, Some(uri))) => read_uri(uri, base_dir, MAX_IMAGE_FILE_BYTES, Oversize::Refuse),
        _ => Err("the image has neither a buffer view nor a URI".to_string()),
    };
    match bytes.and_then(|b| image::load_from_memory(&b).map_err(|e| e.to_string())) {
        Ok(decoded) => Some(decoded.to_rgba8()),
        Err(reason) => {
            warnings.push(format!("left out base colour texture {index}: {reason}"));
            None
        }
    }
}

/// The node forest: parents, children and global (scene-space) transforms, checked to be acyclic strict
/// trees. Read from the JSON directly: the document API's child iterators are linear per child.
struct NodeGraph {
    parent: Vec<Option<usize>>,
    children: Vec<Vec<usize>>,
    global: Vec<Mat4>,
}

impl NodeGraph {
    fn new(document: &Document) -> Result<Self, AssetError> {
        let count = document.nodes().len();
        let mut parent = vec![None; count];
        let mut local = Vec::with_capacity(count);
        let children: Vec<Vec<usize>> = document
            .as_json()
            .nodes
            .iter()
            .map(|node| node.children.iter().flatten().map(|c| c.value()).collect())
            .collect();
        for node in document.nodes() {
            let matrix = Mat4::from_cols_array_2d(&node.transform().matrix());
            if !matrix.is_finite() {
                return Err(AssetError::InvalidGltf(format!(
                    "node {} has a non-finite transform",
                    node.index()
                )));
            }
            local.push(matrix);
            for &child in &children[node.index()] {
                if parent[child].replace(node.index()).is_some() {
                    return Err(AssetError::InvalidGltf(format!("node {child} has more than one parent")));
                }
            }
        }
        if let Some(node) = find_cycle(&parent) {
            return Err(AssetError::InvalidGltf(format!(
                "node {node} is its own ancestor (cyclic node hierarchy)"
            )));
        }
        // Globals by walking each chain up to the first node already done; chains are finite (acyclic).
        let mut global: Vec<Option<Mat4>> = vec![None; count];
        for start in 0..count {
            let mut chain = vec![start];
            while let Some(p) = parent[*chain.last().unwrap_or(&start)].filter(|&p| global[p].is_none()) {
                chain.push(p);
            }
            for &n in chain.iter().rev() {
                if global[n].is_none() {
                    let above = parent[n].and_then(|p| global[p]).unwrap_or(Mat4::IDENTITY);
                    global[n] = Some(above * local[n]);
                }
            }
        }
        let global = global.into_iter().map(|m| m.unwrap_or(Mat4::IDENTITY)).collect();
        Ok(NodeGraph { parent, children, global })
    }

    fn tree_root(&self, mut node: usize) -> usize {
        while let Some(p) = self.parent[node] {
            node = p;
        }
        node
    }

    /// Nodes of the default scene in depth-first order.
    fn scene_nodes(&self, document: &Document) -> Result<Vec<usize>, AssetError> {
        let roots: Vec<usize> = match document.default_scene().or_else(|| document.scenes().next()) {
            Some(scene) => scene.nodes().map(|n| n.index()).collect(),
            None => (0..self.parent.len()).filter(|&n| self.parent[n].is_none()).collect(),
        };
        if let Some(&n) = roots.iter().find(|&&n| self.parent[n].is_some()) {
            return Err(AssetError::InvalidGltf(format!("scene root node {n} has a parent")));
        }
        let mut order = Vec::new();
        let mut listed = vec![false; self.parent.len()];
        let mut stack: Vec<usize> = roots.into_iter().rev().collect();
        while let Some(n) = stack.pop() {
            // A root listed twice in the scene is visited once.
            if !std::mem::replace(&mut listed[n], true) {
                order.push(n);
                stack.extend(self.children[n].iter().rev());
            }
        }
        Ok(order)
    }
}

/// The selected skeleton: the merged joints of the skins that share one node tree.
struct Rig {
    skins: Vec<usize>,
    /// Joint index of each node that is a joint.
    joint_of_node: HashMap<usize, usize>,
    /// For each selected skin, the joint index of each of its `joints` entries.
    skin_joints: HashMap<usize, Vec<usize>>,
    /// Per joint: its node and its bind frame (the inverse of its inverse bind matrix).
    joint_nodes: Vec<usize>,
    bind: Vec<Mat4>,
    skeleton: Skeleton,
    /// Whether a mesh is skinned to it; an unbound skeleton leaves the meshes static and the asset unskinned.
    bound: bool,
}

impl Rig {
    fn build(
        gltf_nodes: &[gltf::Node],
        gltf_skins: &[gltf::Skin],
        joint_nodes_of_skin: &[Vec<usize>],
        nodes: &NodeGraph,
        scene_nodes: &[usize],
        buffers: &Buffers,
        warnings: &mut Vec<String>,
    ) -> Result<Option<Rig>, AssetError> {
        // Skins used by mesh nodes of the scene, grouped by the node tree holding their joints.
        let mut used: Vec<usize> = Vec::new();
        for &n in scene_nodes {
            if let (Some(_), Some(skin)) = (gltf_nodes[n].mesh(), gltf_nodes[n].skin()) {
                if !used.contains(&skin.index()) {
                    used.push(skin.index());
                }
            }
        }
        // No skinned mesh: a skin whose joints are in the scene is a skeleton without weights (what Rigel
        // writes for one).
        let bound = !used.is_empty();
        if !bound {
            used = (0..joint_nodes_of_skin.len())
                .filter(|&s| joint_nodes_of_skin[s].first().is_some_and(|j| scene_nodes.contains(j)))
                .collect();
        }
        let mut groups: Vec<(usize, Vec<usize>)> = Vec::new(); // (tree root, skins)
        for &s in &used {
            let joints = &joint_nodes_of_skin[s];
            let Some(&first) = joints.first() else {
                return Err(AssetError::InvalidGltf(format!("skin {s} has no joints")));
            };
            let root = nodes.tree_root(first);
            if let Some(&j) = joints.iter().find(|&&j| nodes.tree_root(j) != root) {
                return Err(AssetError::DisconnectedHierarchy(format!(
                    "skin {s} has joints in separate node trees (nodes {first} and {j} share no root)"
                )));
            }
            match groups.iter_mut().find(|(r, _)| *r == root) {
                Some((_, skins)) => skins.push(s),
                None => groups.push((root, vec![s])),
            }
        }
        let joint_count = |skins: &[usize]| {
            let mut all: Vec<usize> =
                skins.iter().flat_map(|&s| joint_nodes_of_skin[s].iter().copied()).collect();
            all.sort_unstable();
            all.dedup();
            all.len()
        };
        let Some(best) = (0..groups.len()).max_by_key(|&g| (joint_count(&groups[g].1), std::cmp::Reverse(g)))
        else {
            return Ok(None);
        };
        if groups.len() > 1 {
            warnings.push(format!(
                "{} skins with unrelated hierarchies; kept the largest (skins {:?}, {} joints)",
                used.len(),
                groups[best].1,
                joint_count(&groups[best].1)
            ));
        }
        let skins = groups.swap_remove(best).1;

        let mut joint_nodes: Vec<usize> = Vec::new();
        let mut bind: Vec<Mat4> = Vec::new();
        let mut joint_of_node = HashMap::new();
        let mut skin_joints = HashMap::new();
        for &s in &skins {
            let skin = &gltf_skins[s];
            let joints = &joint_nodes_of_skin[s];
            let binds = match skin.inverse_bind_matrices() {
                Some(accessor) => {
                    if accessor.count() < joints.len() {
                        return Err(AssetError::InvalidAccessor {
                            index: accessor.index(),
                            reason: format!(
                                "{} inverse bind matrices for {} joints",
                                accessor.count(),
                                joints.len()
                            ),
                        });
                    }
                    let values = buffers.floats(&accessor, &[Dimensions::Mat4])?;
                    let mut matrices = Vec::with_capacity(joints.len());
                    for k in 0..joints.len() {
                        let m = Mat4::from_cols_slice(&values[16 * k..16 * k + 16]);
                        let bind = m.inverse();
                        if !m.is_finite() || m.determinant() == 0.0 || !bind.is_finite() {
                            return Err(AssetError::InvalidAccessor {
                                index: accessor.index(),
                                reason: format!("inverse bind matrix {k} is not finite and invertible"),
                            });
                        }
                        matrices.push(Some(bind));
                    }
                    matrices
                }
                None => vec![None; joints.len()],
            };
            let mut mapping = Vec::with_capacity(joints.len());
            let mut first_entry: HashMap<usize, usize> = HashMap::new();
            for (k, &node) in joints.iter().enumerate() {
                // The same node listed twice is one joint only if both entries bind it the same way (the
                // same matrix, as a writer repeating one joint writes it); otherwise either could be meant.
                if let Some(&first) = first_entry.get(&node) {
                    if binds[first] != binds[k] {
                        return Err(AssetError::InvalidGltf(format!(
                            "skin {s} lists node {node} twice (joints {first} and {k}) with different inverse bind matrices"
                        )));
                    }
                    warnings.push(format!(
                        "skin {s} lists node {node} twice (joints {first} and {k}); they are one joint"
                    ));
                } else {
                    first_entry.insert(node, k);
                }
                let joint = *joint_of_node.entry(node).or_insert_with(|| {
                    joint_nodes.push(node);
                    bind.push(binds[k].unwrap_or(nodes.global[node]));
                    joint_nodes.len() - 1
                });
                mapping.push(joint);
            }
            skin_joints.insert(s, mapping);
        }
        let mut skeleton = Skeleton::default();
        for (k, &node) in joint_nodes.iter().enumerate() {
            let mut parent = None;
            let mut up = nodes.parent[node];
            while let Some(p) = up {
                if let Some(&j) = joint_of_node.get(&p) {
                    parent = Some(j);
                    break;
                }
                up = nodes.parent[p];
            }
            let (_, rotation, translation) = bind[k].to_scale_rotation_translation();
            let name = gltf_nodes[node].name().unwrap_or_default();
            skeleton.joints.push(Joint {
                name: if name.is_empty() { format!("joint_{k}") } else { name.to_string() },
                parent,
                rest_position: translation,
                rest_rotation: rotation.is_finite().then(|| rotation.normalize()),
                tail: None,
            });
        }
        Ok(Some(Rig { skins, joint_of_node, skin_joints, joint_nodes, bind, skeleton, bound }))
    }

    /// The joint a static mesh node is carried by: its nearest ancestor joint (itself included).
    fn carrier_joint(&self, nodes: &NodeGraph, mut node: usize) -> Option<usize> {
        loop {
            if let Some(&j) = self.joint_of_node.get(&node) {
                return Some(j);
            }
            node = nodes.parent[node]?;
        }
    }
}

/// How a joint's node-local channels become data-model channels ([`super::animation`]): the joint's local
/// transform there is `A * L(t) * k`, with `L(t)` the node's animated local transform, `A` (a similarity)
/// the fixed frames between the file's parent node and the parent joint's rest frame, and `k` a uniform
/// scale the inverse bind matrix carries. `None`: not expressible channel by channel.
fn channel_frames(rig: &Rig, nodes: &NodeGraph) -> Vec<Option<(Similarity, f32)>> {
    let rest: Vec<Mat4> = rig.skeleton.joints.iter().map(Joint::rest_frame).collect();
    (0..rig.joint_nodes.len())
        .map(|j| {
            let node = rig.joint_nodes[j];
            let above = nodes.parent[node].map_or(Mat4::IDENTITY, |p| nodes.global[p]);
            // bind_p * global_p^-1 maps the parent node's animated frame onto the parent joint's bind frame.
            let a = match rig.skeleton.joints[j].parent {
                Some(p) => {
                    rest[p].inverse() * rig.bind[p] * nodes.global[rig.joint_nodes[p]].inverse() * above
                }
                None => above,
            };
            // The rest frame is the bind frame without its scale, so this is a pure scale unless the bind shears.
            let k = Similarity::from_mat4(rig.bind[j].inverse() * rest[j])?;
            let size = rest[j].w_axis.truncate().length().max(1.0);
            if !k.rotation.abs_diff_eq(glam::Quat::IDENTITY, 1e-5) || k.offset.length() > 1e-5 * size {
                return None;
            }
            Some((Similarity::from_mat4(a)?, k.scale))
        })
        .collect()
}

/// The file's animations as data-model clips. Channels on nodes that are not joints of the skeleton,
/// morph-weight channels, repeated targets and channels of joints whose frames are not similarities are
/// left out, each listed in a warning; a clip left with no channel is left out.
fn import_animations(
    document: &Document,
    rig: &Rig,
    nodes: &NodeGraph,
    buffers: &Buffers,
    warnings: &mut Vec<String>,
) -> Result<Vec<Animation>, AssetError> {
    use gltf::json::validation::Checked;
    let json = document.as_json();
    if json.animations.is_empty() {
        return Ok(Vec::new());
    }
    let accessors: Vec<gltf::Accessor> = document.accessors().collect();
    let frames = channel_frames(rig, nodes);
    let joints = rig.skeleton.joints.len();
    let mut clips = Vec::new();
    for (a, animation) in json.animations.iter().enumerate() {
        let name = animation.name.clone().unwrap_or_else(|| format!("animation_{a}"));
        let mut dropped: Vec<String> = Vec::new();
        let mut channels: Vec<Channel> = Vec::new();
        for (c, channel) in animation.channels.iter().enumerate() {
            let node = channel.target.node.value();
            let property = match channel.target.path {
                Checked::Valid(gltf::json::animation::Property::Translation) => Property::Translation,
                Checked::Valid(gltf::json::animation::Property::Rotation) => Property::Rotation,
                Checked::Valid(gltf::json::animation::Property::Scale) => Property::Scale,
                _ => {
                    dropped.push(format!("channel {c} (morph weights of node {node})"));
                    continue;
                }
            };
            let Some(&joint) = rig.joint_of_node.get(&node) else {
                let label = document.nodes().nth(node).and_then(|n| n.name().map(str::to_string));
                dropped.push(format!("channel {c} (node {node} {}, not a joint)", label.unwrap_or_default()));
                continue;
            };
            let joint_name = &rig.skeleton.joints[joint].name;
            let Some((frame, k)) = frames[joint] else {
                dropped.push(format!("channel {c} (joint {joint_name}: its frames shear or scale unevenly)"));
                continue;
            };
            if channels.iter().any(|x| x.joint == joint && x.property == property) {
                dropped
                    .push(format!("channel {c} (joint {joint_name} {} a second time)", property.gltf_name()));
                continue;
            }
            let sampler = &animation.samplers[channel.sampler.value()];
            let interpolation = match sampler.interpolation {
                Checked::Valid(gltf::json::animation::Interpolation::Step) => Interpolation::Step,
                Checked::Valid(gltf::json::animation::Interpolation::CubicSpline) => {
                    Interpolation::CubicSpline
                }
                _ => Interpolation::Linear,
            };
            let (input, output) = (&accessors[sampler.input.value()], &accessors[sampler.output.value()]);
            let dims = if property == Property::Rotation { Dimensions::Vec4 } else { Dimensions::Vec3 };
            let mut keys = Channel {
                joint,
                property,
                interpolation,
                times: buffers.floats(input, &[Dimensions::Scalar])?,
                values: buffers.floats(output, &[dims])?,
            };
            if let Some(reason) = keys.invalid_reason(joints) {
                return Err(AssetError::InvalidAccessor {
                    index: output.index(),
                    reason: format!("animation {a} channel {c} (input accessor {}) {reason}", input.index()),
                });
            }
            if !frame.is_identity() || (k - 1.0).abs() > 1e-5 {
                keys.premultiply(&frame, true);
                keys.postscale(k);
            }
            channels.push(keys);
        }
        if !dropped.is_empty() {
            warnings.push(format!("animation {name:?}: left out {}", dropped.join(", ")));
        }
        if channels.is_empty() {
            warnings.push(format!("left out animation {name:?}: no channel drives a joint"));
        } else {
            clips.push(Animation { name, channels });
        }
    }
    Ok(clips)
}

/// Accumulates primitives into one mesh and skin.
#[derive(Default)]
struct MeshBuilder {
    mesh: Mesh,
    influences: Vec<Vec<Influence>>,
    /// Primitives lacking normals / uvs / colours (the attribute is dropped for all when any lacks it).
    missing: [usize; 3],
    primitives: usize,
}

impl MeshBuilder {
    #[allow(clippy::too_many_arguments)]
    fn add_primitive(
        &mut self,
        primitive: &gltf::Primitive,
        node: usize,
        skin: Option<usize>,
        nodes: &NodeGraph,
        rig: Option<&Rig>,
        buffers: &Buffers,
        limits: &Limits,
        warnings: &mut Vec<String>,
    ) -> Result<(), AssetError> {
        let mode = primitive.mode();
        if !matches!(mode, Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan) {
            warnings.push(format!("skipped a {mode:?} primitive of node {node} (not triangles)"));
            return Ok(());
        }
        let positions_accessor = primitive.get(&Semantic::Positions).ok_or_else(|| {
            AssetError::InvalidGltf(format!("a primitive of node {node} has no POSITION attribute"))
        })?;
        let count = positions_accessor.count();
        let base = self.mesh.positions.len();
        let index_count = primitive.indices().map_or(count, |a| a.count());
        limits.check(base + count, self.mesh.triangles.len() + index_count / 3)?;
        let attribute = |semantic: Semantic, dims: &[Dimensions]| -> Result<Option<Vec<f32>>, AssetError> {
            let Some(accessor) = primitive.get(&semantic) else { return Ok(None) };
            if accessor.count() != count {
                return Err(AssetError::InvalidAccessor {
                    index: accessor.index(),
                    reason: format!("{semantic:?} has {} entries for {count} vertices", accessor.count()),
                });
            }
            buffers.floats(&accessor, dims).map(Some)
        };
        let positions = attribute(Semantic::Positions, &[Dimensions::Vec3])?.unwrap_or_default();
        let normals = attribute(Semantic::Normals, &[Dimensions::Vec3])?;
        let uvs = attribute(Semantic::TexCoords(0), &[Dimensions::Vec2])?;
        let colors = match primitive.get(&Semantic::Colors(0)) {
            Some(accessor) => {
                let width = accessor.dimensions().multiplicity();
                attribute(Semantic::Colors(0), &[Dimensions::Vec3, Dimensions::Vec4])?.map(|values| {
                    values
                        .chunks_exact(width)
                        .map(|c| Vec4::new(c[0], c[1], c[2], if width == 4 { c[3] } else { 1.0 }))
                        .collect::<Vec<_>>()
                })
            }
            None => None,
        };

        let skinned = skin.is_some() && primitive.get(&Semantic::Joints(0)).is_some();
        let (point_map, normal_map, flip) = if skinned {
            (Mat4::IDENTITY, Mat3::IDENTITY, false)
        } else {
            let m = nodes.global[node];
            let linear = Mat3::from_mat4(m);
            (m, linear.inverse().transpose(), linear.determinant() < 0.0)
        };
        self.mesh
            .positions
            .extend(positions.chunks_exact(3).map(|p| point_map.transform_point3(Vec3::from_slice(p))));
        self.primitives += 1;
        match normals {
            Some(n) => self
                .mesh
                .normals
                .extend(n.chunks_exact(3).map(|n| (normal_map * Vec3::from_slice(n)).normalize_or_zero())),
            None => self.missing[0] += 1,
        }
        match uvs {
            Some(t) => self.mesh.uvs.extend(t.chunks_exact(2).map(Vec2::from_slice)),
            None => self.missing[1] += 1,
        }
        match colors {
            Some(c) => self.mesh.colors.extend(c),
            None => self.missing[2] += 1,
        }

        let indices: Vec<u32> = match primitive.indices() {
            Some(accessor) => buffers.uints(&accessor, &[Dimensions::Scalar])?,
            None => (0..count as u32).collect(),
        };
        let corners: Vec<[u32; 3]> = match mode {
            Mode::TriangleStrip => (2..indices.len())
                .map(|i| {
                    if i % 2 == 0 {
                        [indices[i - 2], indices[i - 1], indices[i]]
                    } else {
                        [indices[i - 1], indices[i - 2], indices[i]]
                    }
                })
                .collect(),
            Mode::TriangleFan => {
                (2..indices.len()).map(|i| [indices[0], indices[i - 1], indices[i]]).collect()
            }
            _ => {
                let extra = indices.len() % 3;
                if extra != 0 {
                    warnings.push(format!(
                        "a primitive of node {node} has {} indices, not a multiple of 3; left out the last {extra}",
                        indices.len()
                    ));
                }
                indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect()
            }
        };
        for tri in corners {
            if let Some(&index) = tri.iter().find(|&&i| i as usize >= count) {
                return Err(AssetError::TriangleIndexOutOfRange {
                    triangle: self.mesh.triangles.len(),
                    index: index as u64,
                    vertices: count,
                });
            }
            let [a, b, c] = tri.map(|i| i + base as u32);
            self.mesh.triangles.push(if flip { [a, c, b] } else { [a, b, c] });
        }

        let Some(rig) = rig.filter(|r| r.bound) else { return Ok(()) };
        if skinned {
            let mapping = skin.and_then(|s| rig.skin_joints.get(&s)).map(Vec::as_slice).unwrap_or_default();
            let mut influences = vec![Vec::new(); count];
            let mut set = 0;
            while let Some(joints_accessor) = primitive.get(&Semantic::Joints(set)) {
                let weights_accessor = primitive.get(&Semantic::Weights(set)).ok_or_else(|| {
                    AssetError::InvalidGltf(format!(
                        "a primitive of node {node} has JOINTS_{set} without WEIGHTS_{set}"
                    ))
                })?;
                for accessor in [&joints_accessor, &weights_accessor] {
                    if accessor.count() != count {
                        return Err(AssetError::InvalidAccessor {
                            index: accessor.index(),
                            reason: format!("{} skin entries for {count} vertices", accessor.count()),
                        });
                    }
                }
                let joints = buffers.uints(&joints_accessor, &[Dimensions::Vec4])?;
                let weights = buffers.floats(&weights_accessor, &[Dimensions::Vec4])?;
                for (v, (js, ws)) in joints.chunks_exact(4).zip(weights.chunks_exact(4)).enumerate() {
                    for (&j, &w) in js.iter().zip(ws) {
                        if !(w >= 0.0 && w.is_finite()) {
                            return Err(AssetError::InvalidWeight { vertex: base + v, joint: j, weight: w });
                        }
                        if w == 0.0 {
                            continue;
                        }
                        let joint = *mapping.get(j as usize).ok_or(AssetError::JointIndexOutOfRange {
                            vertex: base + v,
                            joint: j as u64,
                            joints: mapping.len(),
                        })?;
                        influences[v].push(Influence { joint: joint as u32, weight: w });
                    }
                }
                set += 1;
            }
            self.influences.extend(influences);
        } else {
            let joint = match rig.carrier_joint(nodes, node) {
                Some(j) => j,
                None => {
                    warnings.push(format!(
                        "static mesh node {node} is under no joint; bound rigidly to the first root"
                    ));
                    rig.skeleton.roots().first().copied().unwrap_or(0)
                }
            };
            self.influences.extend((0..count).map(|_| vec![Influence { joint: joint as u32, weight: 1.0 }]));
        }
        Ok(())
    }

    fn finish(mut self, rig: Option<Rig>, warnings: &mut Vec<String>) -> RiggedAsset {
        let partial = |missing: usize| missing > 0 && missing < self.primitives;
        if partial(self.missing[0]) {
            warnings.push(format!(
                "dropped normals: {} of {} primitives lack them",
                self.missing[0], self.primitives
            ));
            self.mesh.normals.clear();
        }
        if partial(self.missing[1]) {
            warnings.push(format!(
                "dropped uvs: {} of {} primitives lack them",
                self.missing[1], self.primitives
            ));
            self.mesh.uvs.clear();
        }
        if self.missing[2] > 0 {
            self.mesh.colors.clear();
        }
        let (skeleton, skin) = match rig {
            Some(rig) => {
                let skin = rig.bound.then_some(Skin { influences: self.influences });
                (Some(rig.skeleton), skin)
            }
            None => (None, None),
        };
        RiggedAsset { mesh: self.mesh, skeleton, skin, animations: Vec::new(), to_source: Mat4::IDENTITY }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_external_buffer_is_read_only_up_to_its_byte_length() {
        let dir = tempfile::tempdir().unwrap();
        // Sparse, 64 MiB on paper: the buffer is its first 36 bytes.
        std::fs::File::create(dir.path().join("long.bin")).unwrap().set_len(64 << 20).unwrap();
        let json = r#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":36,"uri":"long.bin"}]}"#;
        let document =
            Document::from_json_without_validation(gltf::json::deserialize::from_str(json).unwrap());
        let buffers = load_buffers(&document, None, Some(dir.path())).unwrap();
        assert_eq!(buffers.data[0].len(), 36);
    }
}
