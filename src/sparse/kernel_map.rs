//! Kernel maps (rulebooks) of submanifold convolution, built once per coordinate set and kernel size.
//!
//! Offsets `δ ∈ {-r..r}^3` (`r = k / 2`) are enumerated x-major, z fastest; offset `o` of a map holds the
//! `(in_row, out_row)` pairs with `coords[in_row] = coords[out_row] + δ_o` (same batch item), sorted by
//! output row. The centre offset is the identity pairing and stores no pairs (its tap is one plain GEMM).
//!
//! Transpose: `(in, out)` pairs of `δ` are exactly the `(out, in)` pairs of `-δ`, and offset `-δ_o` has
//! index `k^3 - 1 - o`; so the backward pass reads the mirrored offset's list, already sorted by the row
//! it writes, and no transposed copy is stored.
//!
//! Build: fixed chunks of output rows look up each neighbour in the voxel hash in parallel; chunk results
//! concatenate in row order, so the map never depends on the thread count.

use rayon::prelude::*;

use super::tensor::SparseCoords;
use super::{shape_err, Result};

/// Output rows per parallel build task.
const BUILD_CHUNK: usize = 4096;

/// Largest accepted kernel size (a 7^3 kernel has 343 taps).
pub const MAX_KERNEL: usize = 7;

/// The rulebook of one submanifold convolution geometry.
#[derive(Debug)]
pub struct KernelMap {
    kernel: usize,
    offsets: Vec<[i32; 3]>,
    pairs: Vec<Vec<(u32, u32)>>,
}

impl KernelMap {
    /// Builds the map of an odd `kernel` over `coords`.
    pub fn build(coords: &SparseCoords, kernel: usize) -> Result<KernelMap> {
        if kernel % 2 == 0 || kernel > MAX_KERNEL {
            return shape_err("kernel map", format!("kernel size {kernel} is not odd in 1..={MAX_KERNEL}"));
        }
        let r = (kernel / 2) as i32;
        let offsets: Vec<[i32; 3]> = (-r..=r)
            .flat_map(|dx| (-r..=r).flat_map(move |dy| (-r..=r).map(move |dz| [dx, dy, dz])))
            .collect();
        let centre = offsets.len() / 2;
        let (points, hash) = (coords.coords(), coords.hash());
        let chunks: Vec<Vec<Vec<(u32, u32)>>> = points
            .par_chunks(BUILD_CHUNK)
            .enumerate()
            .map(|(chunk, rows)| {
                let mut lists = vec![Vec::new(); offsets.len()];
                for (i, c) in rows.iter().enumerate() {
                    let out_row = (chunk * BUILD_CHUNK + i) as u32;
                    for (o, d) in offsets.iter().enumerate() {
                        if o == centre {
                            continue;
                        }
                        if let Some(in_row) = hash.get([c[0], c[1] + d[0], c[2] + d[1], c[3] + d[2]]) {
                            lists[o].push((in_row, out_row));
                        }
                    }
                }
                lists
            })
            .collect();
        let pairs =
            (0..offsets.len()).map(|o| chunks.iter().flat_map(|c| c[o].iter().copied()).collect()).collect();
        Ok(KernelMap { kernel, offsets, pairs })
    }

    pub fn kernel(&self) -> usize {
        self.kernel
    }

    /// Number of offsets, `k^3`.
    pub fn taps(&self) -> usize {
        self.offsets.len()
    }

    /// Index of the zero offset.
    pub fn centre(&self) -> usize {
        self.offsets.len() / 2
    }

    pub fn offset(&self, o: usize) -> [i32; 3] {
        self.offsets[o]
    }

    /// `(in_row, out_row)` pairs of offset `o`, sorted by output row (empty for the centre).
    pub fn pairs(&self, o: usize) -> &[(u32, u32)] {
        &self.pairs[o]
    }

    /// The transposed pairs of offset `o` as `(out_row, in_row)`, sorted by input row: the pairs of the
    /// mirrored offset.
    pub fn transposed_pairs(&self, o: usize) -> &[(u32, u32)] {
        &self.pairs[self.offsets.len() - 1 - o]
    }

    /// Pairs over all offsets, the centre's identity pairs included (`rows` voxels).
    pub fn total_pairs(&self, rows: usize) -> usize {
        rows + self.pairs.iter().map(Vec::len).sum::<usize>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_match_brute_force_and_transpose_by_mirroring() {
        let mut rng = crate::rng::Rng::new(3);
        let mut coords: Vec<[i32; 4]> = Vec::new();
        for b in 0..2 {
            for x in 0..6 {
                for y in 0..6 {
                    for z in 0..6 {
                        if rng.uniform() < 0.3 {
                            coords.push([b, x, y, z]);
                        }
                    }
                }
            }
        }
        let set = SparseCoords::new(coords.clone(), 2).unwrap();
        let map = KernelMap::build(&set, 3).unwrap();
        assert_eq!(map.taps(), 27);
        assert_eq!(map.offset(map.centre()), [0, 0, 0]);
        for o in 0..27 {
            let d = map.offset(o);
            let mut want = Vec::new();
            for (out_row, p) in coords.iter().enumerate() {
                for (in_row, q) in coords.iter().enumerate() {
                    let hit =
                        q[0] == p[0] && q[1] == p[1] + d[0] && q[2] == p[2] + d[1] && q[3] == p[3] + d[2];
                    if hit && o != map.centre() {
                        want.push((in_row as u32, out_row as u32));
                    }
                }
            }
            assert_eq!(map.pairs(o), want.as_slice(), "offset {d:?}");
            let mut transposed: Vec<(u32, u32)> = want.iter().map(|&(i, o)| (o, i)).collect();
            transposed.sort_by_key(|p| p.1);
            assert_eq!(map.transposed_pairs(o), transposed.as_slice(), "transpose of {d:?}");
        }
        assert!(KernelMap::build(&set, 2).is_err());
    }
}
