//! Sparse FlexiCubes on active voxels in the TRELLIS per-voxel layout (trellis.md §6.2-§6.4).
//!
//! Each active voxel carries `53 + 8 K` raw channels: sdf (8 corners), deform (8 x 3), weights (21),
//! colour (8 x K). Corner attributes `[sdf, deform, colour]` are averaged over the voxels sharing the
//! grid vertex (scatter mean; the consistency loss is the mean squared deviation from that average).
//! Extraction then runs over the one-ring (3^3) dilation of the active set, clipped to the grid: a cube
//! sharing a corner with an active voxel can be a surface cube, and its unowned corners take the
//! defaults (sdf +1, deform 0, colour 0) and its weights the defaults (raw 0). Without the dilation the
//! surface has holes.

use rayon::prelude::*;

use super::extract::{
    check_finite, corner_at, extract_surface, hash_coord, Fields, FlexiMesh, SurfaceCubes, MAX_RES,
};
use super::tables::corner_offset;
use super::{FlexiError, Result, WEIGHT_CHANNELS};
use crate::sparse::hash::{pack_coord, unpack_coord, VoxelHash};
use crate::tensor::{IndexTensor, Tensor};

/// Active voxels with their decoder outputs.
pub struct SparseVoxels {
    /// Cubes per axis of the grid.
    pub res: usize,
    /// Distinct voxel coordinates in `0..res`.
    pub coords: Vec<[i32; 3]>,
    /// `[M, 53 + 8 * color_channels]` raw per-voxel channels.
    pub features: Tensor,
    pub color_channels: usize,
    /// Added to every corner sdf before averaging (TRELLIS: `-1 / res`).
    pub sdf_bias: f32,
}

/// The mesh plus the sparse-path by-products.
pub struct SparseExtraction {
    pub mesh: FlexiMesh,
    /// Consistency loss of the shared corners (scalar).
    pub con_loss: Tensor,
    /// `[V, 3]` deformed positions and `[V]` averaged sdf of the touched vertices (TRELLIS tsdf outputs).
    pub tsdf_v: Tensor,
    pub tsdf_s: Tensor,
    /// `[M, 21]` raw cube weights of the active voxels (for the L1 term of [`SparseExtraction::reg_loss`]).
    pub weights: Tensor,
}

impl SparseExtraction {
    /// TRELLIS `reg_loss`: `con_loss + 0.5 mean(L_dev) (non-empty mesh) + 0.2 mean(|beta, alpha|)`.
    pub fn reg_loss(&self) -> Result<Tensor> {
        let mut loss = self.con_loss.add(&self.weights.narrow(1, 0, 20)?.abs().mean_all().scale(0.2))?;
        if self.mesh.l_dev.numel() > 0 {
            loss = loss.add(&self.mesh.l_dev.mean_all().scale(0.5))?;
        }
        Ok(loss)
    }
}

/// Runs FlexiCubes over the dilated active set.
pub fn extract_sparse(voxels: &SparseVoxels, training: bool) -> Result<SparseExtraction> {
    let (res, m, k) = (voxels.res, voxels.coords.len(), voxels.color_channels);
    let channels = 32 + WEIGHT_CHANNELS + 8 * k;
    if res == 0 || res > MAX_RES {
        return Err(FlexiError::Input(format!("resolution {res} out of range")));
    }
    if voxels.features.shape() != [m, channels] {
        return Err(FlexiError::Input(format!(
            "features: shape {:?}, expected [{m}, {channels}]",
            voxels.features.shape()
        )));
    }
    check_finite("features", &voxels.features)?;
    if !voxels.sdf_bias.is_finite() {
        return Err(FlexiError::Input(format!("sdf bias {} is not finite", voxels.sdf_bias)));
    }
    let mut voxel_rows = VoxelHash::with_capacity(m);
    for (row, c) in voxels.coords.iter().enumerate() {
        if c.iter().any(|&v| v < 0 || v as usize >= res) {
            return Err(FlexiError::Input(format!("voxel {c:?} outside the {res}^3 grid")));
        }
        if voxel_rows
            .insert(hash_coord(*c), row as u32)
            .map_err(|e| FlexiError::Input(e.to_string()))?
            .is_some()
        {
            return Err(FlexiError::Input(format!("voxel {c:?} listed twice")));
        }
    }
    // Packed keys sort x-major (the cube order the quad orientation relies on); coordinates are checked.
    let key = |c: [i32; 3]| pack_coord(hash_coord(c)).expect("coordinates within the grid");
    let unpack = |key: u64| {
        let [_, x, y, z] = unpack_coord(key);
        [x, y, z]
    };

    // Shared corners: vertex rows in x-major order, attributes averaged over the voxels touching them.
    let mut vertex_keys: Vec<u64> =
        voxels.coords.par_iter().flat_map_iter(|&c| (0..8).map(move |j| key(corner_at(c, j)))).collect();
    vertex_keys.par_sort_unstable();
    vertex_keys.dedup();
    let mut vertex_rows = VoxelHash::with_capacity(vertex_keys.len());
    for (row, &k) in vertex_keys.iter().enumerate() {
        vertex_rows
            .insert(hash_coord(unpack(k)), row as u32)
            .map_err(|e| FlexiError::Input(e.to_string()))?;
    }
    let vertex_row = |v: [i32; 3]| vertex_rows.get(hash_coord(v)).map(|r| r as usize);
    let touched = vertex_keys.len();
    let corner_rows: Vec<usize> = voxels
        .coords
        .par_iter()
        .flat_map_iter(|&c| (0..8).map(move |j| corner_at(c, j)))
        .map(|v| vertex_row(v).expect("every corner of an active voxel is a vertex"))
        .collect();
    let f = &voxels.features;
    let mut parts = vec![
        f.narrow(1, 0, 8)?.add_scalar(voxels.sdf_bias).reshape(&[m * 8, 1])?,
        f.narrow(1, 8, 24)?.reshape(&[m * 8, 3])?,
    ];
    if k > 0 {
        parts.push(f.narrow(1, 32 + WEIGHT_CHANNELS, 8 * k)?.reshape(&[m * 8, k])?);
    }
    let attributes = Tensor::concat(&parts, 1)?;
    let width = 4 + k;
    let row_index = |rows: &[usize]| IndexTensor {
        data: rows.iter().flat_map(|&r| std::iter::repeat_n(r, width)).collect(),
        shape: vec![rows.len(), width],
    };
    let mut per_vertex = vec![0.0f32; touched];
    corner_rows.iter().for_each(|&r| per_vertex[r] += 1.0);
    let averaged = Tensor::zeros(&[touched, width])
        .scatter_add(0, &row_index(&corner_rows), &attributes)?
        .div(&Tensor::from_vec(per_vertex, &[touched, 1])?)?;
    let deviation = attributes.sub(&averaged.index_select(0, &IndexTensor::from_slice(&corner_rows))?)?;
    let con_loss = deviation.mul(&deviation)?.mean_all();

    // One extra row holds the defaults of every unowned vertex.
    let mut default_row = vec![0.0; width];
    default_row[0] = 1.0;
    let table = Tensor::concat(&[averaged.clone(), Tensor::from_vec(default_row, &[1, width])?], 0)?;
    let sdf = table.narrow(1, 0, 1)?.reshape(&[touched + 1])?;
    let deform = table.narrow(1, 1, 3)?;
    let color = if k > 0 { Some(table.narrow(1, 4, k)?) } else { None };
    let sdf_values = sdf.to_vec();

    // A surface cube has an inside corner, and only touched vertices can be inside (the default is
    // +1), so the candidates are the in-grid cubes around inside touched vertices: all of them in the
    // dilation, and every surface cube of the dilation among them.
    let r = res as i32;
    let mut cube_keys: Vec<u64> = vertex_keys
        .par_iter()
        .zip(&sdf_values[..touched])
        .filter(|(_, &s)| s < 0.0)
        .flat_map_iter(|(&v, _)| {
            let v = unpack(v);
            (0..8).filter_map(move |k| {
                let o = corner_offset(k);
                let q = [v[0] - o[0], v[1] - o[1], v[2] - o[2]];
                q.iter().all(|&c| (0..r).contains(&c)).then(|| key(q))
            })
        })
        .collect();
    cube_keys.par_sort_unstable();
    cube_keys.dedup();
    const CHUNK: usize = 4096;
    let cubes = SurfaceCubes::collect(
        res,
        cube_keys.len().div_ceil(CHUNK),
        |i| cube_keys[i * CHUNK..cube_keys.len().min((i + 1) * CHUNK)].iter().map(|&key| unpack(key)),
        |v| {
            let row = vertex_row(v).unwrap_or(touched);
            (row, sdf_values[row])
        },
        |c| voxel_rows.get(hash_coord(c)).map(|r| r as usize),
    );
    let weights = f.narrow(1, 32, WEIGHT_CHANNELS)?;
    let fields = Fields { sdf: &sdf, deform: Some(&deform), color: color.as_ref(), weights: Some(&weights) };
    let mesh = extract_surface(&cubes, &fields, training)?;

    let base: Vec<f32> =
        vertex_keys.iter().flat_map(|&k| unpack(k).map(|v| v as f32 / res as f32 - 0.5)).collect();
    let tsdf_v = Tensor::from_vec(base, &[touched, 3])?
        .add(&averaged.narrow(1, 1, 3)?.tanh().scale(0.5 / res as f32))?;
    let tsdf_s = averaged.narrow(1, 0, 1)?.reshape(&[touched])?;
    Ok(SparseExtraction { mesh, con_loss, tsdf_v, tsdf_s, weights })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// A 2x2x1 block of active voxels in a 4^3 grid with random per-voxel channels (corner sdf away
    /// from zero, a negative core so the surface exists).
    fn voxels(features: Vec<f32>) -> SparseVoxels {
        let coords = vec![[1, 1, 1], [1, 2, 1], [2, 1, 1], [2, 2, 1]];
        let features = Tensor::from_vec(features, &[4, 53 + 8]).unwrap();
        SparseVoxels { res: 4, coords, features, color_channels: 1, sdf_bias: -0.25 }
    }

    fn random_features(seed: u64) -> Vec<f32> {
        let mut rng = Rng::new(seed);
        let mut out = Vec::new();
        for _ in 0..4 {
            for corner in 0..8 {
                let magnitude = rng.uniform_range(0.3, 1.0);
                // Corners at z = 1 (the block's lower face) inside; per-voxel values differ.
                out.push(if corner < 4 { -magnitude } else { magnitude });
            }
            out.extend((0..45 + 8).map(|_| 0.5 * rng.normal()));
        }
        out
    }

    fn loss(result: &SparseExtraction) -> Tensor {
        let v = &result.mesh.vertices;
        let w: Vec<f32> = (0..v.numel()).map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0).collect();
        let colors = result.mesh.colors.as_ref().unwrap().sum_all();
        v.mul(&Tensor::from_vec(w, v.shape()).unwrap())
            .unwrap()
            .sum_all()
            .add(&colors)
            .unwrap()
            .add(&result.reg_loss().unwrap())
            .unwrap()
            .add(&result.tsdf_v.sum_all().add(&result.tsdf_s.sum_all()).unwrap())
            .unwrap()
    }

    #[test]
    fn sparse_gradients_match_finite_differences() {
        for training in [false, true] {
            let values = random_features(11);
            let input = Tensor::from_vec(values.clone(), &[4, 61]).unwrap().requires_grad();
            let mut sparse = voxels(values.clone());
            sparse.features = input.clone();
            let result = extract_sparse(&sparse, training).unwrap();
            // The block's surface closes only through the dilated (default) cubes around it.
            assert!(super::super::surface_stats(&result.mesh.positions(), &result.mesh.faces).watertight);
            loss(&result).backward().unwrap();
            let grad = input.grad().unwrap().to_vec();
            let h = 1e-3f32;
            for j in 0..values.len() {
                let at = |delta: f32| {
                    let mut v = values.clone();
                    v[j] += delta;
                    loss(&extract_sparse(&voxels(v), training).unwrap()).item().unwrap() as f64
                };
                let numeric = (at(h) - at(-h)) / (2.0 * h as f64);
                let analytic = grad[j] as f64;
                assert!(
                    (numeric - analytic).abs() <= 3e-3 + 2e-2 * numeric.abs(),
                    "training {training}: channel {j}: autodiff {analytic} vs fd {numeric}"
                );
            }
        }
    }

    #[test]
    fn bad_voxels_are_rejected() {
        let mut v = voxels(random_features(1));
        v.coords[3] = [1, 1, 1];
        assert!(matches!(extract_sparse(&v, false), Err(FlexiError::Input(_))));
        v.coords[3] = [4, 0, 0];
        assert!(matches!(extract_sparse(&v, false), Err(FlexiError::Input(_))));
        v.coords[3] = [2, 2, 1];
        v.features = Tensor::zeros(&[4, 60]);
        assert!(matches!(extract_sparse(&v, false), Err(FlexiError::Input(_))));
        let mut nan = random_features(1);
        nan[5] = f32::NAN;
        assert!(matches!(extract_sparse(&voxels(nan), false), Err(FlexiError::Input(_))));
    }
}
