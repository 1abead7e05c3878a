//! Voxel hash: open addressing (linear probing) from a voxel coordinate to a row index.
//!
//! A coordinate `(b, x, y, z)` with every component in `0..=65535` packs exactly into a `u64`
//! (`b << 48 | x << 32 | y << 16 | z`, [`pack_coord`]); the table stores and compares that packed key, so
//! two distinct voxels never collide. The mixed hash of the key only picks the first probe slot.
//! Capacity is a power of two at least twice the number of entries, so probes stay short.

use super::{Coord, SparseError};

/// Largest coordinate component (batch index or spatial) a packed key holds.
pub const MAX_COMPONENT: i32 = u16::MAX as i32;

/// Marks an empty slot in `rows`; no table holds `u32::MAX` rows.
const EMPTY: u32 = u32::MAX;

/// The exact packed key of `coord`, or `None` when a component lies outside `0..=65535`.
#[inline]
pub fn pack_coord(coord: Coord) -> Option<u64> {
    let mut key = 0u64;
    for c in coord {
        if !(0..=MAX_COMPONENT).contains(&c) {
            return None;
        }
        key = key << 16 | c as u64;
    }
    Some(key)
}

/// Inverse of [`pack_coord`].
#[inline]
pub fn unpack_coord(key: u64) -> Coord {
    [(key >> 48) as i32, (key >> 32 & 0xffff) as i32, (key >> 16 & 0xffff) as i32, (key & 0xffff) as i32]
}

/// Spreads neighbouring keys over the table.
#[inline]
fn mix(key: u64) -> u64 {
    crate::rng::mix64(key.wrapping_add(crate::rng::GOLDEN_GAMMA))
}

/// Map from voxel coordinate to row, keyed by the exact packed coordinate.
#[derive(Clone, Debug)]
pub struct VoxelHash {
    keys: Vec<u64>,
    rows: Vec<u32>,
    mask: usize,
    len: usize,
}

impl VoxelHash {
    /// An empty table that holds `capacity` entries without growing.
    pub fn with_capacity(capacity: usize) -> Self {
        let slots = (capacity.max(4) * 2).next_power_of_two();
        VoxelHash { keys: vec![0; slots], rows: vec![EMPTY; slots], mask: slots - 1, len: 0 }
    }

    /// The table of `coords[i] -> i`; duplicate or out-of-range coordinates are errors.
    pub fn from_coords(coords: &[Coord]) -> Result<Self, SparseError> {
        if coords.len() >= EMPTY as usize {
            return Err(SparseError::TooManyVoxels(coords.len()));
        }
        let mut table = VoxelHash::with_capacity(coords.len());
        for (row, &c) in coords.iter().enumerate() {
            if let Some(first) = table.insert(c, row as u32)? {
                return Err(SparseError::DuplicateCoord { coord: c, first: first as usize, second: row });
            }
        }
        Ok(table)
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Slot holding `key`, or the empty slot where it would go.
    #[inline]
    fn probe(&self, key: u64) -> usize {
        let mut slot = mix(key) as usize & self.mask;
        while self.rows[slot] != EMPTY && self.keys[slot] != key {
            slot = (slot + 1) & self.mask;
        }
        slot
    }

    /// Inserts `coord -> row`; returns the row it already had (left unchanged) if present.
    pub fn insert(&mut self, coord: Coord, row: u32) -> Result<Option<u32>, SparseError> {
        let key = pack_coord(coord).ok_or(SparseError::CoordOutOfRange(coord))?;
        if row == EMPTY {
            return Err(SparseError::TooManyVoxels(row as usize));
        }
        if (self.len + 1) * 2 > self.keys.len() {
            self.grow();
        }
        let slot = self.probe(key);
        if self.rows[slot] != EMPTY {
            return Ok(Some(self.rows[slot]));
        }
        self.keys[slot] = key;
        self.rows[slot] = row;
        self.len += 1;
        Ok(None)
    }

    fn grow(&mut self) {
        let old = std::mem::replace(self, VoxelHash::with_capacity(self.keys.len()));
        for (&key, &row) in old.keys.iter().zip(&old.rows) {
            if row != EMPTY {
                let slot = self.probe(key);
                self.keys[slot] = key;
                self.rows[slot] = row;
                self.len += 1;
            }
        }
    }

    /// Row of `coord`; `None` when absent or outside the packable range (e.g. a negative neighbour).
    #[inline]
    pub fn get(&self, coord: Coord) -> Option<u32> {
        let key = pack_coord(coord)?;
        let row = self.rows[self.probe(key)];
        (row != EMPTY).then_some(row)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pack_is_exact_and_invertible() {
        for c in [[0, 0, 0, 0], [1, 2, 3, 4], [65535, 65535, 65535, 65534], [7, 0, 65535, 1]] {
            assert_eq!(unpack_coord(pack_coord(c).unwrap()), c);
        }
        assert_eq!(pack_coord([0, -1, 0, 0]), None);
        assert_eq!(pack_coord([0, 0, 65536, 0]), None);
    }

    #[test]
    fn lookups_match_a_std_map_through_growth() {
        let mut rng = crate::rng::Rng::new(5);
        let mut table = VoxelHash::with_capacity(1);
        let mut want = std::collections::HashMap::new();
        for row in 0..5000u32 {
            let c = [rng.below(3) as i32, rng.below(40) as i32, rng.below(40) as i32, rng.below(40) as i32];
            let previous = table.insert(c, row).unwrap();
            assert_eq!(previous, want.get(&c).copied());
            want.entry(c).or_insert(row);
        }
        assert_eq!(table.len(), want.len());
        for b in 0..3 {
            for x in -1..41 {
                for y in [0, 5, 39] {
                    for z in 0..40 {
                        let c = [b, x, y, z];
                        assert_eq!(table.get(c), want.get(&c).copied(), "{c:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn keys_with_equal_low_bits_do_not_collide() {
        // Coordinates differing only in the batch index share the low 48 bits of the key.
        let coords: Vec<Coord> = (0..64).map(|b| [b, 3, 3, 3]).collect();
        let table = VoxelHash::from_coords(&coords).unwrap();
        for (row, &c) in coords.iter().enumerate() {
            assert_eq!(table.get(c), Some(row as u32));
        }
        assert_eq!(table.get([64, 3, 3, 3]), None);
    }

    #[test]
    fn duplicates_and_out_of_range_are_errors() {
        assert!(matches!(
            VoxelHash::from_coords(&[[0, 1, 1, 1], [0, 2, 1, 1], [0, 1, 1, 1]]),
            Err(SparseError::DuplicateCoord { first: 0, second: 2, .. })
        ));
        assert!(matches!(VoxelHash::from_coords(&[[0, 70000, 0, 0]]), Err(SparseError::CoordOutOfRange(_))));
    }
}
