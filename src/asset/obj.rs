//! Wavefront OBJ: static triangle meshes in (`v`, `vt`, `vn`, `f`; polygons fan-triangulated; negative
//! indices; optional `v x y z r g b` colours) and out.
//!
//! Vertices keep the order of the `v` lines, because RigNet skin lines index them. A vertex gets a UV or a
//! normal only when every face corner using it agrees on one; otherwise that attribute is dropped for the
//! whole mesh, with a warning.

use super::sanity::{check_asset, Limits};
use super::{AssetError, Mesh, RiggedAsset};
use glam::{Vec2, Vec3, Vec4};
use std::fmt::Write;

fn parse_error(line: usize, reason: impl Into<String>) -> AssetError {
    AssetError::Parse { format: "OBJ", line, reason: reason.into() }
}

fn parse_floats<const N: usize>(fields: &[&str], line: usize) -> Result<[f32; N], AssetError> {
    let mut out = [0f32; N];
    for (k, slot) in out.iter_mut().enumerate() {
        let field = fields.get(k).ok_or_else(|| parse_error(line, format!("expected {N} numbers")))?;
        *slot = field.parse().map_err(|_| parse_error(line, format!("'{field}' is not a number")))?;
    }
    Ok(out)
}

/// Resolves a 1-based (or negative, relative) OBJ index against `count` entries.
fn resolve(field: &str, count: usize, what: &str, line: usize) -> Result<usize, AssetError> {
    let index: i64 =
        field.parse().map_err(|_| parse_error(line, format!("'{field}' is not a {what} index")))?;
    let resolved = if index > 0 { index - 1 } else { count as i64 + index };
    if index == 0 || resolved < 0 || resolved >= count as i64 {
        return Err(parse_error(line, format!("{what} index {index} is out of range ({count} defined)")));
    }
    Ok(resolved as usize)
}

/// Per-vertex attribute indices gathered from face corners, and whether two corners disagreed.
struct CornerAttribute(Vec<Option<usize>>, bool);

impl CornerAttribute {
    fn assign(&mut self, vertex: usize, value: usize) {
        if vertex >= self.0.len() {
            self.0.resize(vertex + 1, None);
        }
        match self.0[vertex] {
            Some(v) if v != value => self.1 = true,
            _ => self.0[vertex] = Some(value),
        }
    }

    /// Values per vertex, or `None` when absent, conflicting or incomplete.
    fn resolve<T: Copy>(&self, values: &[T], vertices: usize) -> Option<Vec<T>> {
        if self.1 || values.is_empty() || self.0.len() != vertices {
            return None;
        }
        self.0.iter().map(|v| v.map(|i| values[i])).collect()
    }
}

/// Parses OBJ text into an unrigged asset, checked against `limits`.
pub fn import(bytes: &[u8], limits: &Limits, warnings: &mut Vec<String>) -> Result<RiggedAsset, AssetError> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| AssetError::InvalidFile { format: "OBJ", reason: format!("not UTF-8 text: {e}") })?;
    let mut mesh = Mesh::default();
    let mut uvs = Vec::new();
    let mut normals = Vec::new();
    let mut colors = Vec::new();
    let mut uv_of = CornerAttribute(Vec::new(), false);
    let mut normal_of = CornerAttribute(Vec::new(), false);
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let content = raw.split('#').next().unwrap_or("");
        let fields: Vec<&str> = content.split_whitespace().collect();
        let Some((&record, args)) = fields.split_first() else { continue };
        match record {
            "v" => {
                let [x, y, z] = parse_floats::<3>(args, line)?;
                mesh.positions.push(Vec3::new(x, y, z));
                if args.len() >= 6 {
                    let [r, g, b] = parse_floats::<3>(&args[3..], line)?;
                    colors.push(Vec4::new(r, g, b, 1.0));
                }
                limits.check(mesh.positions.len(), mesh.triangles.len())?;
            }
            "vt" => uvs.push(Vec2::from_array(parse_floats::<2>(args, line)?)),
            "vn" => normals.push(Vec3::from_array(parse_floats::<3>(args, line)?)),
            "f" => {
                if args.len() < 3 {
                    return Err(parse_error(line, "a face needs at least 3 corners"));
                }
                let mut corners = Vec::with_capacity(args.len());
                for corner in args {
                    let mut parts = corner.split('/');
                    let v = resolve(parts.next().unwrap_or(""), mesh.positions.len(), "vertex", line)?;
                    if let Some(t) = parts.next().filter(|t| !t.is_empty()) {
                        uv_of.assign(v, resolve(t, uvs.len(), "texture", line)?);
                    }
                    if let Some(n) = parts.next().filter(|n| !n.is_empty()) {
                        normal_of.assign(v, resolve(n, normals.len(), "normal", line)?);
                    }
                    corners.push(v as u32);
                }
                for i in 2..corners.len() {
                    mesh.triangles.push([corners[0], corners[i - 1], corners[i]]);
                }
                limits.check(mesh.positions.len(), mesh.triangles.len())?;
            }
            _ => {} // Groups, objects, materials, smoothing, lines and points carry no mesh data we keep.
        }
    }
    let vertices = mesh.positions.len();
    mesh.uvs = uv_of.resolve(&uvs, vertices).unwrap_or_default();
    mesh.normals = normal_of.resolve(&normals, vertices).unwrap_or_default();
    for (name, had, kept) in [
        ("uvs", !uvs.is_empty(), !mesh.uvs.is_empty()),
        ("normals", !normals.is_empty(), !mesh.normals.is_empty()),
    ] {
        if had && !kept {
            warnings.push(format!("dropped {name}: not one per vertex across all faces"));
        }
    }
    if colors.len() == vertices {
        mesh.colors = colors;
    } else if !colors.is_empty() {
        warnings.push("dropped vertex colours: only some vertices have them".into());
    }
    let mut asset = RiggedAsset::from_mesh(mesh);
    check_asset(&mut asset, limits, warnings)?;
    Ok(asset)
}

/// The asset's mesh as OBJ text (rig data is not part of OBJ).
pub fn export(asset: &RiggedAsset) -> Result<Vec<u8>, AssetError> {
    let mesh = &asset.mesh;
    if mesh.triangles.is_empty() {
        return Err(AssetError::EmptyMesh);
    }
    if let Some((vertex, p)) = mesh.positions.iter().enumerate().find(|(_, p)| !p.is_finite()) {
        return Err(AssetError::NonFinitePosition { vertex, position: p.to_array() });
    }
    let vertices = mesh.positions.len();
    let with_colors = mesh.colors.len() == vertices;
    let with_uvs = mesh.uvs.len() == vertices && mesh.uvs.iter().all(|t| t.is_finite());
    let with_normals = mesh.normals.len() == vertices && mesh.normals.iter().all(|n| n.is_finite());
    let mut out = String::from("# written by Rigel\n");
    for (v, p) in mesh.positions.iter().enumerate() {
        if with_colors {
            let c = mesh.colors[v];
            let _ = writeln!(out, "v {} {} {} {} {} {}", p.x, p.y, p.z, c.x, c.y, c.z);
        } else {
            let _ = writeln!(out, "v {} {} {}", p.x, p.y, p.z);
        }
    }
    if with_uvs {
        for t in &mesh.uvs {
            let _ = writeln!(out, "vt {} {}", t.x, t.y);
        }
    }
    if with_normals {
        for n in &mesh.normals {
            let _ = writeln!(out, "vn {} {} {}", n.x, n.y, n.z);
        }
    }
    for tri in &mesh.triangles {
        if let Some(&index) = tri.iter().find(|&&i| i as usize >= vertices) {
            return Err(AssetError::TriangleIndexOutOfRange { triangle: 0, index: index as u64, vertices });
        }
        out.push('f');
        for &i in tri {
            let i = i + 1;
            let _ = match (with_uvs, with_normals) {
                (true, true) => write!(out, " {i}/{i}/{i}"),
                (true, false) => write!(out, " {i}/{i}"),
                (false, true) => write!(out, " {i}//{i}"),
                (false, false) => write!(out, " {i}"),
            };
        }
        out.push('\n');
    }
    Ok(out.into_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quads_negative_indices_and_attributes() {
        let text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1 4//1\nf -4 -2 -1\n";
        let mut warnings = Vec::new();
        let asset = import(text.as_bytes(), &Limits::default(), &mut warnings).unwrap();
        assert_eq!(asset.mesh.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 2, 3]]);
        assert_eq!(asset.mesh.normals, vec![Vec3::Z; 4]);
        let again = import(&export(&asset).unwrap(), &Limits::default(), &mut warnings).unwrap();
        assert_eq!(again.mesh, asset.mesh);
    }

    #[test]
    fn errors_name_the_line() {
        let err = import(b"v 0 0 0\nv 1 0 0\nf 1 2 3\n", &Limits::default(), &mut Vec::new()).unwrap_err();
        assert!(err.to_string().contains("line 3"), "{err}");
        let err = import(b"v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", &Limits::default(), &mut Vec::new())
            .unwrap_err();
        assert!(matches!(err, AssetError::NonFinitePosition { vertex: 0, .. }), "{err}");
        assert!(matches!(
            import(b"v 0 0 0\n", &Limits::default(), &mut Vec::new()),
            Err(AssetError::EmptyMesh)
        ));
    }
}
