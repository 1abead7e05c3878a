//! Band rasteriser: every ISA against the one-pixel-at-a-time reference, bit for bit, on overlapping,
//! tied, clipped, sliver, wide and non-finite triangles; vertex projection likewise, on points in
//! front of, on and behind the camera plane, for every tail length.

use crate::support::values;
use rigel_kernels::isa;
use rigel_kernels::raster::*;

/// The screen triangle of `corners` (pixel coordinates) as setup makes it, in a `width` x 1000 image;
/// `None` when it covers no pixel centre.
fn screen_triangle(
    corners: [[f32; 2]; 3],
    inv_depth: [f32; 3],
    id: u32,
    width: usize,
) -> Option<ScreenTriangle> {
    let vertices = [0, 1, 2].map(|k| [corners[k][0], corners[k][1], inv_depth[k], 1.0 / inv_depth[k]]);
    rigel_kernels::raster::screen_triangle(vertices, id, (width as u16, 1000))
}

/// A mix of small and large overlapping triangles over image rows `[0, 40)` of a `width`-pixel image.
fn scene(seed: u64, count: usize, width: usize) -> (Vec<ScreenTriangle>, Vec<ClippedCorners>) {
    let v = values(seed, count * 16);
    let mut triangles = Vec::new();
    let mut clipped = Vec::new();
    for (i, r) in v.chunks(16).enumerate() {
        let size = [1.5, 3.0, 8.0, 40.0][i % 4];
        let centre = [(r[0] * 0.5 + 0.5) * width as f32, (r[1] * 0.5 + 0.5) * 40.0];
        let corners = [0, 1, 2].map(|k| [centre[0] + size * r[2 + 2 * k], centre[1] + size * r[3 + 2 * k]]);
        let inv_depth = [0, 1, 2].map(|k| 0.2 + 0.1 * r[8 + k]);
        let Some(t) = screen_triangle(corners, inv_depth, i as u32, width) else { continue };
        let clip = if i % 7 == 3 {
            let weights = [0, 1, 2].map(|k| {
                let w = [0, 1, 2].map(|j| 0.5 + 0.5 * r[11 + (k + j) % 5]);
                let total = w[0] + w[1] + w[2];
                w.map(|x| x / total)
            });
            clipped.push(weights);
            clipped.len() as u32 - 1
        } else {
            NOT_CLIPPED
        };
        let t = ScreenTriangle { clipped: clip, ..t };
        triangles.push(t);
        if i % 5 == 0 {
            // An exact duplicate: the tie keeps the lower index.
            triangles.push(ScreenTriangle { triangle: i as u32 + 100_000, ..t });
        }
    }
    // Non-finite edges (a degenerate triangle's setup) must write nothing the reference does not.
    let mut broken = screen_triangle([[3.0, 3.0], [9.0, 9.0], [3.0, 12.0]], [0.5; 3], 9_999, width)
        .expect("a triangle covering pixel centres");
    broken.edges[1] = [f32::NAN, 1.0, f32::INFINITY];
    triangles.push(broken);
    (triangles, clipped)
}

fn snapshot(buffer: &BandBuffer) -> (Vec<u32>, Vec<u32>, Vec<Vec<u32>>) {
    let bits = |plane: &[f32]| plane.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    (bits(&buffer.inv_depth), buffer.triangle.clone(), buffer.weights.iter().map(|p| bits(p)).collect())
}

#[test]
fn every_isa_matches_reference_bit_for_bit() {
    for width in [37, 64, 130] {
        let (triangles, clipped) = scene(width as u64, 300, width);
        let band_rows = 16;
        for (y0, rows) in [(0, 16), (16, 16), (32, 8)] {
            let indices: Vec<u32> = (0..triangles.len() as u32)
                .filter(|&i| {
                    let t = &triangles[i as usize];
                    (t.y_last as usize) >= y0 && (t.y_first as usize) < y0 + rows
                })
                .collect();
            let bin = Bin { triangles: &triangles, indices: &indices, clipped_corners: &clipped };
            let mut reference = BandBuffer::default();
            reference.clear(width, band_rows, rows);
            rasterize_reference(&mut reference, y0, rows, bin);
            let drawn = reference.triangle[..rows * width].iter().filter(|&&t| t != NO_TRIANGLE).count();
            assert!(drawn > rows * width / 4, "the scene covers too little to test: {drawn}");
            let originals_of_duplicates =
                reference.triangle.iter().filter(|&&t| t % 5 == 0 && t < 300).count();
            assert!(originals_of_duplicates > 0, "no duplicated triangle is visible");
            assert!(
                !reference.triangle.iter().any(|&t| (100_000..200_000).contains(&t)),
                "a tie went to the later triangle"
            );
            assert!(reference.triangle.iter().all(|&t| t != 9_999));
            for isa in isa::supported() {
                let mut fast = BandBuffer::default();
                // Stale contents from another band must not leak through.
                fast.clear(width, band_rows, band_rows);
                rasterize_with(isa, &mut fast, 16, band_rows, bin);
                fast.clear(width, band_rows, rows);
                rasterize_with(isa, &mut fast, y0, rows, bin);
                let (inv_depth, triangle, weights) = snapshot(&fast);
                let (want_inv_depth, want_triangle, want_weights) = snapshot(&reference);
                let used = rows * width;
                assert_eq!(
                    inv_depth[..used],
                    want_inv_depth[..used],
                    "{isa:?} inverse depth, width {width}, band at {y0}"
                );
                assert_eq!(
                    triangle[..used],
                    want_triangle[..used],
                    "{isa:?} triangle, width {width}, band at {y0}"
                );
                for k in 0..used {
                    if want_triangle[k] != NO_TRIANGLE {
                        for (plane, want) in weights.iter().zip(&want_weights) {
                            assert_eq!(
                                plane[k], want[k],
                                "{isa:?} weight at {k}, width {width}, band at {y0}"
                            );
                        }
                    }
                }
            }
        }
    }
}

/// A setup event as bits (edges may be non-finite for slivers), for exact comparison.
#[derive(Debug, PartialEq)]
enum SetupBits {
    /// Source triangle k crossing the near plane, met after this many screen triangles.
    Crossing(usize, usize),
    /// Edge bits, triangle, pixel bounds.
    Visible(Vec<u32>, u32, [u16; 4]),
}

fn visible_bits(t: &ScreenTriangle) -> SetupBits {
    let floats = t.edges.iter().flatten().map(|v| v.to_bits()).collect();
    assert_eq!(t.clipped, NOT_CLIPPED);
    SetupBits::Visible(floats, t.triangle, [t.x_first, t.x_last, t.y_first, t.y_last])
}

/// Runs `setup` and lists its screen triangles with the crossing calls in between, in order.
fn setup_events(
    setup: impl FnOnce(&mut Vec<ScreenTriangle>, &mut dyn FnMut(usize, &mut Vec<ScreenTriangle>)),
) -> Vec<SetupBits> {
    let (mut triangles, mut crossings) = (Vec::new(), Vec::new());
    setup(&mut triangles, &mut |k, triangles| crossings.push((k, triangles.len())));
    let mut events: Vec<SetupBits> = triangles.iter().map(visible_bits).collect();
    for &(k, before) in crossings.iter().rev() {
        events.insert(before, SetupBits::Crossing(k, before));
    }
    events
}

#[test]
fn setup_every_isa_matches_reference_bit_for_bit() {
    let (width, height, near) = (200u16, 120u16, 0.1f32);
    let r = values(7, 4 * 500);
    let vertices: Vec<ProjectedVertex> = r
        .chunks(4)
        .enumerate()
        .map(|(i, r)| {
            // Mostly on screen, some far off it, some behind the near plane, a few non-finite.
            let spread = if i % 9 == 0 { 2000.0 } else { 150.0 };
            let depth = if i % 11 == 0 { 0.05 } else { 1.0 + r[2].abs() };
            let x = if i % 97 == 5 { f32::NAN } else { 100.0 + spread * r[0] };
            let y = if i % 89 == 7 { f32::INFINITY } else { 60.0 + spread * r[1] * 0.6 };
            [x, y, 1.0 / depth, if i % 101 == 3 { f32::NAN } else { depth }]
        })
        .collect();
    let picks = values(8, 3 * 700);
    let mut triangles: Vec<[u32; 3]> = picks
        .chunks(3)
        .map(|p| {
            let first = ((p[0] * 0.5 + 0.5) * 499.0) as u32;
            // Neighbouring vertices make small triangles; a few share a vertex twice (zero area).
            [
                first,
                (first + 1 + (p[1].abs() * 3.0) as u32) % 500,
                (first + 2 + (p[2].abs() * 3.0) as u32) % 500,
            ]
        })
        .collect();
    triangles.push([4, 4, 9]);
    let viewport = Viewport { width, height, near };
    let batch = SetupBatch { vertices: &vertices, triangles: &triangles, first_id: 1000 };
    for len in [triangles.len(), 17, 5] {
        let batch = SetupBatch { triangles: &triangles[..len], ..batch };
        let want = setup_events(|out, crossing| setup_triangles_reference(batch, viewport, out, crossing));
        if len == triangles.len() {
            let visible = want.iter().filter(|s| matches!(s, SetupBits::Visible(..))).count();
            let crossing = want.len() - visible;
            assert!(visible > 300, "too few visible triangles");
            assert!(crossing > 20, "too few crossing triangles");
            assert!(len - visible - crossing > 20, "too few hidden triangles");
        }
        for isa in isa::supported() {
            let got = setup_events(|out, crossing| setup_triangles_with(isa, batch, viewport, out, crossing));
            assert_eq!(got, want, "{isa:?}, {len} triangles");
        }
    }
}

#[test]
fn projection_every_isa_matches_reference_bit_for_bit() {
    // Camera z is world z - 2, so world z = 2 lies on the camera plane and z = 3.5 behind the camera.
    let projection = Projection {
        rows: [[0.8, 0.0, -0.6, 0.1], [-0.36, 0.8, -0.48, -0.2], [0.0, 0.0, 1.0, -2.0]],
        focal: 700.0,
        centre: [256.0, 200.0],
    };
    for len in (0..40).chain([4096 + 5]) {
        let v = values(len as u64, len * 3);
        let mut positions: Vec<[f32; 3]> =
            v.chunks(3).map(|p| [2.0 * p[0], 2.0 * p[1], 2.0 * p[2]]).collect();
        if len > 7 {
            (positions[3][2], positions[7][2]) = (2.0, 3.5);
        }
        let mut want = vec![[0.0; 4]; len];
        project_reference(&projection, &positions, &mut want);
        if len > 7 {
            assert_eq!((want[3][2], want[7][3]), (f32::NEG_INFINITY, -1.5), "on and behind the camera");
        }
        let bits = |v: &[ProjectedVertex]| v.iter().map(|p| p.map(f32::to_bits)).collect::<Vec<_>>();
        for isa in isa::supported() {
            let mut got = vec![[f32::NAN; 4]; len];
            project_with(isa, &projection, &positions, &mut got);
            assert_eq!(bits(&got), bits(&want), "{isa:?}, {len} vertices");
        }
    }
}
