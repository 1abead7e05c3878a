//! [`SparseTensor`]: a shared coordinate set plus a `[N, C]` feature tensor.
//!
//! [`SparseCoords`] owns the coordinates `[N]` of `(b, x, y, z)`, the per-item row ranges and the voxel
//! hash (built at construction, which also rejects duplicates). Ops that keep the coordinates
//! ([`SparseTensor::with_feats`]) share the same `Arc<SparseCoords>`, so caches attached to it (kernel
//! maps) are built once for a whole stack of layers.

use std::collections::HashMap;
use std::ops::Range;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use super::hash::VoxelHash;
use super::kernel_map::KernelMap;
use super::{shape_err, Coord, Result, SparseError};
use crate::tensor::Tensor;

/// An immutable, validated voxel coordinate set with its caches.
#[derive(Debug)]
pub struct SparseCoords {
    coords: Vec<Coord>,
    layout: Vec<Range<usize>>,
    hash: VoxelHash,
    /// Kernel maps by kernel size, built on first use.
    maps: Mutex<HashMap<usize, Arc<KernelMap>>>,
    map_builds: AtomicUsize,
    /// Set on the output of a downsample: how to get back to the finer coordinates.
    link: Option<DownsampleLink>,
}

/// What a downsampled coordinate set remembers of its finer source.
#[derive(Debug)]
pub struct DownsampleLink {
    pub fine: Arc<SparseCoords>,
    pub factor: usize,
    /// Row of each fine voxel's parent.
    pub parent: Vec<u32>,
}

impl SparseCoords {
    /// Validates `coords` (components in range, no duplicates, batch indices in `0..batch_size` and
    /// non-decreasing so each item's rows are contiguous) and builds the hash.
    pub fn new(coords: Vec<Coord>, batch_size: usize) -> Result<SparseCoords> {
        let mut layout = vec![0..0; batch_size];
        let mut current = 0usize;
        for (row, c) in coords.iter().enumerate() {
            let b = c[0];
            if b < 0 || b as usize >= batch_size || (b as usize) < current {
                return Err(SparseError::BatchOrder { row, batch: b, batch_size });
            }
            while current < b as usize {
                current += 1;
                layout[current] = row..row;
            }
            layout[current].end = row + 1;
        }
        for item in current + 1..batch_size {
            layout[item] = coords.len()..coords.len();
        }
        let hash = VoxelHash::from_coords(&coords)?;
        Ok(SparseCoords {
            coords,
            layout,
            hash,
            maps: Mutex::default(),
            map_builds: AtomicUsize::new(0),
            link: None,
        })
    }

    /// A coarse coordinate set produced by a downsample of `link.fine`.
    pub(crate) fn with_link(
        coords: Vec<Coord>,
        batch_size: usize,
        link: DownsampleLink,
    ) -> Result<SparseCoords> {
        Ok(SparseCoords { link: Some(link), ..SparseCoords::new(coords, batch_size)? })
    }

    /// The child -> parent link when these coordinates came from a downsample.
    pub fn downsample_link(&self) -> Option<&DownsampleLink> {
        self.link.as_ref()
    }

    pub fn coords(&self) -> &[Coord] {
        &self.coords
    }

    /// Row range of each batch item.
    pub fn layout(&self) -> &[Range<usize>] {
        &self.layout
    }

    pub fn hash(&self) -> &VoxelHash {
        &self.hash
    }

    pub fn len(&self) -> usize {
        self.coords.len()
    }

    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    pub fn batch_size(&self) -> usize {
        self.layout.len()
    }

    /// The submanifold kernel map of `kernel` on these coordinates, built on the first request and
    /// shared by every later one.
    pub fn kernel_map(&self, kernel: usize) -> Result<Arc<KernelMap>> {
        let mut maps = self.maps.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(map) = maps.get(&kernel) {
            return Ok(Arc::clone(map));
        }
        let map = Arc::new(KernelMap::build(self, kernel)?);
        self.map_builds.fetch_add(1, Ordering::Relaxed);
        maps.insert(kernel, Arc::clone(&map));
        Ok(map)
    }

    /// How many kernel maps have been built on this coordinate set (cache hits build none).
    pub fn kernel_map_builds(&self) -> usize {
        self.map_builds.load(Ordering::Relaxed)
    }

    /// Row offsets `[0, end of item 0, .., N]` (the segment offsets of per-item attention).
    pub fn item_offsets(&self) -> Vec<usize> {
        std::iter::once(0).chain(self.layout.iter().map(|r| r.end)).collect()
    }
}

/// Sparse voxel features: row `i` of `feats` `[N, C]` sits at `coords.coords()[i]`.
#[derive(Clone, Debug)]
pub struct SparseTensor {
    coords: Arc<SparseCoords>,
    feats: Tensor,
}

impl SparseTensor {
    /// Validates `coords` (see [`SparseCoords::new`]) and pairs them with `feats: [N, C]`.
    pub fn new(coords: Vec<Coord>, feats: Tensor, batch_size: usize) -> Result<SparseTensor> {
        SparseTensor::from_shared(Arc::new(SparseCoords::new(coords, batch_size)?), feats)
    }

    /// Features on an existing coordinate set (shares its caches).
    pub fn from_shared(coords: Arc<SparseCoords>, feats: Tensor) -> Result<SparseTensor> {
        if feats.rank() != 2 || feats.shape()[0] != coords.len() {
            return shape_err(
                "SparseTensor",
                format!("features {:?} for {} coordinates", feats.shape(), coords.len()),
            );
        }
        Ok(SparseTensor { coords, feats })
    }

    /// The same coordinates with new features `[N, C']`.
    pub fn with_feats(&self, feats: Tensor) -> Result<SparseTensor> {
        SparseTensor::from_shared(Arc::clone(&self.coords), feats)
    }

    pub fn coord_set(&self) -> &Arc<SparseCoords> {
        &self.coords
    }

    pub fn coords(&self) -> &[Coord] {
        self.coords.coords()
    }

    pub fn layout(&self) -> &[Range<usize>] {
        self.coords.layout()
    }

    pub fn feats(&self) -> &Tensor {
        &self.feats
    }

    pub fn len(&self) -> usize {
        self.coords.len()
    }

    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    pub fn channels(&self) -> usize {
        self.feats.shape()[1]
    }

    pub fn batch_size(&self) -> usize {
        self.coords.batch_size()
    }

    /// Applies a per-row function of the features (linear layers, activations) on the same coordinates.
    pub fn map_feats(
        &self,
        f: impl FnOnce(&Tensor) -> crate::tensor::Result<Tensor>,
    ) -> Result<SparseTensor> {
        self.with_feats(f(&self.feats)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_covers_items_including_empty_ones() {
        let coords = vec![[0, 1, 2, 3], [0, 1, 2, 4], [2, 0, 0, 0]];
        let t = SparseTensor::new(coords, Tensor::zeros(&[3, 5]), 4).unwrap();
        assert_eq!(t.layout(), &[0..2, 2..2, 2..3, 3..3]);
        assert_eq!(t.coord_set().item_offsets(), vec![0, 2, 2, 3, 3]);
        assert_eq!(t.coord_set().hash().get([2, 0, 0, 0]), Some(2));
        assert_eq!(t.coord_set().hash().get([1, 0, 0, 0]), None);
        assert_eq!(t.channels(), 5);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let feats = Tensor::zeros(&[2, 1]);
        assert!(matches!(
            SparseTensor::new(vec![[1, 0, 0, 0], [0, 0, 0, 0]], feats.clone(), 2),
            Err(SparseError::BatchOrder { row: 1, .. })
        ));
        assert!(matches!(
            SparseTensor::new(vec![[0, 0, 0, 0], [2, 0, 0, 0]], feats.clone(), 2),
            Err(SparseError::BatchOrder { row: 1, .. })
        ));
        assert!(matches!(
            SparseTensor::new(vec![[0, 0, 0, 0], [0, 0, 0, 0]], feats.clone(), 1),
            Err(SparseError::DuplicateCoord { .. })
        ));
        assert!(matches!(SparseTensor::new(vec![[0, 0, 0, 0]], feats, 1), Err(SparseError::Shape { .. })));
    }
}
