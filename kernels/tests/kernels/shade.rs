//! Band resolve and face normals: every ISA against the one-at-a-time reference, bit for bit; the
//! resolve with and without vertex normals and colours, lit from the eye or a fixed direction, for
//! several sets of wanted images, on runs of one triangle, background, degenerate triangles, zero and
//! non-finite normals and out-of-range or NaN colours, in bands whose rows end mid-vector.

use crate::support::values;
use rigel_kernels::isa;
use rigel_kernels::raster::{BandBuffer, NO_TRIANGLE};
use rigel_kernels::shade::*;

const TRIANGLES: usize = 40;

/// A mesh of separate triangles whose vertices are stored in a scrambled order; a few triangles
/// degenerate, with zero or NaN normals, or with out-of-range colours.
struct Mesh {
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    colors: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
}

fn mesh(seed: u64) -> Mesh {
    let vertices = TRIANGLES * 3;
    let v = values(seed, vertices * 9);
    let attribute = |first: usize, scale: f32, offset: f32| -> Vec<[f32; 3]> {
        (0..vertices).map(|i| [0, 1, 2].map(|a| v[first * vertices + i * 3 + a] * scale + offset)).collect()
    };
    let mut m = Mesh {
        positions: attribute(0, 2.0, 0.0),
        normals: attribute(1, 1.0, 0.0),
        colors: attribute(2, 0.8, 0.5),
        // 7 is coprime to the vertex count: a permutation.
        triangles: (0..TRIANGLES).map(|t| [0, 1, 2].map(|c| ((3 * t + c) * 7 % vertices) as u32)).collect(),
    };
    for (t, corners) in m.triangles.iter().enumerate() {
        let [a, b, c] = corners.map(|i| i as usize);
        match t % 9 {
            1 => m.positions[c] = m.positions[a],
            2 => [a, b, c].iter().for_each(|&i| m.normals[i] = [0.0; 3]),
            3 => m.normals[b][0] = f32::NAN,
            4 => m.colors[a] = [f32::NAN, 2.0, -1.0],
            5 => m.normals[c] = [f32::INFINITY, 0.0, 0.0],
            _ => {}
        }
    }
    m
}

/// A band of `width` x `rows` pixels: runs of triangles, background, and stale weights under it.
fn band(seed: u64, width: usize, rows: usize) -> BandBuffer {
    let mut buffer = BandBuffer::default();
    buffer.clear(width, rows, rows);
    let r = values(seed, width * rows * 5);
    let mut triangle = 0;
    for k in 0..width * rows {
        let p = &r[k * 5..k * 5 + 5];
        if p[0] > 0.6 {
            triangle = ((p[1] * 0.5 + 0.5) * TRIANGLES as f32) as u32 % TRIANGLES as u32;
        }
        let background = p[0] < -0.5;
        buffer.triangle[k] = if background { NO_TRIANGLE } else { triangle };
        buffer.inv_depth[k] = if background { 0.0 } else { 0.3 + 0.2 * p[2] };
        let w = [p[3].abs(), p[4].abs(), 1.0 - (p[3].abs() + p[4].abs()) * 0.5];
        for (plane, w) in buffer.weights.iter_mut().zip(w) {
            plane[k] = w * buffer.inv_depth[k];
        }
    }
    buffer
}

/// The six images of a band, floats as bits.
#[derive(Debug, PartialEq)]
struct Resolved {
    color: Vec<[u32; 3]>,
    normal: Vec<[u32; 3]>,
    depth: Vec<u32>,
    barycentric: Vec<[u32; 3]>,
    mask: Vec<bool>,
    triangle: Vec<u32>,
}

/// Which images a resolve fills: color, normal, depth, barycentric, mask, triangle.
type Wanted = [bool; 6];

/// Resolves `pixels` pixels with `run` into the images `wanted` asks for, starting from images filled
/// with what no pixel resolves to (NaN, a mask of true, triangle 7777) so that unwritten pixels show.
fn resolved(pixels: usize, wanted: Wanted, run: impl FnOnce(BandImages)) -> Resolved {
    let size = |i: usize| if wanted[i] { pixels } else { 0 };
    let (mut color, mut normal) = (vec![[f32::NAN; 3]; size(0)], vec![[f32::NAN; 3]; size(1)]);
    let (mut depth, mut barycentric) = (vec![f32::NAN; size(2)], vec![[f32::NAN; 3]; size(3)]);
    let (mut mask, mut triangle) = (vec![true; size(4)], vec![7777; size(5)]);
    run(BandImages {
        color: &mut color,
        normal: &mut normal,
        depth: &mut depth,
        barycentric: &mut barycentric,
        mask: &mut mask,
        triangle: &mut triangle,
    });
    let points = |v: Vec<[f32; 3]>| v.into_iter().map(|p| p.map(f32::to_bits)).collect();
    Resolved {
        color: points(color),
        normal: points(normal),
        depth: depth.into_iter().map(f32::to_bits).collect(),
        barycentric: points(barycentric),
        mask,
        triangle,
    }
}

/// The mesh's face normals, from the reference.
fn face_normals_of(m: &Mesh) -> Vec<[f32; 3]> {
    let mut normals = vec![[0.0; 3]; m.triangles.len()];
    face_normals_reference(&m.positions, &m.triangles, &mut normals);
    normals
}

/// Eye directions of a camera some way off the band, looking roughly down -z.
const EYE_DIRECTIONS: EyeDirections = EyeDirections {
    at_origin: [-0.4, 0.35, 1.0],
    per_column: [0.011, 0.0, 0.002],
    per_row: [0.0, -0.012, 0.001],
};

fn lighting(variant: u32) -> Lighting {
    Lighting {
        eye_directions: EYE_DIRECTIONS,
        light_direction: (variant & 1 != 0).then_some([0.3, -1.0, 0.2]),
        ambient: 0.3,
        shaded: variant & 2 == 0,
        base_color: [0.8, 0.6, 1.5],
        background: [0.1, 0.2, 0.3],
    }
}

#[test]
fn every_isa_matches_reference_bit_for_bit() {
    let m = mesh(3);
    let face_normals = face_normals_of(&m);
    for (width, rows, pixels, first_row) in
        [(64, 16, 64 * 16, 0), (37, 5, 37 * 5, 11), (37, 5, 37 * 3 + 7, 2), (21, 3, 21 * 3, 40)]
    {
        let buffer = band(width as u64, width, rows);
        for attributes in 0..4u32 {
            let shade_mesh = ShadeMesh::new(
                &m.triangles,
                &face_normals,
                (attributes & 1 != 0).then_some(&m.normals[..]),
                (attributes & 2 != 0).then_some(&m.colors[..]),
            );
            for variant in 0..4 {
                let lighting = lighting(variant);
                let (all, none) = ([true; 6], [false; 6]);
                let some =
                    [[false, false, true, true, false, true], [true, false, false, false, true, false]];
                for wanted in [all, some[0], some[1], none] {
                    let want = resolved(pixels, wanted, |images| {
                        resolve_reference(&buffer, first_row, pixels, &shade_mesh, &lighting, images)
                    });
                    if wanted[4] && wanted[5] {
                        let shown = want.triangle.iter().map(|&t| t != NO_TRIANGLE);
                        assert!(shown.eq(want.mask.iter().copied()), "mask and triangle disagree");
                    }
                    assert!(!want.triangle.contains(&7777), "a triangle pixel was not written");
                    let written = |image: &[u32]| image.iter().all(|&b| !f32::from_bits(b).is_nan());
                    assert!(want.color.iter().all(|c| c.iter().all(|&c| f32::from_bits(c) <= 1.0)));
                    assert!(want.color.iter().all(|c| written(c)) && written(&want.depth));
                    assert!(want.barycentric.iter().all(|b| written(b)));
                    for isa in isa::supported() {
                        let got = resolved(pixels, wanted, |images| {
                            resolve_with(isa, &buffer, first_row, pixels, &shade_mesh, &lighting, images)
                        });
                        assert_eq!(
                            got, want,
                            "{isa:?}, {width}x{rows} band, {pixels} pixels, attributes {attributes}, \
                             lighting {variant}, images {wanted:?}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn colours_are_clamped_and_never_nan() {
    let m = mesh(5);
    let buffer = band(9, 40, 4);
    let face_normals = face_normals_of(&m);
    let shade_mesh = ShadeMesh::new(&m.triangles, &face_normals, Some(&m.normals), Some(&m.colors));
    let lighting = Lighting { light_direction: None, ..lighting(0) };
    let images = resolved(160, [true; 6], |images| resolve(&buffer, 0, 160, &shade_mesh, &lighting, images));
    for (color, normal) in images.color.iter().zip(&images.normal) {
        assert!(color.iter().all(|&c| (0.0..=1.0).contains(&f32::from_bits(c))), "colour {color:?}");
        assert!(normal.iter().all(|&n| f32::from_bits(n).is_finite()), "normal {normal:?}");
    }
}

#[test]
#[should_panic(expected = "not in the mesh")]
fn a_pixel_of_a_foreign_triangle_is_refused() {
    let m = mesh(7);
    let mut buffer = band(4, 16, 2);
    buffer.triangle[5] = TRIANGLES as u32;
    let face_normals = face_normals_of(&m);
    let shade_mesh = ShadeMesh::new(&m.triangles, &face_normals, None, None);
    resolved(32, [false, false, true, false, false, false], |images| {
        resolve(&buffer, 0, 32, &shade_mesh, &lighting(0), images)
    });
}

#[test]
fn face_normals_match_reference_on_every_isa() {
    let m = mesh(11);
    let want = face_normals_of(&m);
    // Unit length where the triangle is not degenerate, 0 on the degenerate ones (every ninth from 1).
    for (t, n) in want.iter().enumerate() {
        let length = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        let expected = if t % 9 == 1 { 0.0 } else { 1.0 };
        assert!((length - expected).abs() < 1e-5, "triangle {t}: {n:?}");
    }
    let bits = |v: &[[f32; 3]]| v.iter().map(|n| n.map(f32::to_bits)).collect::<Vec<_>>();
    for isa in isa::supported() {
        // Every length, for tails of each vector width.
        for len in [0, 1, 7, 8, 9, 15, 16, 17, 33, TRIANGLES] {
            let mut got = vec![[f32::NAN; 3]; len];
            face_normals_with(isa, &m.positions, &m.triangles[..len], &mut got);
            assert_eq!(bits(&got), bits(&want[..len]), "{isa:?}, {len} triangles");
        }
    }
}

#[test]
#[should_panic(expected = "vertex index out of range")]
fn face_normals_refuse_a_foreign_vertex() {
    let m = mesh(2);
    let mut triangles = m.triangles.clone();
    triangles[3][1] = m.positions.len() as u32;
    face_normals(&m.positions, &triangles, &mut vec![[0.0; 3]; triangles.len()]);
}
