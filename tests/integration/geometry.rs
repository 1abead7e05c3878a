//! Geometry, rendering and posing: BVH queries against brute force, sampling, voxels and bones against
//! analytic shapes, the rasteriser against analytic images, LBS properties, and the preview CLI.

use glam::Vec3;
use proptest::prelude::*;
use rigel::asset::{Influence, Skin};
use rigel::geometry::bvh::{closest_point_on_triangle, ray_triangle, solid_angle};
use rigel::geometry::voxel::{triangle_overlaps_box, voxel_of_point};
use rigel::geometry::*;
use std::collections::BTreeSet;

/// A closed UV sphere with counter-clockwise faces seen from outside.
pub fn uv_sphere(centre: Vec3, radius: f32, stacks: u32, slices: u32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let mut positions = vec![centre + Vec3::Y * radius];
    for i in 1..stacks {
        let theta = std::f32::consts::PI * i as f32 / stacks as f32;
        for j in 0..slices {
            let phi = std::f32::consts::TAU * j as f32 / slices as f32;
            let dir = Vec3::new(theta.sin() * phi.cos(), theta.cos(), -theta.sin() * phi.sin());
            positions.push(centre + dir * radius);
        }
    }
    positions.push(centre - Vec3::Y * radius);
    let ring = |i: u32, j: u32| 1 + (i - 1) * slices + j % slices;
    let bottom = positions.len() as u32 - 1;
    let mut triangles = Vec::new();
    for j in 0..slices {
        triangles.push([0, ring(1, j), ring(1, j + 1)]);
        triangles.push([bottom, ring(stacks - 1, j + 1), ring(stacks - 1, j)]);
    }
    for i in 1..stacks - 1 {
        for j in 0..slices {
            let (a, b, c, d) = (ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1));
            triangles.push([a, c, d]);
            triangles.push([a, d, b]);
        }
    }
    (positions, triangles)
}

/// An axis-aligned box as 12 outward-facing triangles.
pub fn cuboid(lo: Vec3, hi: Vec3) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let positions: Vec<Vec3> = (0..8)
        .map(|i| Vec3::new([lo.x, hi.x][i & 1], [lo.y, hi.y][(i >> 1) & 1], [lo.z, hi.z][(i >> 2) & 1]))
        .collect();
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let triangles = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    (positions, triangles)
}

fn soup_strategy(max_triangles: usize) -> impl Strategy<Value = (Vec<Vec3>, Vec<[u32; 3]>)> {
    let point = (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0).prop_map(|(x, y, z)| Vec3::new(x, y, z));
    prop::collection::vec((point.clone(), point.clone(), point), 1..max_triangles).prop_map(|tris| {
        let positions: Vec<Vec3> = tris.iter().flat_map(|&(a, b, c)| [a, b, c]).collect();
        let triangles = (0..tris.len() as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
        (positions, triangles)
    })
}

fn vec3_strategy(extent: f32) -> impl Strategy<Value = Vec3> {
    (-extent..extent, -extent..extent, -extent..extent).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

fn corners_of(positions: &[Vec3], t: [u32; 3]) -> [Vec3; 3] {
    t.map(|i| positions[i as usize])
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn closest_point_matches_brute_force(
        (positions, triangles) in soup_strategy(150),
        queries in prop::collection::vec(vec3_strategy(1.5), 1..16),
    ) {
        let bvh = Bvh::build(&positions, &triangles).unwrap();
        for q in queries {
            let hit = bvh.closest_point(q);
            let brute = triangles
                .iter()
                .map(|&t| (closest_point_on_triangle(q, &corners_of(&positions, t)).0 - q).length())
                .fold(f32::INFINITY, f32::min);
            prop_assert!((hit.distance - brute).abs() <= 1e-6 * (1.0 + brute), "{} vs {}", hit.distance, brute);
            let c = corners_of(&positions, triangles[hit.triangle as usize]);
            let b = hit.barycentric;
            prop_assert!(b.min_element() >= 0.0 && (b.element_sum() - 1.0).abs() < 1e-5);
            prop_assert!((b.x * c[0] + b.y * c[1] + b.z * c[2] - hit.point).length() < 1e-5);
        }
    }

    #[test]
    fn ray_queries_match_brute_force(
        (positions, triangles) in soup_strategy(150),
        rays in prop::collection::vec((vec3_strategy(1.5), vec3_strategy(1.0)), 1..16),
    ) {
        let bvh = Bvh::build(&positions, &triangles).unwrap();
        for (origin, direction) in rays {
            let brute = triangles
                .iter()
                .filter_map(|&t| ray_triangle(origin, direction, &corners_of(&positions, t)).map(|h| h.0))
                .fold(f32::INFINITY, f32::min);
            let hit = bvh.ray_first_hit(origin, direction, f32::INFINITY);
            prop_assert_eq!(hit.map(|h| h.t), brute.is_finite().then_some(brute));
            prop_assert_eq!(bvh.ray_any_hit(origin, direction, f32::INFINITY), brute.is_finite());
            if brute.is_finite() {
                prop_assert!(!bvh.ray_any_hit(origin, direction, brute * 0.999 - 1e-6)
                    || triangles.iter().any(|&t| ray_triangle(origin, direction, &corners_of(&positions, t))
                        .is_some_and(|h| h.0 <= brute * 0.999)));
            }
        }
    }

    #[test]
    fn winding_number_matches_exact_sum(
        (positions, triangles) in soup_strategy(300),
        queries in prop::collection::vec(vec3_strategy(2.0), 1..16),
    ) {
        let bvh = Bvh::build(&positions, &triangles).unwrap();
        for q in queries {
            let exact: f64 = triangles.iter().map(|&t| solid_angle(q, &corners_of(&positions, t))).sum::<f64>()
                / (4.0 * std::f64::consts::PI);
            prop_assert!((bvh.winding_number(q) as f64 - exact).abs() < 0.02, "{} vs {exact}", bvh.winding_number(q));
        }
    }

    #[test]
    fn segment_voxels_match_per_voxel_clipping(head in vec3_strategy(0.6), tail in vec3_strategy(0.6)) {
        let r = 12u32;
        let got = rasterize_segment(head, tail, r).unwrap();
        // Independent check: Liang-Barsky clip of the clamped segment against every closed voxel box.
        let g = |p: Vec3| ((p.as_dvec3() + 0.5) * r as f64).clamp(glam::DVec3::ZERO, glam::DVec3::splat(r as f64));
        let (a, b) = (g(head), g(tail));
        let mut expected = Vec::new();
        for x in 0..r { for y in 0..r { for z in 0..r {
            let lo = glam::DVec3::new(x as f64, y as f64, z as f64);
            let (mut t0, mut t1) = (0.0f64, 1.0f64);
            for axis in 0..3 {
                let d = b[axis] - a[axis];
                if d.abs() < 1e-300 {
                    if a[axis] < lo[axis] || a[axis] > lo[axis] + 1.0 { t0 = 2.0; }
                } else {
                    let (u, v) = ((lo[axis] - a[axis]) / d, (lo[axis] + 1.0 - a[axis]) / d);
                    t0 = t0.max(u.min(v));
                    t1 = t1.min(u.max(v));
                }
            }
            if t0 <= t1 { expected.push([x, y, z]); }
        }}}
        prop_assert_eq!(got, expected);
    }

    #[test]
    fn sat_agrees_with_dense_sampling_when_clear(
        tri in (vec3_strategy(2.0), vec3_strategy(2.0), vec3_strategy(2.0)),
    ) {
        // A triangle whose sampled points enter the box must overlap it.
        let c = [tri.0, tri.1, tri.2];
        let n = 40;
        let inside = (0..=n).any(|i| (0..=n - i).any(|j| {
            let (u, v) = (i as f32 / n as f32, j as f32 / n as f32);
            let p = c[0] + u * (c[1] - c[0]) + v * (c[2] - c[0]);
            p.abs().max_element() < 0.999
        }));
        if inside { prop_assert!(triangle_overlaps_box(&c, Vec3::ZERO, 1.0)); }
    }
}

#[test]
fn closest_point_and_rays_on_a_sphere() {
    let (positions, triangles) = uv_sphere(Vec3::ZERO, 0.5, 48, 96);
    let bvh = Bvh::build(&positions, &triangles).unwrap();
    for q in [Vec3::new(2.0, 0.3, -0.1), Vec3::new(0.0, 0.1, 0.05), Vec3::new(-0.3, -0.9, 0.4)] {
        let hit = bvh.closest_point(q);
        assert!((hit.distance - (q.length() - 0.5).abs()).abs() < 2e-3, "{q} {}", hit.distance);
    }
    let hit = bvh.ray_first_hit(Vec3::new(0.0, 0.0, 3.0), -Vec3::Z, f32::INFINITY).unwrap();
    assert!((hit.t - 2.5).abs() < 2e-3 && hit.front_face);
    let inner = bvh.ray_first_hit(Vec3::ZERO, Vec3::X, f32::INFINITY).unwrap();
    assert!((inner.t - 0.5).abs() < 2e-3 && !inner.front_face);
    assert!(!bvh.ray_any_hit(Vec3::new(0.0, 0.0, 3.0), Vec3::Z, f32::INFINITY));
    assert!(!bvh.ray_any_hit(Vec3::new(0.0, 0.0, 3.0), -Vec3::Z, 2.4));
}

#[test]
fn inside_outside_closed_and_open_meshes() {
    let (positions, mut triangles) = uv_sphere(Vec3::ZERO, 0.5, 24, 48);
    let closed = Bvh::build(&positions, &triangles).unwrap();
    // Punch holes: drop every 7th triangle.
    triangles = triangles.into_iter().enumerate().filter(|(i, _)| i % 7 != 3).map(|(_, t)| t).collect();
    let open = Bvh::build(&positions, &triangles).unwrap();
    for (q, inside) in [
        (Vec3::ZERO, true),
        (Vec3::new(0.3, -0.2, 0.1), true),
        (Vec3::new(0.0, 0.0, 0.45), true),
        (Vec3::new(0.6, 0.0, 0.0), false),
        (Vec3::new(3.0, 2.0, -1.0), false),
    ] {
        assert_eq!(closed.is_inside(q), inside, "closed {q}");
        assert_eq!(open.is_inside(q), inside, "open {q}");
    }
    // The dipole far field is accurate to ~2%.
    assert!((closed.winding_number(Vec3::ZERO) - 1.0).abs() < 0.02);
    assert!((closed.winding_number(Vec3::new(0.0, 0.0, 0.49)) - 1.0).abs() < 0.02);
    assert!(closed.winding_number(Vec3::new(5.0, 0.0, 0.0)).abs() < 1e-3);
}

#[test]
fn bvh_rejects_bad_meshes() {
    assert_eq!(Bvh::build(&[Vec3::ZERO], &[]).unwrap_err(), GeometryError::EmptyMesh);
    let err = Bvh::build(&[Vec3::ZERO; 3], &[[0, 1, 3]]).unwrap_err();
    assert_eq!(err, GeometryError::IndexOutOfRange { triangle: 0, index: 3, vertices: 3 });
    let err = Bvh::build(&[Vec3::ZERO, Vec3::X, Vec3::NAN], &[[0, 1, 2]]).unwrap_err();
    assert_eq!(err, GeometryError::NonFinitePosition(2));
}

#[test]
fn sampling_is_seeded_on_surface_and_area_weighted() {
    // Two triangles with areas 1 and 3.
    let positions = vec![
        Vec3::ZERO,
        Vec3::new(2.0, 0.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
        Vec3::new(0.0, 0.0, 5.0),
        Vec3::new(3.0, 0.0, 5.0),
        Vec3::new(0.0, 2.0, 5.0),
    ];
    let triangles = vec![[0, 1, 2], [3, 4, 5]];
    let a = sample_surface(&positions, &triangles, 20_000, 7).unwrap();
    assert_eq!(a, sample_surface(&positions, &triangles, 20_000, 7).unwrap());
    assert_ne!(a.points, sample_surface(&positions, &triangles, 20_000, 8).unwrap().points);
    let first = a.triangles.iter().filter(|&&t| t == 0).count() as f32 / a.len() as f32;
    assert!((first - 0.25).abs() < 0.015, "{first}");
    for k in 0..a.len() {
        let (t, b) = (a.triangles[k] as usize, a.barycentrics[k]);
        assert!(b.min_element() >= 0.0 && (b.element_sum() - 1.0).abs() < 1e-5);
        assert_eq!(a.normals[k], Vec3::Z);
        assert!((a.points[k].z - if t == 0 { 0.0 } else { 5.0 }).abs() < 1e-5);
    }
    // Uniform within a triangle: the mean of the samples of triangle 0 is its centroid.
    let pts: Vec<Vec3> = (0..a.len()).filter(|&k| a.triangles[k] == 0).map(|k| a.points[k]).collect();
    let mean = pts.iter().sum::<Vec3>() / pts.len() as f32;
    assert!((mean - Vec3::new(2.0 / 3.0, 1.0 / 3.0, 0.0)).length() < 0.02, "{mean}");
    assert_eq!(a.interpolate_vec3(&positions), a.points);
    assert_eq!(sample_surface(&positions, &[[0, 0, 1]], 4, 1).unwrap_err(), GeometryError::ZeroArea);
}

#[test]
fn sampled_skin_weights_blend_and_stay_normalised() {
    let (positions, triangles) = uv_sphere(Vec3::ZERO, 0.5, 8, 16);
    // Weights vary with height between joints 0, 1 and 2.
    let skin = Skin {
        influences: positions
            .iter()
            .map(|p| {
                let h = p.y + 0.5;
                let mut v =
                    vec![Influence { joint: 0, weight: 1.0 - h }, Influence { joint: 2, weight: h * 0.5 }];
                v.push(Influence { joint: 1, weight: h * 0.5 });
                v
            })
            .collect(),
    };
    let samples = sample_surface(&positions, &triangles, 2000, 3).unwrap();
    let weights = samples.interpolate_skin(&skin).unwrap();
    for (k, w) in weights.iter().enumerate() {
        let sum: f32 = w.iter().map(|i| i.weight).sum();
        assert!((sum - 1.0).abs() < 1e-5 && w.iter().all(|i| i.weight > 0.0));
        assert!(w.windows(2).all(|p| p[0].joint < p[1].joint));
        // Weights are linear in height, so the blend equals the formula at the sample's height.
        let h = samples.points[k].y + 0.5;
        let w0 = w.iter().find(|i| i.joint == 0).map_or(0.0, |i| i.weight);
        assert!((w0 - (1.0 - h)).abs() < 1e-4, "{w0} vs {}", 1.0 - h);
    }
    let short = Skin { influences: skin.influences[..3].to_vec() };
    assert!(samples.interpolate_skin(&short).is_err());
}

#[test]
fn voxelised_box_is_its_shell() {
    let (positions, triangles) = cuboid(Vec3::splat(-0.27), Vec3::splat(0.27));
    let voxels = voxelize_surface(&positions, &triangles, 10).unwrap();
    // Faces at grid 2.3 and 7.7: the shell of the cells [2, 7]^3.
    let expected: Vec<[u32; 3]> = (2..=7u32)
        .flat_map(|x| (2..=7u32).flat_map(move |y| (2..=7u32).map(move |z| [x, y, z])))
        .filter(|c| c.iter().any(|&v| v == 2 || v == 7))
        .collect();
    assert_eq!(voxels.len(), 152);
    assert_eq!(voxels, expected);
}

#[test]
fn voxelised_triangle_matches_its_footprint() {
    let z = 0.01f32;
    let positions = vec![Vec3::new(-0.3, -0.3, z), Vec3::new(0.31, -0.3, z), Vec3::new(-0.3, 0.31, z)];
    let voxels = voxelize_surface(&positions, &[[0, 1, 2]], 8).unwrap();
    // Grid units: legs from 1.6 to 6.48, hypotenuse x + y = 8.08; layer z = floor(0.51 * 8) = 4.
    let mut expected = Vec::new();
    for x in 1..=6u32 {
        for y in 1..=6u32 {
            if x + y <= 8 {
                expected.push([x, y, 4]);
            }
        }
    }
    assert_eq!(voxels, expected);
}

#[test]
fn voxelised_sphere_is_a_thin_complete_shell() {
    let (positions, triangles) = uv_sphere(Vec3::ZERO, 0.4, 64, 128);
    let r = 64;
    let voxels = voxelize_surface(&positions, &triangles, r).unwrap();
    let set: BTreeSet<[u32; 3]> = voxels.iter().copied().collect();
    assert!(voxels.windows(2).all(|w| w[0] < w[1]), "sorted and unique");
    let half_diagonal = 3f32.sqrt() * 0.5 / r as f32;
    for &c in &voxels {
        let d = voxel::voxel_centre(c, r).length();
        assert!((d - 0.4).abs() <= half_diagonal + 1e-4, "{c:?} at {d}");
    }
    let samples = sample_surface(&positions, &triangles, 50_000, 1).unwrap();
    assert!(samples.points.iter().all(|&p| set.contains(&voxel_of_point(p, r))));
    // A shell of radius 0.4 at 64^3 covers roughly 4 pi (0.4 * 64)^2 * 1.5 voxels.
    let area_voxels = 4.0 * std::f32::consts::PI * (0.4 * r as f32).powi(2);
    assert!((voxels.len() as f32) > area_voxels && (voxels.len() as f32) < 2.0 * area_voxels);
}

#[test]
fn voxelisation_is_thread_count_independent_and_checks_input() {
    let (positions, triangles) = uv_sphere(Vec3::new(0.05, 0.0, 0.0), 0.45, 40, 80);
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| voxelize_surface(&positions, &triangles, 50).unwrap())
    };
    assert_eq!(run(1), run(2));
    assert!(matches!(voxelize_surface(&positions, &triangles, 0), Err(GeometryError::BadResolution { .. })));
    assert!(matches!(
        voxelize_surface(&positions, &[[0, 1, 99_999]], 8),
        Err(GeometryError::IndexOutOfRange { .. })
    ));
}

#[test]
fn bone_segments_along_axes_and_diagonals() {
    let r = 8u32;
    let grid = |g: Vec3| g / r as f32 - 0.5;
    // Along x through voxel centres: x cells 2..=6 at (y, z) = (3, 5).
    let along_x =
        rasterize_segment(grid(Vec3::new(2.5, 3.5, 5.5)), grid(Vec3::new(6.5, 3.5, 5.5)), r).unwrap();
    assert_eq!(along_x, (2..=6).map(|x| [x, 3, 5]).collect::<Vec<_>>());
    let along_y =
        rasterize_segment(grid(Vec3::new(1.5, 7.2, 0.5)), grid(Vec3::new(1.5, 0.3, 0.5)), r).unwrap();
    assert_eq!(along_y, (0..=7).map(|y| [1, y, 0]).collect::<Vec<_>>());
    // Main diagonal through voxel corners: supercover marks every voxel at each corner.
    let diagonal = rasterize_segment(grid(Vec3::splat(0.5)), grid(Vec3::splat(7.5)), r).unwrap();
    let expected: Vec<[u32; 3]> = (0..r)
        .flat_map(|x| (0..r).flat_map(move |y| (0..r).map(move |z| [x, y, z])))
        .filter(|c| c.iter().max().unwrap() - c.iter().min().unwrap() <= 1)
        .collect();
    assert_eq!(diagonal, expected);
    // A generic diagonal crosses one face at a time: 1 + (number of grid planes crossed) voxels.
    let generic =
        rasterize_segment(grid(Vec3::new(0.3, 0.6, 0.2)), grid(Vec3::new(5.7, 3.9, 2.4)), r).unwrap();
    assert_eq!(generic.len(), 1 + 5 + 3 + 2);
    assert!(generic.contains(&[0, 0, 0]) && generic.contains(&[5, 3, 2]));
    // Zero length: the head voxel only; outside the grid: clamped in.
    assert_eq!(
        rasterize_segment(grid(Vec3::splat(4.0)), grid(Vec3::splat(4.0)), r).unwrap(),
        vec![[4, 4, 4]]
    );
    assert_eq!(rasterize_segment(Vec3::splat(3.0), Vec3::splat(3.0), r).unwrap(), vec![[7, 7, 7]]);
    assert!(rasterize_segment(Vec3::NAN, Vec3::ZERO, r).is_err());
}

#[test]
fn bones_share_voxels_at_joints() {
    let r = 16;
    let hip = Vec3::new(0.01, 0.01, 0.01);
    let bones = [(hip, Vec3::new(0.01, 0.4, 0.01)), (hip, Vec3::new(0.3, -0.2, 0.01))];
    let voxels = rasterize_bones(&bones, r).unwrap();
    let joint = voxel_of_point(hip, r);
    assert_eq!(voxels.iter().find(|v| v.coord == joint).unwrap().bones, vec![0, 1]);
    assert!(voxels.windows(2).all(|w| w[0].coord < w[1].coord));
    let union: BTreeSet<[u32; 3]> =
        bones.iter().flat_map(|&(h, t)| rasterize_segment(h, t, r).unwrap()).collect();
    assert_eq!(voxels.iter().map(|v| v.coord).collect::<BTreeSet<_>>(), union);
    assert_eq!(
        rasterize_bones(&[(Vec3::ZERO, Vec3::ZERO), (Vec3::INFINITY, Vec3::ZERO)], r).unwrap_err(),
        GeometryError::NonFiniteBone(1)
    );
}
