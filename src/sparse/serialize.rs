//! Serialisation orders of voxels: z-order (Morton) codes, bits interleaved with x the most significant
//! bit of each triple (TRELLIS.2 `z_order.cu`), and the row order of a coordinate set along the curve.

use super::Coord;

/// Spreads the low 21 bits of `v` so bit `i` lands at bit `3i`.
fn spread(v: u32) -> u64 {
    let mut x = v as u64 & 0x1f_ffff;
    x = (x | x << 32) & 0x1f_0000_0000_ffff;
    x = (x | x << 16) & 0x1f_0000_ff00_00ff;
    x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
    x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
    x = (x | x << 2) & 0x1249_2492_4924_9249;
    x
}

/// Morton code of `(x, y, z)` (21 bits each): bit `3i + 2` is bit `i` of x, `3i + 1` of y, `3i` of z.
pub fn morton_code(x: u32, y: u32, z: u32) -> u64 {
    spread(x) << 2 | spread(y) << 1 | spread(z)
}

/// Rows of `coords` ordered by `(batch, Morton code)` (stable for equal keys).
pub fn z_order(coords: &[Coord]) -> Vec<usize> {
    let key = |c: &Coord| (c[0], morton_code(c[1] as u32, c[2] as u32, c[3] as u32));
    let mut order: Vec<usize> = (0..coords.len()).collect();
    order.sort_by_key(|&r| key(&coords[r]));
    order
}
