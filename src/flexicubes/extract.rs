//! The FlexiCubes core shared by the dense and sparse entries: surface cubes -> case ids (with the
//! ambiguity fix) -> surface edges -> weighted dual vertices -> oriented quads -> triangles, plus L_dev.
//!
//! Topology is computed on plain values; geometry is composed from tensor ops over three row tables
//! that the entries provide: vertex fields (sdf, deform, colour rows), cube weight rows, and per-cube
//! corner rows. Several vertices may share one row (the sparse entry's default vertex): topology keys
//! vertices by grid coordinate, never by row.

use rayon::prelude::*;

use super::tables::{case_tables, corner_offset, CUBE_EDGES};
use super::{FlexiError, Result, WEIGHT_CHANNELS, WEIGHT_SCALE};
use crate::sparse::hash::{pack_coord, unpack_coord, VoxelHash, MAX_COMPONENT};
use crate::sparse::Coord;
use crate::tensor::{IndexTensor, Tensor};

/// A full vertex grid (the dense entry's input).
pub struct DenseFields {
    /// Cubes per axis; the vertex grid has `res + 1` per axis.
    pub res: usize,
    /// `[(res+1)^3]` signed distances (x-major), negative inside.
    pub sdf: Tensor,
    /// `[(res+1)^3, 3]` raw deformation (bounded by tanh), or none.
    pub deform: Option<Tensor>,
    /// `[res^3, 21]` raw cube weights, or none (defaults).
    pub weights: Option<Tensor>,
    /// `[(res+1)^3, K]` raw vertex colours (sigmoid applied), or none.
    pub color: Option<Tensor>,
}

/// An extracted mesh; all tensors are differentiable functions of the inputs.
#[derive(Clone, Debug)]
pub struct FlexiMesh {
    /// `[N, 3]` world positions (dual vertices, then training-split centre vertices).
    pub vertices: Tensor,
    /// Outward-facing (counter-clockwise seen from outside) triangles.
    pub faces: Vec<[u32; 3]>,
    /// `[N, K]` interpolated vertex colours (after the sigmoid), when colours were given.
    pub colors: Option<Tensor>,
    /// `[P]` L_dev per (dual vertex, edge) pair (FlexiCubes Eq. 8); `[0]` for an empty mesh.
    pub l_dev: Tensor,
    /// Number of dual vertices (the first rows of `vertices`).
    pub dual_vertices: usize,
}

impl FlexiMesh {
    /// Positions as plain vectors (no graph).
    pub fn positions(&self) -> Vec<[f32; 3]> {
        self.vertices.values().chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect()
    }
}

/// The surface cubes handed to the core, in x-major cube order (the quad orientation relies on it).
pub(crate) struct SurfaceCubes {
    pub res: usize,
    /// Row of each cube in the weight table, `None` for default weights.
    pub weight_rows: Vec<Option<usize>>,
    /// Compact vertex id of each corner.
    pub corners: Vec<[u32; 8]>,
    pub coords: Vec<[i32; 3]>,
    /// Per compact vertex: its row in the vertex fields and its grid coordinate.
    pub vertex_rows: Vec<usize>,
    pub vertex_coords: Vec<[i32; 3]>,
}

/// Largest resolution: vertex coordinates must fit the voxel hash's components.
pub(crate) const MAX_RES: usize = MAX_COMPONENT as usize;

/// The voxel-hash coordinate of a grid point (batch 0).
pub(crate) fn hash_coord(c: [i32; 3]) -> Coord {
    [0, c[0], c[1], c[2]]
}

/// Inserts `c` with the next row unless present; the row of `c`.
fn row_of(table: &mut VoxelHash, c: [i32; 3], next: usize) -> u32 {
    table.insert(hash_coord(c), next as u32).expect("grid coordinates fit the hash").unwrap_or(next as u32)
}

/// The exact packed key of a grid point (x-major order, like the grid).
fn grid_key(c: [i32; 3]) -> u64 {
    pack_coord(hash_coord(c)).expect("grid coordinates fit the hash")
}

/// A surface cube found by [`SurfaceCubes::collect`], before the vertices are numbered.
struct Found {
    coord: [i32; 3],
    weight_row: Option<usize>,
}

impl SurfaceCubes {
    /// Keeps the candidate cubes with 1..7 inside corners. The candidates come in `chunks` pieces,
    /// `chunk(i)` listing piece `i`; the pieces are scanned in parallel and concatenated in order, so the
    /// result follows the candidates' (x-major) order whatever the thread count. `corner(c)` gives a
    /// vertex's field row and sdf; `weight_row(cube)` its weight row. Compact vertex ids follow the
    /// vertices' grid order.
    pub fn collect<I: Iterator<Item = [i32; 3]>>(
        res: usize,
        chunks: usize,
        chunk: impl Fn(usize) -> I + Sync,
        corner: impl Fn([i32; 3]) -> (usize, f32) + Sync,
        weight_row: impl Fn([i32; 3]) -> Option<usize> + Sync,
    ) -> SurfaceCubes {
        let found: Vec<Found> = (0..chunks)
            .into_par_iter()
            .flat_map_iter(|i| {
                chunk(i).filter_map(|cube| {
                    let inside = (0..8).filter(|&k| corner(corner_at(cube, k)).1 < 0.0).count();
                    (inside != 0 && inside != 8).then(|| Found { coord: cube, weight_row: weight_row(cube) })
                })
            })
            .collect();
        // Several vertices may share a row, so number them by grid key (sorted, unique).
        let mut vertices: Vec<u64> =
            found.par_iter().flat_map_iter(|f| (0..8).map(|k| grid_key(corner_at(f.coord, k)))).collect();
        vertices.par_sort_unstable();
        vertices.dedup();
        let corners = found
            .par_iter()
            .map(|f| {
                std::array::from_fn(|k| {
                    let key = grid_key(corner_at(f.coord, k));
                    vertices.binary_search(&key).expect("every corner was listed") as u32
                })
            })
            .collect();
        let vertex_coords: Vec<[i32; 3]> = vertices
            .iter()
            .map(|&key| {
                let [_, x, y, z] = unpack_coord(key);
                [x, y, z]
            })
            .collect();
        SurfaceCubes {
            res,
            weight_rows: found.iter().map(|f| f.weight_row).collect(),
            corners,
            coords: found.iter().map(|f| f.coord).collect(),
            vertex_rows: vertex_coords.iter().map(|&c| corner(c).0).collect(),
            vertex_coords,
        }
    }
}

/// Grid point of corner `k` of `cube`.
pub(crate) fn corner_at(cube: [i32; 3], k: usize) -> [i32; 3] {
    let o = corner_offset(k);
    [cube[0] + o[0], cube[1] + o[1], cube[2] + o[2]]
}

/// The vertex and cube tables the core gathers from.
pub(crate) struct Fields<'a> {
    pub sdf: &'a Tensor,
    pub deform: Option<&'a Tensor>,
    pub color: Option<&'a Tensor>,
    pub weights: Option<&'a Tensor>,
}

/// Rejects NaN and infinite inputs (they would reach the outputs).
pub(crate) fn check_finite(name: &str, t: &Tensor) -> Result<()> {
    match t.values().iter().position(|v| !v.is_finite()) {
        Some(i) => Err(FlexiError::Input(format!("{name}: non-finite value at flat index {i}"))),
        None => Ok(()),
    }
}

fn check_rows(name: &str, t: &Tensor, rows: usize, cols: Option<usize>) -> Result<()> {
    check_finite(name, t)?;
    let ok = match cols {
        None => t.shape() == [rows],
        Some(c) => t.shape() == [rows, c],
    };
    if ok {
        Ok(())
    } else {
        Err(FlexiError::Input(format!(
            "{name}: shape {:?}, expected [{rows}{}]",
            t.shape(),
            match cols {
                Some(c) => format!(", {c}"),
                None => String::new(),
            }
        )))
    }
}

/// Runs FlexiCubes on a dense vertex grid (all `res^3` cubes).
pub fn extract_dense(fields: &DenseFields, training: bool) -> Result<FlexiMesh> {
    let res = fields.res;
    if res == 0 || res > MAX_RES {
        return Err(FlexiError::Input(format!("resolution {res} out of range")));
    }
    let n = res + 1;
    check_rows("sdf", &fields.sdf, n * n * n, None)?;
    if let Some(d) = &fields.deform {
        check_rows("deform", d, n * n * n, Some(3))?;
    }
    if let Some(w) = &fields.weights {
        check_rows("weights", w, res * res * res, Some(WEIGHT_CHANNELS))?;
    }
    if let Some(c) = &fields.color {
        check_finite("color", c)?;
        if c.rank() != 2 || c.shape()[0] != n * n * n {
            return Err(FlexiError::Input(format!(
                "color: shape {:?}, expected [{}, K]",
                c.shape(),
                n * n * n
            )));
        }
    }
    let sdf = fields.sdf.values();
    let vertex = |c: [i32; 3]| (c[0] as usize * n + c[1] as usize) * n + c[2] as usize;
    // Corner k's offset in the vertex array; a plain sign scan per slab keeps only the surface cubes.
    let step: [usize; 8] = std::array::from_fn(|k| (k & 1) * n * n + (k >> 1 & 1) * n + (k >> 2 & 1));
    let sdf: &[f32] = &sdf;
    let slab = |x: usize| {
        let mut out = Vec::new();
        for y in 0..res {
            let row = (x * n + y) * n;
            for z in 0..res {
                let inside = step.iter().filter(|&&d| sdf[row + z + d] < 0.0).count();
                if inside != 0 && inside != 8 {
                    out.push([x as i32, y as i32, z as i32]);
                }
            }
        }
        out.into_iter()
    };
    let cubes = SurfaceCubes::collect(
        res,
        res,
        slab,
        |c| (vertex(c), sdf[vertex(c)]),
        |c| Some((c[0] as usize * res + c[1] as usize) * res + c[2] as usize),
    );
    let fields = Fields {
        sdf: &fields.sdf,
        deform: fields.deform.as_ref(),
        color: fields.color.as_ref(),
        weights: fields.weights.as_ref(),
    };
    extract_surface(&cubes, &fields, training)
}

/// Case ids of the surface cubes after the ambiguity fix (trellis.md §7.3 step 3).
fn case_ids(cubes: &SurfaceCubes, inside: &[bool]) -> Vec<u8> {
    let tables = case_tables();
    let raw: Vec<u8> = cubes
        .corners
        .iter()
        .map(|ids| (0..8).filter(|&k| inside[ids[k] as usize]).fold(0u8, |c, k| c | 1 << k))
        .collect();
    let mut flagged = VoxelHash::with_capacity(64);
    for (i, (&xyz, &case)) in cubes.coords.iter().zip(&raw).enumerate() {
        if tables.check[case as usize].is_some() {
            row_of(&mut flagged, xyz, i);
        }
    }
    raw.iter()
        .zip(&cubes.coords)
        .map(|(&case, xyz)| match tables.check[case as usize] {
            Some(chk) => {
                let adj: [i32; 3] = std::array::from_fn(|i| xyz[i] + chk.direction[i]);
                // Only grid cubes are in `flagged`, so a neighbour outside the grid never matches.
                if flagged.get(hash_coord(adj)).is_some() {
                    chk.replacement
                } else {
                    case
                }
            }
            None => case,
        })
        .collect()
}

fn index(data: Vec<usize>) -> IndexTensor {
    IndexTensor::from_slice(&data)
}

/// Replicates a 1-D index over `cols` columns (a `[P, cols]` index for row-wise gather/scatter).
fn row_index(rows: &[usize], cols: usize) -> IndexTensor {
    let data = rows.iter().flat_map(|&r| std::iter::repeat_n(r, cols)).collect();
    IndexTensor { data, shape: vec![rows.len(), cols] }
}

/// Scatter-adds the rows of `src: [P, C]` into `rows` output rows by `targets`.
fn scatter_rows(src: &Tensor, targets: &[usize], rows: usize) -> Result<Tensor> {
    let cols = src.shape()[1];
    Ok(Tensor::zeros(&[rows, cols]).scatter_add(0, &row_index(targets, cols), src)?)
}

/// Activated weights of the surface cubes: `([S, 12] beta, [S, 8] alpha, [S] gamma)`.
fn cube_weights(cubes: &SurfaceCubes, weights: Option<&Tensor>) -> Result<(Tensor, Tensor, Tensor)> {
    let s = cubes.corners.len();
    let raw = match weights {
        Some(w) => {
            let rows = w.shape()[0];
            let table = Tensor::concat(&[w.clone(), Tensor::zeros(&[1, WEIGHT_CHANNELS])], 0)?;
            let pick = cubes.weight_rows.iter().map(|r| r.unwrap_or(rows)).collect();
            table.index_select(0, &index(pick))?
        }
        None => Tensor::zeros(&[s, WEIGHT_CHANNELS]),
    };
    let activate = |t: Tensor| t.tanh().affine(WEIGHT_SCALE, 1.0);
    let beta = activate(raw.narrow(1, 0, 12)?);
    let alpha = activate(raw.narrow(1, 12, 8)?);
    let gamma =
        raw.narrow(1, 20, 1)?.reshape(&[s])?.sigmoid().affine(WEIGHT_SCALE, (1.0 - WEIGHT_SCALE) / 2.0);
    Ok((beta, alpha, gamma))
}

/// The core: FlexiCubes on prepared surface cubes.
pub(crate) fn extract_surface(cubes: &SurfaceCubes, fields: &Fields, training: bool) -> Result<FlexiMesh> {
    let tables = case_tables();
    let res = cubes.res as f32;
    let vertex_rows = index(cubes.vertex_rows.clone());
    let sdf = fields.sdf.index_select(0, &vertex_rows)?;
    let sdf_values = sdf.to_vec();
    let inside: Vec<bool> = sdf_values.iter().map(|&s| s < 0.0).collect();
    let cases = case_ids(cubes, &inside);

    // Positions (and colours) of the compact vertices, as one feature table [U, 3 + K].
    let base: Vec<f32> = cubes.vertex_coords.iter().flat_map(|c| c.map(|v| v as f32 / res - 0.5)).collect();
    let mut positions = Tensor::from_vec(base, &[cubes.vertex_rows.len(), 3])?;
    if let Some(d) = fields.deform {
        positions = positions.add(&d.index_select(0, &vertex_rows)?.tanh().scale(0.5 / res))?;
    }
    let color_channels = fields.color.map_or(0, |c| c.shape()[1]);
    let features = match fields.color {
        Some(c) => Tensor::concat(&[positions, c.index_select(0, &vertex_rows)?.sigmoid()], 1)?,
        None => positions,
    };

    // Dual vertices: one per edge group; pairs (dual vertex, cube edge) in cube, group, edge order.
    let (mut pair_vd, mut pair_a, mut pair_b, mut pair_alpha_a, mut pair_alpha_b, mut pair_beta) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut vd_cube = Vec::new();
    // Global edges keyed by (axis, lower endpoint) in a voxel hash.
    let mut edge_slot = VoxelHash::with_capacity(cubes.corners.len() * 3);
    // Per surface edge: its first endpoint and the dual vertices around it in cube order.
    let mut surface_edges: Vec<(u32, Vec<usize>)> = Vec::new();
    for (cube, (&case, ids)) in cases.iter().zip(&cubes.corners).enumerate() {
        for &group in &tables.groups[case as usize][..tables.num_vd[case as usize] as usize] {
            let vd = vd_cube.len();
            vd_cube.push(cube);
            for e in (0..12).filter(|&e| group >> e & 1 == 1) {
                let [a, b] = CUBE_EDGES[e];
                pair_vd.push(vd);
                pair_a.push(ids[a] as usize);
                pair_b.push(ids[b] as usize);
                pair_alpha_a.push(cube * 8 + a);
                pair_alpha_b.push(cube * 8 + b);
                pair_beta.push(cube * 12 + e);
                let (ca, cb) = (cubes.vertex_coords[ids[a] as usize], cubes.vertex_coords[ids[b] as usize]);
                let axis = (0..3).find(|&i| ca[i] != cb[i]).expect("an edge joins two grid points");
                let lower = if ca[axis] < cb[axis] { ca } else { cb };
                let key = [axis as i32, lower[0], lower[1], lower[2]];
                let next = surface_edges.len() as u32;
                let slot = match edge_slot.insert(key, next).expect("grid coordinates fit the hash") {
                    Some(slot) => slot as usize,
                    None => {
                        surface_edges.push((ids[a], Vec::new()));
                        next as usize
                    }
                };
                surface_edges[slot].1.push(vd);
            }
        }
    }
    let dual_count = vd_cube.len();
    if dual_count == 0 {
        let empty = Tensor::zeros(&[0, 3]);
        return Ok(FlexiMesh {
            vertices: empty,
            faces: Vec::new(),
            colors: fields.color.map(|_| Tensor::zeros(&[0, color_channels])),
            l_dev: Tensor::zeros(&[0]),
            dual_vertices: 0,
        });
    }

    let (beta, alpha, gamma) = cube_weights(cubes, fields.weights)?;
    let pairs = pair_vd.len();
    let column = |t: Tensor| t.reshape(&[pairs, 1]);
    let (ia, ib) = (index(pair_a), index(pair_b));
    let (s_a, s_b) = (sdf.index_select(0, &ia)?, sdf.index_select(0, &ib)?);
    let alpha_flat = alpha.reshape(&[cubes.corners.len() * 8])?;
    let w_a = column(s_a.mul(&alpha_flat.index_select(0, &index(pair_alpha_a))?)?)?;
    let w_b = column(s_b.mul(&alpha_flat.index_select(0, &index(pair_alpha_b))?)?)?;
    let (f_a, f_b) = (features.index_select(0, &ia)?, features.index_select(0, &ib)?);
    let crossing = f_a.mul(&w_b)?.sub(&f_b.mul(&w_a)?)?.div(&w_b.sub(&w_a)?)?;
    let beta_pair = column(beta.reshape(&[cubes.corners.len() * 12])?.index_select(0, &index(pair_beta))?)?;
    let weighted = scatter_rows(&crossing.mul(&beta_pair)?, &pair_vd, dual_count)?;
    let beta_sum = scatter_rows(&beta_pair, &pair_vd, dual_count)?;
    let dual = weighted.div(&beta_sum)?;

    // L_dev: deviation of each plain crossing's distance to its dual vertex from the group mean.
    let plain = f_a
        .narrow(1, 0, 3)?
        .mul(&column(s_b.clone())?)?
        .sub(&f_b.narrow(1, 0, 3)?.mul(&column(s_a.clone())?)?)?
        .div(&column(s_b.sub(&s_a)?)?)?;
    let vd_index = index(pair_vd.clone());
    let offset = plain.sub(&dual.narrow(1, 0, 3)?.index_select(0, &vd_index)?)?;
    // The tiny epsilon keeps the gradient of a zero distance finite (its value is below f32 resolution).
    let distance = offset.mul(&offset)?.sum(1, false)?.add_scalar(1e-20).sqrt();
    let mut edges_per_vd = vec![0.0f32; dual_count];
    pair_vd.iter().for_each(|&v| edges_per_vd[v] += 1.0);
    let mean_distance = scatter_rows(&column(distance.clone())?, &pair_vd, dual_count)?
        .div(&Tensor::from_vec(edges_per_vd, &[dual_count, 1])?)?
        .reshape(&[dual_count])?;
    let l_dev = distance.sub(&mean_distance.index_select(0, &vd_index)?)?.abs();

    // Quads around surface edges shared by 4 surface cubes, oriented by the side of the first endpoint.
    // FlexiCubes tests `s_first > 0`; an endpoint with s = 0 is outside (s < 0 is inside), so testing
    // "not inside" is the same rule except that it stays consistent when an sdf is exactly zero.
    let quads: Vec<[usize; 4]> = surface_edges
        .iter()
        .filter(|(_, around)| around.len() == 4)
        .map(
            |(first, q)| {
                if !inside[*first as usize] {
                    [q[0], q[1], q[3], q[2]]
                } else {
                    [q[2], q[3], q[1], q[0]]
                }
            },
        )
        .collect();
    let vd_gamma = gamma.index_select(0, &index(vd_cube))?;
    let (vertices_features, faces) = if training {
        let flat: Vec<usize> = quads.iter().flatten().copied().collect();
        let width = 3 + color_channels;
        let corners = dual.index_select(0, &index(flat.clone()))?.reshape(&[quads.len(), 4, width])?;
        let g = vd_gamma.index_select(0, &index(flat))?.reshape(&[quads.len(), 4])?;
        let corner = |i: usize| corners.narrow(1, i, 1).and_then(|t| t.reshape(&[quads.len(), width]));
        let gamma_at = |i: usize| g.narrow(1, i, 1);
        let g02 = gamma_at(0)?.mul(&gamma_at(2)?)?;
        let g13 = gamma_at(1)?.mul(&gamma_at(3)?)?;
        let mid02 = corner(0)?.add(&corner(2)?)?.scale(0.5);
        let mid13 = corner(1)?.add(&corner(3)?)?.scale(0.5);
        let centre = mid02.mul(&g02)?.add(&mid13.mul(&g13)?)?.div(&g02.add(&g13)?.add_scalar(1e-8))?;
        let faces = quads
            .iter()
            .enumerate()
            .flat_map(|(i, q)| {
                let c = (dual_count + i) as u32;
                let q = q.map(|v| v as u32);
                [[q[0], q[1], c], [q[1], q[2], c], [q[2], q[3], c], [q[3], q[0], c]]
            })
            .collect();
        (Tensor::concat(&[dual, centre], 0)?, faces)
    } else {
        let g = vd_gamma.to_vec();
        let faces = quads
            .iter()
            .flat_map(|q| {
                let q = q.map(|v| v as u32);
                if g[q[0] as usize] * g[q[2] as usize] > g[q[1] as usize] * g[q[3] as usize] {
                    [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
                } else {
                    [[q[0], q[1], q[3]], [q[3], q[1], q[2]]]
                }
            })
            .collect();
        (dual, faces)
    };
    let vertices = vertices_features.narrow(1, 0, 3)?;
    let colors = match fields.color {
        Some(_) => Some(vertices_features.narrow(1, 3, color_channels)?),
        None => None,
    };
    Ok(FlexiMesh { vertices, faces, colors, l_dev, dual_vertices: dual_count })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// A 3^3-cube field with a positive border (a closed surface around the interior vertices), inputs
    /// well away from the sign change so finite differences never change the topology.
    fn random_fields(seed: u64) -> [Vec<f32>; 4] {
        let mut rng = Rng::new(seed);
        let (res, n) = (3, 4);
        let mut sdf = Vec::new();
        for x in 0..n {
            for y in 0..n {
                for z in 0..n {
                    let border = [x, y, z].iter().any(|&v| v == 0 || v == res);
                    let magnitude = rng.uniform_range(0.2, 1.0);
                    let inside = !border && rng.uniform() < 0.6;
                    sdf.push(if inside { -magnitude } else { magnitude });
                }
            }
        }
        let mut draw = |len: usize| (0..len).map(|_| 0.7 * rng.normal()).collect::<Vec<f32>>();
        [sdf, draw(n * n * n * 3), draw(res * res * res * WEIGHT_CHANNELS), draw(n * n * n * 2)]
    }

    fn shapes() -> [Vec<usize>; 4] {
        [vec![64], vec![64, 3], vec![27, WEIGHT_CHANNELS], vec![64, 2]]
    }

    fn run(inputs: &[Tensor; 4], training: bool) -> FlexiMesh {
        let fields = DenseFields {
            res: 3,
            sdf: inputs[0].clone(),
            deform: Some(inputs[1].clone()),
            weights: Some(inputs[2].clone()),
            color: Some(inputs[3].clone()),
        };
        extract_dense(&fields, training).unwrap()
    }

    /// Fixed pseudo-random projection weights for the outputs.
    fn projection(len: usize, salt: u64) -> Vec<f64> {
        let mut rng = Rng::new(1000 + salt);
        (0..len).map(|_| rng.uniform_range(-1.0, 1.0) as f64).collect()
    }

    /// `sum(w_v * vertices) + sum(w_c * colors) + sum(w_l * l_dev)` in f64 from values.
    fn loss_value(mesh: &FlexiMesh) -> f64 {
        let dot = |t: &Tensor, salt| {
            t.values().iter().zip(projection(t.numel(), salt)).map(|(&a, b)| a as f64 * b).sum::<f64>()
        };
        dot(&mesh.vertices, 0) + dot(mesh.colors.as_ref().unwrap(), 1) + dot(&mesh.l_dev, 2)
    }

    fn loss_tensor(mesh: &FlexiMesh) -> Tensor {
        let dot = |t: &Tensor, salt| {
            let w: Vec<f32> = projection(t.numel(), salt).iter().map(|&v| v as f32).collect();
            t.mul(&Tensor::from_vec(w, t.shape()).unwrap()).unwrap().sum_all()
        };
        dot(&mesh.vertices, 0)
            .add(&dot(mesh.colors.as_ref().unwrap(), 1))
            .unwrap()
            .add(&dot(&mesh.l_dev, 2))
            .unwrap()
    }

    #[test]
    fn gradients_match_finite_differences() {
        for (seed, training) in [(3, false), (4, true), (5, true)] {
            let values = random_fields(seed);
            let shapes = shapes();
            let inputs: [Tensor; 4] = std::array::from_fn(|i| {
                Tensor::from_vec(values[i].clone(), &shapes[i]).unwrap().requires_grad()
            });
            let mesh = run(&inputs, training);
            assert!(mesh.faces.len() >= 8, "seed {seed}: the field has a surface");
            loss_tensor(&mesh).backward().unwrap();
            let names = ["sdf", "deform", "weights", "color"];
            for (i, name) in names.iter().enumerate() {
                let grad = inputs[i].grad().expect("every input receives a gradient").to_vec();
                assert!(grad.iter().any(|&g| g != 0.0), "{name}: all-zero gradient");
                let h = 1e-3f32;
                for j in 0..values[i].len() {
                    let perturbed = |delta: f32| {
                        let ins: [Tensor; 4] = std::array::from_fn(|k| {
                            let mut v = values[k].clone();
                            if k == i {
                                v[j] += delta;
                            }
                            Tensor::from_vec(v, &shapes[k]).unwrap()
                        });
                        loss_value(&run(&ins, training))
                    };
                    let numeric = (perturbed(h) - perturbed(-h)) / (2.0 * h as f64);
                    let analytic = grad[j] as f64;
                    assert!(
                        (numeric - analytic).abs() <= 2e-3 + 2e-2 * numeric.abs(),
                        "seed {seed} training {training}: d/d{name}[{j}] autodiff {analytic} vs fd {numeric}"
                    );
                }
            }
        }
    }

    #[test]
    fn bad_dense_inputs_are_rejected() {
        let [sdf, ..] = random_fields(1);
        let mut fields = DenseFields {
            res: 3,
            sdf: Tensor::from_vec(sdf.clone(), &[64]).unwrap(),
            deform: None,
            weights: Some(Tensor::zeros(&[26, WEIGHT_CHANNELS])),
            color: None,
        };
        assert!(matches!(extract_dense(&fields, false), Err(FlexiError::Input(_))));
        fields.weights = None;
        let mut nan = sdf;
        nan[9] = f32::NAN;
        fields.sdf = Tensor::from_vec(nan, &[64]).unwrap();
        assert!(matches!(extract_dense(&fields, false), Err(FlexiError::Input(_))));
        fields.res = 0;
        assert!(matches!(extract_dense(&fields, false), Err(FlexiError::Input(_))));
    }

    #[test]
    fn ambiguity_fix_inverts_two_flagged_cubes_sharing_their_ambiguous_face() {
        // Cubes (1,1,1) and (1,1,2) of a 4^3 grid: the lower has case 159 (looks up +z), the upper 249
        // (looks down -z); their shared face has inside corners on a diagonal. Everything else outside.
        let n = 5;
        let mut sdf = vec![1.0f32; n * n * n];
        let at = |x: usize, y: usize, z: usize| (x * n + y) * n + z;
        for (x, y) in [(1, 1), (2, 1), (1, 2), (2, 2)] {
            sdf[at(x, y, 1)] = -1.0;
            sdf[at(x, y, 3)] = -1.0;
        }
        sdf[at(1, 1, 2)] = -1.0;
        sdf[at(2, 2, 2)] = -1.0;
        let cubes = SurfaceCubes::collect(
            4,
            4,
            |x| (0..4).flat_map(move |y| (0..4).map(move |z| [x as i32, y, z])),
            |c| {
                (
                    at(c[0] as usize, c[1] as usize, c[2] as usize),
                    sdf[at(c[0] as usize, c[1] as usize, c[2] as usize)],
                )
            },
            |_| None,
        );
        let inside: Vec<bool> = cubes.vertex_rows.iter().map(|&r| sdf[r] < 0.0).collect();
        let cases = case_ids(&cubes, &inside);
        let case_at = |c: [i32; 3]| cases[cubes.coords.iter().position(|&q| q == c).unwrap()];
        assert_eq!(case_at([1, 1, 1]), 255 - 159);
        assert_eq!(case_at([1, 1, 2]), 255 - 249);
        let fields = DenseFields {
            res: 4,
            sdf: Tensor::from_vec(sdf, &[n * n * n]).unwrap(),
            deform: None,
            weights: None,
            color: None,
        };
        let mesh = extract_dense(&fields, false).unwrap();
        assert!(super::super::surface_stats(&mesh.positions(), &mesh.faces).watertight);
    }
}
