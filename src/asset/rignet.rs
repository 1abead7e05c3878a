//! RigNet / ModelsResource rig text (shared/spec/rigging.md section 3.1), paired with an OBJ mesh:
//! `joints NAME X Y Z` (model-space head), `root NAME` (exactly one), `hier PARENT CHILD` (one per edge),
//! `skin VERTEX J1 W1 J2 W2 ...` (0-based vertex index in OBJ order).
//!
//! The reader rejects unknown records, unknown or repeated names, a second parent, cycles and joints the
//! root cannot reach. The writer uses 8 decimals for positions and 4 for weights, writes `skin` before
//! `hier` and `hier` in breadth-first order; it makes names unique and whitespace-free, and puts several
//! roots under an added `VirtualRoot` joint (RigNet needs one root).
//!
//! Pairs Rigel writes are `NAME_rig.txt` + `NAME_rig.HASH.obj`: the OBJ is named by its content and the rig
//! text names it in a first line `mesh URI` (percent-encoded, relative to the rig's folder; RigNet's
//! `rig_parser.py` matches only its four record names), so renaming the rig text is the single commit point
//! and a reader never sees a rig beside another write's OBJ ([`crate::fs`]). A rig without a `mesh` line is
//! paired with `NAME.obj` ([`obj_path_for`]).

use super::container::percent_encode;
use super::sanity::{check_asset, check_hierarchy, Limits};
use super::{AssetError, Influence, Joint, RiggedAsset, Skeleton, Skin};
use glam::Vec3;
use std::collections::{HashMap, HashSet};
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// A parsed `skin` record: line number, vertex, and (joint name, weight) pairs.
type SkinLine<'a> = (usize, usize, Vec<(&'a str, f32)>);

fn parse_error(line: usize, reason: impl Into<String>) -> AssetError {
    AssetError::Parse { format: "RigNet", line, reason: reason.into() }
}

/// The OBJ paired with a rig file: `NAME_rig.txt` -> `NAME.obj`, else `NAME.txt` -> `NAME.obj`.
pub fn obj_path_for(rig: &Path) -> PathBuf {
    let stem = rig.file_stem().and_then(|s| s.to_str()).unwrap_or("mesh");
    let stem = stem.strip_suffix("_rig").unwrap_or(stem);
    rig.with_file_name(format!("{stem}.obj"))
}

/// The `mesh` record of rig text (the URI of its OBJ, percent-encoded), if it has one.
pub fn mesh_uri(rig_bytes: &[u8]) -> Option<&str> {
    let text = std::str::from_utf8(rig_bytes).ok()?;
    text.lines().find_map(|line| match line.split_whitespace().collect::<Vec<_>>()[..] {
        ["mesh", uri] => Some(uri),
        _ => None,
    })
}

/// Reads an OBJ mesh and its RigNet rig text.
pub fn import_pair(
    obj_bytes: &[u8],
    rig_bytes: &[u8],
    limits: &Limits,
    warnings: &mut Vec<String>,
) -> Result<RiggedAsset, AssetError> {
    let mesh = super::obj::import(obj_bytes, limits, warnings)?;
    import(rig_bytes, mesh, limits, warnings)
}

/// Adds the rig in `bytes` to `mesh` (an unrigged asset read from the paired OBJ).
pub fn import(
    bytes: &[u8],
    mesh: RiggedAsset,
    limits: &Limits,
    warnings: &mut Vec<String>,
) -> Result<RiggedAsset, AssetError> {
    let invalid = |reason: String| AssetError::InvalidFile { format: "RigNet", reason };
    let text = std::str::from_utf8(bytes).map_err(|e| invalid(format!("not UTF-8 text: {e}")))?;
    let vertices = mesh.mesh.positions.len();
    let mut joints: Vec<Joint> = Vec::new();
    let mut index_of: HashMap<&str, usize> = HashMap::new();
    let mut root: Option<(usize, &str)> = None;
    let mut edges: Vec<(usize, &str, &str)> = Vec::new();
    let mut skin_lines: Vec<SkinLine> = Vec::new();
    let mut mesh_seen = false;
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let fields: Vec<&str> = raw.split_whitespace().collect();
        let Some((&record, args)) = fields.split_first() else { continue };
        match record {
            "joints" => {
                let [name, x, y, z] = args[..] else {
                    return Err(parse_error(line, "expected: joints NAME X Y Z"));
                };
                let mut position = [0f32; 3];
                for (slot, field) in position.iter_mut().zip([x, y, z]) {
                    *slot =
                        field.parse().map_err(|_| parse_error(line, format!("'{field}' is not a number")))?;
                }
                if index_of.insert(name, joints.len()).is_some() {
                    return Err(parse_error(line, format!("joint {name} is defined twice")));
                }
                joints.push(Joint {
                    name: name.to_string(),
                    parent: None,
                    rest_position: Vec3::from_array(position),
                    rest_rotation: None,
                    tail: None,
                });
            }
            "root" => {
                let [name] = args[..] else { return Err(parse_error(line, "expected: root NAME")) };
                if root.replace((line, name)).is_some() {
                    return Err(parse_error(line, "a second root record (exactly one is allowed)"));
                }
            }
            "hier" => {
                let [parent, child] = args[..] else {
                    return Err(parse_error(line, "expected: hier PARENT CHILD"));
                };
                edges.push((line, parent, child));
            }
            "skin" => {
                let Some((vertex, pairs)) = args.split_first() else {
                    return Err(parse_error(line, "expected: skin VERTEX JOINT WEIGHT ..."));
                };
                let vertex: usize = vertex
                    .parse()
                    .map_err(|_| parse_error(line, format!("'{vertex}' is not a vertex index")))?;
                if vertex >= vertices {
                    return Err(parse_error(
                        line,
                        format!("vertex {vertex} is out of range: the OBJ has {vertices} vertices"),
                    ));
                }
                if pairs.len() % 2 != 0 {
                    return Err(parse_error(line, "joint names and weights must come in pairs"));
                }
                let mut influences = Vec::with_capacity(pairs.len() / 2);
                for pair in pairs.chunks_exact(2) {
                    let weight: f32 = pair[1]
                        .parse()
                        .map_err(|_| parse_error(line, format!("'{}' is not a weight", pair[1])))?;
                    influences.push((pair[0], weight));
                }
                skin_lines.push((line, vertex, influences));
            }
            // Read before the OBJ by `mesh_uri`; here only checked for shape.
            "mesh" if args.len() == 1 && !mesh_seen => mesh_seen = true,
            "mesh" => return Err(parse_error(line, "expected one record: mesh URI")),
            other => return Err(parse_error(line, format!("unknown record '{other}'"))),
        }
    }
    let lookup = |line: usize, name: &str| {
        index_of.get(name).copied().ok_or_else(|| parse_error(line, format!("unknown joint {name}")))
    };
    let Some((root_line, root_name)) = root else {
        return Err(invalid("no root record (add `root NAME` naming the top joint)".into()));
    };
    let root = lookup(root_line, root_name)?;
    for &(line, parent, child) in &edges {
        let (p, c) = (lookup(line, parent)?, lookup(line, child)?);
        if c == root || joints[c].parent.replace(p).is_some() {
            return Err(parse_error(line, format!("joint {child} gets a second parent (or is the root)")));
        }
    }
    let skeleton = Skeleton { joints };
    check_hierarchy(&skeleton)?;
    let unreachable: Vec<&str> =
        skeleton.roots().iter().filter(|&&r| r != root).map(|&r| skeleton.joints[r].name.as_str()).collect();
    if !unreachable.is_empty() {
        return Err(AssetError::DisconnectedHierarchy(format!(
            "joints not connected to the root {root_name}: {}",
            unreachable.join(", ")
        )));
    }
    let mut asset = mesh;
    if !skin_lines.is_empty() {
        let mut influences = vec![Vec::new(); vertices];
        let mut seen = HashSet::new();
        for (line, vertex, pairs) in skin_lines {
            if !seen.insert(vertex) {
                return Err(parse_error(line, format!("vertex {vertex} has a second skin line")));
            }
            for (name, weight) in pairs {
                influences[vertex].push(Influence { joint: lookup(line, name)? as u32, weight });
            }
        }
        asset.skin = Some(Skin { influences });
    }
    asset.skeleton = Some(skeleton);
    check_asset(&mut asset, limits, warnings)?;
    Ok(asset)
}

/// The rig as RigNet text, naming its OBJ file `mesh_file` (a name beside the rig) when given. The mesh goes
/// to the paired OBJ separately.
pub fn export(asset: &RiggedAsset, mesh_file: Option<&str>) -> Result<Vec<u8>, AssetError> {
    let skeleton =
        asset.skeleton.as_ref().ok_or_else(|| AssetError::Export("RigNet text needs a skeleton".into()))?;
    check_hierarchy(skeleton)?;
    if skeleton.joints.is_empty() {
        return Err(AssetError::Export("the skeleton has no joints".into()));
    }
    let mut names: Vec<String> = Vec::with_capacity(skeleton.joints.len() + 1);
    let mut used = HashSet::new();
    for joint in &skeleton.joints {
        let base: String = joint.name.chars().map(|c| if c.is_whitespace() { '_' } else { c }).collect();
        let base = if base.is_empty() { "joint".to_string() } else { base };
        let mut name = base.clone();
        let mut k = 1;
        while !used.insert(name.clone()) {
            name = format!("{base}_{k}");
            k += 1;
        }
        names.push(name);
    }
    let mut positions: Vec<Vec3> = skeleton.joints.iter().map(|j| j.rest_position).collect();
    let mut children = skeleton.children();
    let roots = skeleton.roots();
    let root = if roots.len() == 1 {
        roots[0]
    } else {
        let mut name = "VirtualRoot".to_string();
        while used.contains(&name) {
            name.push('_');
        }
        names.push(name);
        positions.push(roots.iter().map(|&r| positions[r]).sum::<Vec3>() / roots.len() as f32);
        children.push(roots.clone());
        names.len() - 1
    };
    let mut out = String::new();
    if let Some(file) = mesh_file {
        let _ = writeln!(out, "mesh {}", percent_encode(file));
    }
    for (name, p) in names.iter().zip(&positions) {
        let _ = writeln!(out, "joints {name} {:.8} {:.8} {:.8}", p.x, p.y, p.z);
    }
    let _ = writeln!(out, "root {}", names[root]);
    if let Some(skin) = &asset.skin {
        for (v, influences) in skin.influences.iter().enumerate() {
            let _ = write!(out, "skin {v}");
            for inf in influences {
                let name = names.get(inf.joint as usize).ok_or(AssetError::JointIndexOutOfRange {
                    vertex: v,
                    joint: inf.joint as u64,
                    joints: skeleton.joints.len(),
                })?;
                let _ = write!(out, " {name} {:.4}", inf.weight);
            }
            out.push('\n');
        }
    }
    let mut queue = std::collections::VecDeque::from([root]);
    while let Some(j) = queue.pop_front() {
        for &c in &children[j] {
            let _ = writeln!(out, "hier {} {}", names[j], names[c]);
            queue.push_back(c);
        }
    }
    Ok(out.into_bytes())
}
