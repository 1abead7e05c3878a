//! FlexiCubes lookup tables (Dual Marching Cubes case topology), derived by code from the cube's corner
//! and edge order rather than transcribed.
//!
//! Corner `k` sits at `(k & 1, (k >> 1) & 1, (k >> 2) & 1)`; the 12 local edges are [`CUBE_EDGES`] in the
//! FlexiCubes order (x and z edges low->high, y edges high->low). A case id is `sum_k inside_k 2^k`.
//!
//! Derivation: the surface edges of a case (one endpoint inside) are the zero crossings; on each face
//! the crossings are joined by contour segments, and on an ambiguous face (inside corners on a diagonal)
//! the segments separate the two inside corners. Each connected component of crossings is one dual
//! vertex ([`CaseTables::groups`]). A case is flagged for the ambiguity fix ([`CaseTables::check`]) when it
//! has one dual vertex while its complement has two; the fix looks across its (single) ambiguous face and,
//! when the neighbour is flagged too, uses the complement's topology. The tests compare the result with
//! the published `num_vd_table` and `check_table` of `MaxtirError/FlexiCubes tables.py` entry by entry.

use std::sync::OnceLock;

/// Corner pairs of the 12 local edges, in FlexiCubes `cube_edges` order.
pub const CUBE_EDGES: [[usize; 2]; 12] =
    [[0, 1], [1, 5], [4, 5], [0, 4], [2, 3], [3, 7], [6, 7], [2, 6], [2, 0], [3, 1], [7, 5], [6, 4]];

/// Offset of corner `k` from the cube's minimum corner.
pub const fn corner_offset(k: usize) -> [i32; 3] {
    [(k & 1) as i32, ((k >> 1) & 1) as i32, ((k >> 2) & 1) as i32]
}

/// The six faces as (outward neighbour direction, corners in cyclic order).
fn faces() -> [([i32; 3], [usize; 4]); 6] {
    let mut out = [([0; 3], [0; 4]); 6];
    for axis in 0..3 {
        for side in 0..2 {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let corner = |cu: i32, cv: i32| {
                (0..8)
                    .find(|&k| {
                        let o = corner_offset(k);
                        o[axis] == side && o[u] == cu && o[v] == cv
                    })
                    .expect("every face position is a corner")
            };
            let mut dir = [0; 3];
            dir[axis] = 2 * side - 1;
            out[axis * 2 + side as usize] = (dir, [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)]);
        }
    }
    out
}

fn edge_between(a: usize, b: usize) -> usize {
    CUBE_EDGES.iter().position(|&[x, y]| (x, y) == (a, b) || (x, y) == (b, a)).expect("face sides are edges")
}

/// `[is_ambiguous, dx, dy, dz, replacement]` semantics of `check_table`, flagged cases only.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AmbiguityCheck {
    /// Direction of the neighbour cube across the ambiguous face.
    pub direction: [i32; 3],
    /// The case whose topology replaces this one when the neighbour is flagged too.
    pub replacement: u8,
}

/// The per-case tables.
pub struct CaseTables {
    /// Dual vertices of each case as bit masks over the 12 local edges (`dmc_table`); unused slots 0.
    pub groups: [[u16; 4]; 256],
    /// Number of dual vertices per case (`num_vd_table`).
    pub num_vd: [u8; 256],
    /// Ambiguity-fix entries (`check_table`).
    pub check: [Option<AmbiguityCheck>; 256],
}

/// Whether corner `k` is inside in case `case`.
pub fn inside(case: usize, k: usize) -> bool {
    (case >> k) & 1 == 1
}

/// Bit mask of the surface edges (one endpoint inside) of a case.
pub fn surface_edge_mask(case: usize) -> u16 {
    CUBE_EDGES
        .iter()
        .enumerate()
        .filter(|(_, &[a, b])| inside(case, a) != inside(case, b))
        .fold(0, |m, (e, _)| m | 1 << e)
}

/// Connected components of the crossings of `case`, as edge masks in order of their lowest edge.
fn dual_vertex_groups(case: usize) -> Vec<u16> {
    let mut parent: [usize; 12] = std::array::from_fn(|e| e);
    fn root(parent: &mut [usize; 12], mut e: usize) -> usize {
        while parent[e] != e {
            e = parent[e];
        }
        e
    }
    let mut join = |a: usize, b: usize| {
        let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
        parent[ra.max(rb)] = ra.min(rb);
    };
    let surface = surface_edge_mask(case);
    for (_, quad) in faces() {
        let sides: [usize; 4] = std::array::from_fn(|i| edge_between(quad[i], quad[(i + 1) % 4]));
        let crossing: Vec<usize> = sides.iter().copied().filter(|&e| surface >> e & 1 == 1).collect();
        match crossing.len() {
            2 => join(crossing[0], crossing[1]),
            // Ambiguous face: one segment around each inside corner (between its two incident sides).
            4 => (0..4).filter(|&i| inside(case, quad[i])).for_each(|i| join(sides[(i + 3) % 4], sides[i])),
            _ => {}
        }
    }
    let mut groups: Vec<u16> = Vec::new();
    let mut group_of_root = [usize::MAX; 12];
    for e in (0..12).filter(|&e| surface >> e & 1 == 1) {
        let r = root(&mut parent, e);
        if group_of_root[r] == usize::MAX {
            group_of_root[r] = groups.len();
            groups.push(0);
        }
        groups[group_of_root[r]] |= 1 << e;
    }
    groups
}

/// Directions of the ambiguous faces of a case.
fn ambiguous_faces(case: usize) -> Vec<[i32; 3]> {
    faces()
        .into_iter()
        .filter(|(_, q)| {
            let s = q.map(|k| inside(case, k));
            s[0] == s[2] && s[1] == s[3] && s[0] != s[1]
        })
        .map(|(dir, _)| dir)
        .collect()
}

fn build() -> CaseTables {
    let mut tables = CaseTables { groups: [[0; 4]; 256], num_vd: [0; 256], check: [None; 256] };
    for case in 0..256 {
        let groups = dual_vertex_groups(case);
        tables.num_vd[case] = groups.len() as u8;
        tables.groups[case][..groups.len()].copy_from_slice(&groups);
    }
    for case in 0..256 {
        let faces = ambiguous_faces(case);
        if tables.num_vd[case] == 1 && tables.num_vd[255 - case] == 2 && faces.len() == 1 {
            tables.check[case] =
                Some(AmbiguityCheck { direction: faces[0], replacement: (255 - case) as u8 });
        }
    }
    tables
}

/// The tables, built once.
pub fn case_tables() -> &'static CaseTables {
    static TABLES: OnceLock<CaseTables> = OnceLock::new();
    TABLES.get_or_init(build)
}

#[cfg(test)]
mod tests {
    use super::*;

    // Published constants of `MaxtirError/FlexiCubes tables.py` (NVIDIA, Apache-2.0): `num_vd_table`
    // verbatim, the flagged rows of `check_table` as (case, [dx, dy, dz], replacement), and an FNV-1a
    // fingerprint of `dmc_table` (per case, its groups as sorted edge masks, each as two LE bytes).
    const PUBLISHED_NUM_VD: [u8; 256] = [
        0, 1, 1, 1, 1, 1, 2, 1, 1, 2, 1, 1, 1, 1, 1, 1, 1, 1, 2, 1, 2, 1, 3, 1, 2, 2, 2, 1, 2, 1, 2, 1, 1, 2,
        1, 1, 2, 2, 2, 1, 2, 3, 1, 1, 2, 2, 1, 1, 1, 1, 1, 1, 2, 1, 2, 1, 2, 2, 1, 1, 2, 1, 1, 1, 1, 2, 2, 2,
        1, 1, 2, 1, 2, 3, 2, 2, 1, 1, 1, 1, 1, 1, 2, 1, 1, 1, 2, 1, 2, 2, 2, 1, 1, 1, 1, 1, 2, 3, 2, 2, 2, 2,
        2, 1, 3, 4, 2, 2, 2, 2, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 1, 1, 1, 1, 2, 1, 1, 2, 2, 2, 2, 2, 3, 2,
        1, 2, 1, 1, 1, 1, 1, 1, 2, 2, 3, 2, 3, 2, 4, 2, 2, 2, 2, 1, 2, 1, 2, 1, 1, 2, 1, 1, 2, 2, 2, 1, 1, 2,
        1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2, 1, 2, 1, 1, 1, 1, 1, 1, 2, 1, 1, 1, 2, 2, 2, 1, 1, 2, 1, 1, 2, 1, 1,
        1, 1, 1, 1, 1, 1, 2, 1, 1, 1, 2, 1, 1, 1, 1, 2, 1, 1, 1, 1, 1, 2, 1, 1, 1, 1, 1, 2, 1, 2, 1, 1, 1, 1,
        1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0,
    ];
    const PUBLISHED_CHECK: [(usize, [i32; 3], u8); 36] = [
        (61, [1, 0, 0], 194),
        (62, [-1, 0, 0], 193),
        (91, [0, 1, 0], 164),
        (94, [0, -1, 0], 161),
        (103, [0, 0, 1], 152),
        (110, [0, 0, 1], 145),
        (111, [0, 0, 1], 144),
        (118, [0, 0, -1], 137),
        (122, [0, 1, 0], 133),
        (123, [0, 1, 0], 132),
        (124, [1, 0, 0], 131),
        (125, [1, 0, 0], 130),
        (155, [0, 0, 1], 100),
        (157, [0, 0, 1], 98),
        (159, [0, 0, 1], 96),
        (167, [0, 1, 0], 88),
        (173, [0, -1, 0], 82),
        (181, [0, 1, 0], 74),
        (183, [0, 1, 0], 72),
        (185, [0, 0, -1], 70),
        (188, [-1, 0, 0], 67),
        (190, [-1, 0, 0], 65),
        (199, [1, 0, 0], 56),
        (203, [-1, 0, 0], 52),
        (211, [1, 0, 0], 44),
        (215, [1, 0, 0], 40),
        (217, [0, 0, -1], 38),
        (218, [0, -1, 0], 37),
        (222, [0, -1, 0], 33),
        (227, [-1, 0, 0], 28),
        (229, [0, -1, 0], 26),
        (230, [0, 0, -1], 25),
        (235, [-1, 0, 0], 20),
        (237, [0, -1, 0], 18),
        (246, [0, 0, -1], 9),
        (249, [0, 0, -1], 6),
    ];
    const PUBLISHED_DMC_FNV1A: u64 = 0x0fe4_f358_c398_dbf1;

    #[test]
    fn derived_tables_equal_the_published_ones() {
        let t = case_tables();
        assert_eq!(t.num_vd, PUBLISHED_NUM_VD);
        let flagged: Vec<(usize, [i32; 3], u8)> =
            (0..256).filter_map(|c| t.check[c].map(|chk| (c, chk.direction, chk.replacement))).collect();
        assert_eq!(flagged, PUBLISHED_CHECK.to_vec());
        let bytes = (0..256).flat_map(|c| {
            let mut masks = t.groups[c][..t.num_vd[c] as usize].to_vec();
            masks.sort_unstable();
            masks.into_iter().flat_map(u16::to_le_bytes)
        });
        assert_eq!(crate::fs::fnv1a(bytes), PUBLISHED_DMC_FNV1A);
        // Spot rows of dmc_table, as listed there.
        let rows: [(usize, &[&[usize]]); 4] = [
            (1, &[&[0, 3, 8]]),
            (22, &[&[0, 1, 9], &[4, 7, 8], &[2, 3, 11]]),
            (60, &[&[5, 7, 8, 9], &[1, 3, 10, 11]]),
            (105, &[&[0, 3, 8], &[4, 5, 9], &[1, 2, 10], &[6, 7, 11]]),
        ];
        for (case, groups) in rows {
            let mut want: Vec<u16> = groups.iter().map(|g| g.iter().fold(0, |m, &e| m | 1 << e)).collect();
            let mut got = t.groups[case][..t.num_vd[case] as usize].to_vec();
            want.sort_unstable();
            got.sort_unstable();
            assert_eq!(got, want, "case {case}");
        }
    }

    #[test]
    fn every_surface_edge_is_in_exactly_one_dual_vertex_of_its_cube() {
        let t = case_tables();
        for case in 0..256 {
            let n = t.num_vd[case] as usize;
            let groups = &t.groups[case][..n];
            assert!(t.groups[case][n..].iter().all(|&g| g == 0));
            let union = groups.iter().fold(0u16, |u, &g| {
                assert_eq!(u & g, 0, "case {case}: an edge in two dual vertices");
                u | g
            });
            assert_eq!(union, surface_edge_mask(case), "case {case}");
            // Every dual vertex of a closed patch has at least 3 crossings; empty/full cases have none.
            assert!(groups.iter().all(|g| g.count_ones() >= 3 && g.count_ones() <= 7), "case {case}");
            assert_eq!(n == 0, case == 0 || case == 255);
        }
    }

    #[test]
    fn complementary_cases_share_edges_and_agree_without_ambiguous_faces() {
        let t = case_tables();
        for case in 0..256 {
            let complement = 255 - case;
            assert_eq!(surface_edge_mask(case), surface_edge_mask(complement));
            if ambiguous_faces(case).is_empty() {
                let mut a = t.groups[case];
                let mut b = t.groups[complement];
                a.sort_unstable();
                b.sort_unstable();
                // Interior (body-diagonal) ambiguity is also resolved face by face, so it is symmetric.
                assert_eq!(a, b, "case {case}");
            }
        }
    }

    #[test]
    fn rotating_a_case_rotates_its_topology() {
        // A quarter turn about z maps (x, y, z) -> (1 - y, x, z): cases map to cases, edges to edges.
        let rotate = |k: usize| {
            let [x, y, z] = corner_offset(k);
            ((1 - y) | x << 1 | z << 2) as usize
        };
        let rotate_edge = |e: usize| edge_between(rotate(CUBE_EDGES[e][0]), rotate(CUBE_EDGES[e][1]));
        let rotate_mask =
            |m: u16| (0..12).filter(|&e| m >> e & 1 == 1).fold(0u16, |r, e| r | 1 << rotate_edge(e));
        let t = case_tables();
        for case in 0..256 {
            let rotated = (0..8).filter(|&k| inside(case, k)).fold(0, |c, k| c | 1 << rotate(k));
            let mut a: Vec<u16> =
                t.groups[case][..t.num_vd[case] as usize].iter().map(|&m| rotate_mask(m)).collect();
            let mut b = t.groups[rotated][..t.num_vd[rotated] as usize].to_vec();
            a.sort_unstable();
            b.sort_unstable();
            assert_eq!(a, b, "case {case} -> {rotated}");
        }
    }

    #[test]
    fn edge_order_is_the_flexicubes_order() {
        for (e, &[a, b]) in CUBE_EDGES.iter().enumerate() {
            let (pa, pb) = (corner_offset(a), corner_offset(b));
            let axis = (0..3).find(|&i| pa[i] != pb[i]).unwrap();
            assert_eq!((0..3).filter(|&i| pa[i] != pb[i]).count(), 1);
            // x and z edges run low->high, y edges high->low (the orientation rule relies on it).
            assert_eq!(pb[axis] - pa[axis], if axis == 1 { -1 } else { 1 }, "edge {e}");
            assert_eq!(axis, [0, 2, 0, 2, 0, 2, 0, 2, 1, 1, 1, 1][e]);
        }
        // Flagged cases look across an ambiguous face, and their replacement has the same edges.
        let t = case_tables();
        for case in 0..256 {
            if let Some(chk) = t.check[case] {
                assert_eq!(ambiguous_faces(case), vec![chk.direction]);
                assert_eq!(surface_edge_mask(case), surface_edge_mask(chk.replacement as usize));
            }
        }
    }
}
