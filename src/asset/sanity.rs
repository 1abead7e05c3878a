//! Checks every importer runs on what it read (and the exporters on what they write): a non-empty mesh
//! within the size limit, finite positions, triangle indices in range, an acyclic joint hierarchy with
//! parents in range and finite joints, and a skin with one entry per vertex, joints in range and
//! non-negative weights. Weights are repaired where that is safe: a joint listed twice on a vertex merged
//! (weights added, with a warning), zeros dropped, and sums renormalised to 1 (with a warning when a sum
//! was off by more than [`WEIGHT_SUM_TOLERANCE`]).

use super::{AssetError, Influence, RiggedAsset, Skeleton};

/// A weight sum further than this from 1 is reported when renormalised.
pub const WEIGHT_SUM_TOLERANCE: f32 = 1e-3;

/// Limits on what an importer accepts.
#[derive(Clone, Debug)]
pub struct Limits {
    pub max_vertices: usize,
    pub max_triangles: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { max_vertices: 5_000_000, max_triangles: 10_000_000 }
    }
}

impl Limits {
    /// Fails when the counts exceed the limits (called before decoding, from declared counts, too).
    pub fn check(&self, vertices: usize, triangles: usize) -> Result<(), AssetError> {
        if vertices > self.max_vertices || triangles > self.max_triangles {
            return Err(AssetError::MeshTooLarge {
                vertices,
                triangles,
                max_vertices: self.max_vertices,
                max_triangles: self.max_triangles,
            });
        }
        Ok(())
    }
}

/// Fails on a parent index out of range or a cycle; parents need not precede children.
pub fn check_hierarchy(skeleton: &Skeleton) -> Result<(), AssetError> {
    let n = skeleton.joints.len();
    for (j, joint) in skeleton.joints.iter().enumerate() {
        if let Some(parent) = joint.parent.filter(|&p| p >= n) {
            return Err(AssetError::ParentOutOfRange {
                joint: j,
                name: joint.name.clone(),
                parent,
                joints: n,
            });
        }
        if !joint.rest_position.is_finite() {
            return Err(AssetError::NonFiniteJoint { joint: j, name: joint.name.clone() });
        }
    }
    let parents: Vec<Option<usize>> = skeleton.joints.iter().map(|j| j.parent).collect();
    match find_cycle(&parents) {
        Some(j) => Err(AssetError::CyclicHierarchy { joint: j, name: skeleton.joints[j].name.clone() }),
        None => Ok(()),
    }
}

/// A node on a cycle of the parent relation, or `None` when every parent chain reaches a root.
/// Parent indices must be in range.
pub fn find_cycle(parents: &[Option<usize>]) -> Option<usize> {
    // 0 = unvisited, 1 = on the current parent chain, 2 = known to reach a root.
    let mut state = vec![0u8; parents.len()];
    for start in 0..parents.len() {
        let mut chain = Vec::new();
        let mut j = start;
        loop {
            match state[j] {
                2 => break,
                1 => return Some(j),
                _ => {}
            }
            state[j] = 1;
            chain.push(j);
            match parents[j] {
                Some(p) => j = p,
                None => break,
            }
        }
        for k in chain {
            state[k] = 2;
        }
    }
    None
}

/// Validates `asset` and repairs its weights in place; warnings go to `warnings`.
pub fn check_asset(
    asset: &mut RiggedAsset,
    limits: &Limits,
    warnings: &mut Vec<String>,
) -> Result<(), AssetError> {
    let mesh = &asset.mesh;
    limits.check(mesh.positions.len(), mesh.triangles.len())?;
    if mesh.triangles.is_empty() || mesh.positions.is_empty() {
        return Err(AssetError::EmptyMesh);
    }
    if let Some((vertex, p)) = mesh.positions.iter().enumerate().find(|(_, p)| !p.is_finite()) {
        return Err(AssetError::NonFinitePosition { vertex, position: p.to_array() });
    }
    let vertices = mesh.positions.len();
    for (triangle, tri) in mesh.triangles.iter().enumerate() {
        if let Some(&index) = tri.iter().find(|&&i| i as usize >= vertices) {
            return Err(AssetError::TriangleIndexOutOfRange { triangle, index: index as u64, vertices });
        }
    }
    let mesh = &mut asset.mesh;
    for (name, len) in
        [("normals", mesh.normals.len()), ("uvs", mesh.uvs.len()), ("colors", mesh.colors.len())]
    {
        if len != 0 && len != vertices {
            warnings.push(format!("dropped {name}: {len} values for {vertices} vertices"));
        }
    }
    if mesh.normals.len() != vertices || mesh.normals.iter().any(|n| !n.is_finite()) {
        mesh.normals.clear();
    }
    if mesh.uvs.len() != vertices || mesh.uvs.iter().any(|t| !t.is_finite()) {
        mesh.uvs.clear();
    }
    if mesh.colors.len() != vertices || mesh.colors.iter().any(|c| !c.is_finite()) {
        mesh.colors.clear();
    }
    if let Some(skeleton) = &asset.skeleton {
        check_hierarchy(skeleton)?;
    }
    if let Some(skin) = &mut asset.skin {
        let joints = asset.skeleton.as_ref().map_or(0, |s| s.joints.len());
        if skin.influences.len() != vertices {
            return Err(AssetError::SkinLengthMismatch { skin: skin.influences.len(), mesh: vertices });
        }
        let mut renormalised = 0usize;
        let mut worst = 0.0f32;
        let mut repeated = Vec::new();
        for (vertex, influences) in skin.influences.iter_mut().enumerate() {
            let (sum, merged) = repair_influences(vertex, influences, joints)?;
            if merged {
                repeated.push(vertex);
            }
            if (sum - 1.0).abs() > WEIGHT_SUM_TOLERANCE {
                renormalised += 1;
                worst = worst.max((sum - 1.0).abs());
            }
        }
        if let Some(first) = repeated.first() {
            warnings.push(format!(
                "{} vertices (first: vertex {first}) list a joint more than once; its weights were added",
                repeated.len()
            ));
        }
        if renormalised > 0 {
            warnings.push(format!(
                "{renormalised} vertices had weights not summing to 1 (worst off by {worst:.4}); renormalised"
            ));
        }
    } else if asset.skeleton.is_some() {
        warnings.push("the skeleton has no skin weights".into());
    }
    Ok(())
}

/// Checks one vertex's influences, merges repeated joints, drops zeros, sorts by decreasing weight and
/// renormalises. Returns the sum before renormalising and whether a joint with weight was listed twice.
fn repair_influences(
    vertex: usize,
    influences: &mut Vec<Influence>,
    joints: usize,
) -> Result<(f32, bool), AssetError> {
    for inf in influences.iter() {
        if inf.joint as usize >= joints {
            return Err(AssetError::JointIndexOutOfRange { vertex, joint: inf.joint as u64, joints });
        }
        if !(inf.weight >= 0.0 && inf.weight.is_finite()) {
            return Err(AssetError::InvalidWeight { vertex, joint: inf.joint, weight: inf.weight });
        }
    }
    influences.retain(|inf| inf.weight > 0.0);
    influences.sort_by_key(|inf| inf.joint);
    let listed = influences.len();
    influences.dedup_by(|later, kept| {
        let same = later.joint == kept.joint;
        if same {
            kept.weight += later.weight;
        }
        same
    });
    // Decreasing weight, ties by joint index, so the order is canonical.
    influences.sort_by(|a, b| b.weight.total_cmp(&a.weight).then(a.joint.cmp(&b.joint)));
    // In f64 so that huge weights cannot overflow the sum.
    let sum: f64 = influences.iter().map(|inf| inf.weight as f64).sum();
    if sum <= 0.0 {
        return Err(AssetError::UnweightedVertex { vertex });
    }
    for inf in influences.iter_mut() {
        inf.weight = (inf.weight as f64 / sum) as f32;
    }
    // A weight tiny next to the others can round to 0 here; it carries nothing.
    let merged = influences.len() < listed;
    influences.retain(|inf| inf.weight > 0.0);
    Ok((sum as f32, merged))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repair_merges_sorts_renormalises_and_drops_weights_that_round_to_zero() {
        let inf = |joint, weight| Influence { joint, weight };
        let mut influences = vec![inf(2, 0.25), inf(1, 0.5), inf(2, 0.25), inf(0, 0.0)];
        assert_eq!(repair_influences(0, &mut influences, 3).unwrap(), (1.0, true));
        assert_eq!(influences, vec![inf(1, 0.5), inf(2, 0.5)]);
        // Found by the fuzzer: a weight tiny next to a huge one becomes 0 after dividing.
        let mut influences = vec![inf(0, 3e38), inf(1, 3e38), inf(2, 1e-30)];
        assert!(!repair_influences(0, &mut influences, 3).unwrap().1);
        assert_eq!(influences, vec![inf(0, 0.5), inf(1, 0.5)]);
        assert!(matches!(
            repair_influences(4, &mut vec![inf(0, 0.0)], 3),
            Err(AssetError::UnweightedVertex { vertex: 4 })
        ));
        assert!(matches!(
            repair_influences(4, &mut vec![inf(3, 1.0)], 3),
            Err(AssetError::JointIndexOutOfRange { .. })
        ));
        assert!(matches!(
            repair_influences(4, &mut vec![inf(0, f32::NAN)], 3),
            Err(AssetError::InvalidWeight { .. })
        ));
    }

    #[test]
    fn cycles_are_found_whatever_the_order() {
        assert_eq!(find_cycle(&[None, Some(0), Some(1)]), None);
        assert_eq!(find_cycle(&[Some(2), None, Some(0)]).map(|j| j == 0 || j == 2), Some(true));
        assert_eq!(find_cycle(&[Some(0)]), Some(0));
    }
}
