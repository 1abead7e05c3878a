//! Geometry, rendering and posing: BVH queries against brute force, sampling, voxels and bones against
//! analytic shapes, the rasteriser against analytic images, LBS properties, and the preview CLI.

use glam::Vec3;
use proptest::prelude::*;
use rigel::asset::{Influence, Skin};
use rigel::geometry::bvh::{closest_point_on_triangle, ray_triangle, solid_angle};
use rigel::geometry::voxel::{triangle_overlaps_box, voxel_of_point};
use rigel::geometry::*;
use std::collections::BTreeSet;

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

mod rendering {
    use super::cuboid;
    use glam::{Vec2, Vec3};
    use rigel::geometry::uv_sphere;
    use rigel::render::camera::hammersley_pitch_yaw;
    use rigel::render::*;

    fn mesh<'a>(positions: &'a [Vec3], triangles: &'a [[u32; 3]]) -> RenderMesh<'a> {
        RenderMesh { positions, triangles, normals: None, colors: None }
    }

    #[test]
    fn bad_meshes_and_cameras_are_refused_with_errors() {
        let (mut positions, triangles) = uv_sphere(Vec3::ZERO, 0.4, 8, 16);
        let colors = vec![Vec3::ONE; positions.len() - 1];
        let short = RenderMesh { colors: Some(&colors), ..mesh(&positions, &triangles) };
        let err = short.prepare().unwrap_err();
        assert_eq!(
            err,
            RenderError::AttributeSize { attribute: "colors", got: colors.len(), vertices: positions.len() }
        );
        // A camera built by hand, past `Camera::look_at`'s checks.
        let mut camera = hammersley_cameras(1, Vec2::ZERO, 32).unwrap()[0];
        camera.width = 0;
        let prepared = mesh(&positions, &triangles).prepare().unwrap();
        let err = Renderer::default().render(&prepared, &camera, &RenderOptions::default()).unwrap_err();
        assert_eq!(err, RenderError::BadSize { width: 0, height: 32, max: MAX_IMAGE_SIDE });
        positions[3].y = f32::NAN;
        let err = mesh(&positions, &triangles).prepare().unwrap_err();
        assert_eq!(err, RenderError::Geometry(rigel::geometry::GeometryError::NonFinitePosition(3)));
    }

    #[test]
    fn sphere_mask_matches_its_projected_disc() {
        let (positions, triangles) = uv_sphere(Vec3::ZERO, 0.4, 96, 192);
        let size = 256;
        let camera =
            Camera::look_at(Vec3::new(0.0, 0.0, 2.0), Vec3::ZERO, Vec3::Y, 40.0, size, size).unwrap();
        let images = render(&mesh(&positions, &triangles), &camera, &RenderOptions::default()).unwrap();
        // A sphere of radius r at distance d projects to a disc of angular radius asin(r / d).
        let radius_px = camera.focal * (0.4f32 / 2.0).asin().tan();
        let expected = std::f32::consts::PI * radius_px * radius_px;
        let got = images.coverage() as f32;
        assert!((got - expected).abs() / expected < 0.01, "{got} vs {expected}");
        // Nearest point depth d - r at the centre; normals face the camera there.
        let centre = (size / 2 * size + size / 2) as usize;
        assert!((images.depth[centre] - 1.6).abs() < 2e-3, "{}", images.depth[centre]);
        assert!(images.normal[centre].dot(Vec3::Z) > 0.99);
        assert_eq!(images.depth[0], f32::INFINITY);
        assert!(!images.mask[0] && images.triangle[0] == NO_TRIANGLE);
    }

    #[test]
    fn plane_depth_is_exact_and_perspective_correct() {
        // A large tilted plane: depth and the barycentric reconstruction of the hit point agree with the ray.
        let positions = [Vec3::new(-5.0, -5.0, -1.0), Vec3::new(5.0, -5.0, -3.0), Vec3::new(0.0, 5.0, -2.0)];
        let triangles = [[0u32, 1, 2]];
        let camera = Camera::look_at(Vec3::ZERO, -Vec3::Z, Vec3::Y, 60.0, 64, 48).unwrap();
        let images = render(&mesh(&positions, &triangles), &camera, &RenderOptions::default()).unwrap();
        let normal = (positions[1] - positions[0]).cross(positions[2] - positions[0]).normalize();
        let mut checked = 0;
        for y in 0..48 {
            for x in 0..64 {
                let i = y * 64 + x;
                if !images.mask[i] {
                    continue;
                }
                let ray = Vec3::new(
                    (x as f32 + 0.5 - 32.0) / camera.focal,
                    -(y as f32 + 0.5 - 24.0) / camera.focal,
                    -1.0,
                );
                let t = normal.dot(positions[0]) / normal.dot(ray);
                assert!((images.depth[i] - t).abs() < 1e-4 * t, "{} vs {t}", images.depth[i]);
                let b = images.barycentric[i];
                let point = b.x * positions[0] + b.y * positions[1] + b.z * positions[2];
                assert!((point - ray * t).length() < 1e-3);
                checked += 1;
            }
        }
        assert!(checked > 64 * 40);
    }

    #[test]
    fn nearer_surface_wins_and_near_plane_clips() {
        let (mut positions, mut triangles) = cuboid(Vec3::new(-0.2, -0.2, 0.3), Vec3::new(0.2, 0.2, 0.5));
        let (far_positions, far_triangles) = cuboid(Vec3::splat(-1.0), Vec3::new(1.0, 1.0, -0.5));
        let offset = positions.len() as u32;
        positions.extend(far_positions);
        triangles.extend(far_triangles.iter().map(|t| t.map(|i| i + offset)));
        let camera = Camera::look_at(Vec3::new(0.0, 0.0, 3.0), Vec3::ZERO, Vec3::Y, 40.0, 64, 64).unwrap();
        let images = render(&mesh(&positions, &triangles), &camera, &RenderOptions::default()).unwrap();
        let centre = 32 * 64 + 32;
        assert!(images.triangle[centre] < 12 && (images.depth[centre] - 2.5).abs() < 1e-4);
        // Camera inside the big box: clipped walls still cover the whole view.
        let inside =
            Camera::look_at(Vec3::new(0.0, 0.0, -0.75), Vec3::new(0.3, 0.1, -1.0), Vec3::Y, 90.0, 32, 32)
                .unwrap();
        let images = render(&mesh(&positions, &triangles), &inside, &RenderOptions::default()).unwrap();
        assert_eq!(images.coverage(), 32 * 32);
        assert!(images.depth.iter().all(|d| d.is_finite() && *d > 0.0));
    }

    #[test]
    fn banded_render_matches_drawing_every_triangle_over_the_whole_image() {
        use rigel_kernels::raster::{self, BandBuffer, Bin, SetupBatch, Viewport};
        // Many triangles per band and many spanning several bands (the sphere's rows are 1-6 px tall).
        let (positions, triangles) = uv_sphere(Vec3::new(0.05, -0.02, 0.0), 0.45, 48, 96);
        let (width, height) = (120, 88);
        let camera =
            Camera::look_at(Vec3::new(0.4, 0.5, 1.6), Vec3::ZERO, Vec3::Y, 40.0, width, height).unwrap();
        let options = RenderOptions {
            images: ImageSet { depth: true, triangle: true, ..ImageSet::NONE },
            ..RenderOptions::default()
        };
        let images = render(&mesh(&positions, &triangles), &camera, &options).unwrap();
        // The reference: the kernels' twins, every triangle drawn into one band as tall as the image.
        let projection = camera.projection();
        let mut projected = vec![[0.0; 4]; positions.len()];
        raster::project_reference(&projection, bytemuck::cast_slice(&positions), &mut projected);
        let mut screen = Vec::new();
        let batch = SetupBatch { vertices: &projected, triangles: &triangles, first_id: 0 };
        let viewport = Viewport { width: width as u16, height: height as u16, near: camera.near };
        raster::setup_triangles_reference(batch, viewport, &mut screen, |_, _| panic!("nothing is clipped"));
        let everything: Vec<u32> = (0..screen.len() as u32).collect();
        let (rows, pixels) = (height as usize, (width * height) as usize);
        let mut buffer = BandBuffer::default();
        buffer.clear(width as usize, rows, rows);
        let bin = Bin { triangles: &screen, indices: &everything, clipped_corners: &[] };
        raster::rasterize_reference(&mut buffer, 0, rows, bin);
        assert_eq!(images.triangle, buffer.triangle[..pixels]);
        let depth_bits = |d: &[f32]| d.iter().map(|d| d.to_bits()).collect::<Vec<_>>();
        let reference_depth: Vec<f32> = buffer.inv_depth[..pixels].iter().map(|d| 1.0 / d).collect();
        assert_eq!(depth_bits(&images.depth), depth_bits(&reference_depth));
        assert!(images.triangle.iter().filter(|&&t| t != NO_TRIANGLE).count() > pixels / 4);
    }

    #[test]
    fn rendering_is_thread_count_independent() {
        let (positions, triangles) = uv_sphere(Vec3::new(0.1, 0.0, 0.0), 0.45, 40, 80);
        let colors: Vec<Vec3> = positions.iter().map(|p| *p + 0.5).collect();
        let m = RenderMesh {
            positions: &positions,
            triangles: &triangles,
            normals: Some(&positions),
            colors: Some(&colors),
        };
        let cameras = hammersley_cameras(4, Vec2::new(0.3, 0.7), 96).unwrap();
        let run = |threads| {
            rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| {
                cameras.iter().map(|c| render(&m, c, &RenderOptions::default()).unwrap()).collect::<Vec<_>>()
            })
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
    }

    #[test]
    fn image_sets_fill_only_the_requested_images() {
        let (positions, triangles) = uv_sphere(Vec3::ZERO, 0.45, 24, 48);
        let m = mesh(&positions, &triangles);
        let camera = hammersley_cameras(2, Vec2::new(0.3, 0.7), 64).unwrap()[1];
        let full = render(&m, &camera, &RenderOptions::default()).unwrap();
        let none = ImageSet::NONE;
        let sets = [
            ImageSet { color: true, ..none },
            ImageSet { normal: true, ..none },
            ImageSet { depth: true, mask: true, ..none },
            ImageSet { triangle: true, barycentric: true, ..none },
            none,
            ImageSet::ALL,
        ];
        // One renderer for all sets: images dropped by one render come back whole in the next.
        let mut renderer = Renderer::default();
        for set in sets {
            let options = RenderOptions { images: set, ..RenderOptions::default() };
            let got = renderer.render(&m.prepare().unwrap(), &camera, &options).unwrap();
            let expected = Images {
                width: 64,
                height: 64,
                color: if set.color { full.color.clone() } else { Vec::new() },
                normal: if set.normal { full.normal.clone() } else { Vec::new() },
                depth: if set.depth { full.depth.clone() } else { Vec::new() },
                mask: if set.mask { full.mask.clone() } else { Vec::new() },
                triangle: if set.triangle { full.triangle.clone() } else { Vec::new() },
                barycentric: if set.barycentric { full.barycentric.clone() } else { Vec::new() },
            };
            assert_eq!(*got, expected, "{set:?}");
            assert_eq!(got.color_rgba8().is_some(), set.color);
        }
    }

    #[test]
    fn a_reused_renderer_matches_fresh_renders() {
        let (sphere_positions, sphere_triangles) = uv_sphere(Vec3::ZERO, 0.45, 40, 80);
        let (box_positions, box_triangles) = cuboid(Vec3::splat(-1.0), Vec3::splat(1.0));
        let sphere = mesh(&sphere_positions, &sphere_triangles);
        // From inside the box the side walls reach behind the camera, so they are clipped.
        let inside =
            Camera::look_at(Vec3::new(0.0, 0.0, 0.5), Vec3::new(0.3, 0.1, -1.0), Vec3::Y, 90.0, 40, 24)
                .unwrap();
        let views = [
            (sphere, hammersley_cameras(3, Vec2::ZERO, 96).unwrap()[2]),
            (mesh(&box_positions, &box_triangles), inside),
            (sphere, hammersley_cameras(3, Vec2::ZERO, 50).unwrap()[0]),
        ];
        let mut renderer = Renderer::default();
        for (m, camera) in &views {
            let fresh = render(m, camera, &RenderOptions::default()).unwrap();
            let prepared = m.prepare().unwrap();
            assert_eq!(*renderer.render(&prepared, camera, &RenderOptions::default()).unwrap(), fresh);
        }
    }

    #[test]
    fn hammersley_cameras_follow_the_trellis_scheme() {
        let cameras = hammersley_cameras(150, Vec2::new(0.25, 0.5), 512).unwrap();
        assert_eq!(cameras.len(), 150);
        let below = cameras.iter().filter(|c| c.eye.y < 0.0).count();
        assert!((below as i32 - 150 / 4).abs() <= 1, "{below}");
        for (i, c) in cameras.iter().enumerate() {
            assert!((c.eye.length() - 2.0).abs() < 1e-5);
            assert!((c.fov - 40f32.to_radians()).abs() < 1e-6);
            // The origin projects to the image centre and the camera's -Z looks at it.
            let (xy, depth) = c.project(Vec3::ZERO).unwrap();
            assert!((xy - Vec2::splat(256.0)).length() < 1e-2 && (depth - 2.0).abs() < 1e-5);
            let (pitch, yaw) = hammersley_pitch_yaw(i as u32, 150, Vec2::new(0.25, 0.5));
            let blender = Vec3::new(
                (yaw.cos() * pitch.cos()) as f32,
                (yaw.sin() * pitch.cos()) as f32,
                pitch.sin() as f32,
            ) * 2.0;
            assert!((Vec3::new(blender.x, blender.z, -blender.y) - c.eye).length() < 1e-5);
            let c2w = c.camera_to_world();
            assert!((c2w.transform_point3(Vec3::ZERO) - c.eye).length() < 1e-5);
        }
        // Horizontal field of view: a point at the edge of the 40° cone lands on the image border.
        let c = Camera::look_at(Vec3::new(0.0, 0.0, 2.0), Vec3::ZERO, Vec3::Y, 40.0, 512, 512).unwrap();
        let edge = Vec3::new(2.0 * 20f32.to_radians().tan(), 0.0, 0.0);
        assert!((c.project(edge).unwrap().0.x - 512.0).abs() < 1e-2);
        assert!(Camera::look_at(Vec3::Y, Vec3::ZERO, Vec3::Y, 40.0, 8, 8).is_err());
        assert!(Camera::look_at(Vec3::Z, Vec3::ZERO, Vec3::Y, 40.0, 0, 8).is_err());
    }
}

mod posing {
    use glam::{Quat, Vec3};
    use proptest::prelude::*;
    use rigel::asset::{Influence, Joint, Mesh, RiggedAsset, Skeleton, Skin};
    use rigel::geometry::pose::*;
    use rigel::geometry::uv_sphere;
    use rigel::geometry::GeometryError;

    /// A vertical chain of `n` joints through a sphere, each vertex weighted to its two nearest joints.
    pub fn chain_asset(n: usize) -> RiggedAsset {
        let (positions, triangles) = uv_sphere(Vec3::ZERO, 0.5, 12, 24);
        let heights: Vec<f32> = (0..n).map(|j| -0.5 + j as f32 / (n - 1).max(1) as f32).collect();
        let joints = (0..n)
            .map(|j| Joint {
                name: format!("j{j}"),
                parent: j.checked_sub(1),
                rest_position: Vec3::new(0.0, heights[j], 0.0),
                rest_rotation: (j % 2 == 1).then(|| Quat::from_rotation_z(0.3 * j as f32)),
                tail: None,
            })
            .collect();
        let influences = positions
            .iter()
            .map(|p| {
                let s = ((p.y + 0.5) * (n - 1) as f32).clamp(0.0, (n - 1) as f32 - 1e-3);
                let (j, f) = (s.floor() as u32, s.fract());
                vec![Influence { joint: j, weight: 1.0 - f }, Influence { joint: j + 1, weight: f }]
            })
            .collect();
        let normals = positions.iter().map(|p| p.normalize()).collect();
        let mesh = Mesh { positions, normals, triangles, ..Mesh::default() };
        RiggedAsset {
            mesh,
            skeleton: Some(Skeleton { joints }),
            skin: Some(Skin { influences }),
            animations: Vec::new(),
            to_source: glam::Mat4::IDENTITY,
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        #[test]
        fn identity_pose_gives_the_rest_mesh_exactly(n in 2usize..8) {
            let asset = chain_asset(n);
            let posed = pose_asset(&asset, &Pose::identity(n)).unwrap();
            prop_assert!(posed == asset, "identity pose changed the asset");
        }

        #[test]
        fn posing_keeps_weights_normalised_and_lengths(n in 2usize..8, seed in 0u64..1000) {
            let asset = chain_asset(n);
            let posed = pose_asset(&asset, &Pose::random(asset.skeleton.as_ref().unwrap(), seed, 0.8)).unwrap();
            prop_assert!(posed.skin == asset.skin);
            for influences in &posed.skin.as_ref().unwrap().influences {
                let sum: f32 = influences.iter().map(|i| i.weight).sum();
                prop_assert!((sum - 1.0).abs() < 1e-5 && influences.iter().all(|i| i.weight >= 0.0));
            }
            // Forward kinematics is rigid per bone: bone lengths survive.
            let (rest, moved) = (&asset.skeleton.as_ref().unwrap().joints, &posed.skeleton.as_ref().unwrap().joints);
            for j in 1..n {
                let a = (rest[j].rest_position - rest[j - 1].rest_position).length();
                let b = (moved[j].rest_position - moved[j - 1].rest_position).length();
                prop_assert!((a - b).abs() < 1e-5);
            }
            prop_assert!(posed.mesh.positions.iter().all(|p| p.is_finite()));
            prop_assert!(posed.mesh.normals.iter().all(|n| (n.length() - 1.0).abs() < 1e-4));
        }
    }

    #[test]
    fn root_rotation_turns_the_whole_rig_rigidly() {
        let mut asset = chain_asset(4);
        for influences in asset.skin.as_mut().unwrap().influences.iter_mut() {
            *influences = vec![Influence { joint: 0, weight: 1.0 }];
        }
        let mut pose = Pose::identity(4);
        pose.rotations[0] = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
        let posed = pose_asset(&asset, &pose).unwrap();
        let head = Vec3::new(0.0, -0.5, 0.0);
        let turn = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
        for (p, q) in asset.mesh.positions.iter().zip(&posed.mesh.positions) {
            assert!((turn * (*p - head) + head - *q).length() < 1e-5);
        }
        let tip = posed.skeleton.as_ref().unwrap().joints[3].rest_position;
        assert!((tip - Vec3::new(0.0, -0.5, 1.0)).length() < 1e-5, "{tip}");
    }

    #[test]
    fn local_rotations_are_in_the_joint_rest_frame() {
        // Joint 1's rest frame is turned 90° about Y: its local X rotation is a model-space Z rotation.
        let mut asset = chain_asset(3);
        let joints = &mut asset.skeleton.as_mut().unwrap().joints;
        joints[1].rest_rotation = Some(Quat::from_rotation_y(std::f32::consts::FRAC_PI_2));
        let mut pose = Pose::identity(3);
        pose.rotations[1] = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
        let posed = pose_asset(&asset, &pose).unwrap();
        let tip = posed.skeleton.as_ref().unwrap().joints[2].rest_position;
        // R q R^-1 turns 90° about Ry(90°) * X = -Z: joint 2 at +Y from joint 1 swings to +X.
        assert!((tip - Vec3::new(0.5, 0.0, 0.0)).length() < 1e-5, "{tip}");
    }

    #[test]
    fn swing_and_random_poses_are_seeded_and_checked() {
        let asset = chain_asset(5);
        let skeleton = asset.skeleton.as_ref().unwrap();
        let swing = Pose::swing(skeleton, 0.3).unwrap();
        assert_eq!(swing.rotations[0], Quat::IDENTITY);
        assert!(swing.rotations[1..].iter().all(|q| (q.angle_between(Quat::IDENTITY) - 0.3).abs() < 1e-4));
        let random = Pose::random(skeleton, 9, 0.5);
        assert_eq!(random, Pose::random(skeleton, 9, 0.5));
        assert_ne!(random, Pose::random(skeleton, 10, 0.5));
        assert_eq!(random.rotations[0], Quat::IDENTITY);
        assert!(random.rotations[1..].iter().all(|q| q.angle_between(Quat::IDENTITY) <= 0.5 + 1e-4));
        assert_eq!(
            pose_asset(&asset, &Pose::identity(4)).unwrap_err(),
            GeometryError::PoseSizeMismatch { pose: 4, joints: 5 }
        );
        let mut cyclic = skeleton.clone();
        cyclic.joints[0].parent = Some(4);
        assert!(matches!(parents_first(&cyclic), Err(GeometryError::CyclicHierarchy(_))));
        let mut bad = asset.clone();
        bad.skin.as_mut().unwrap().influences[0][0].joint = 7;
        assert!(matches!(
            pose_asset(&bad, &swing),
            Err(GeometryError::JointOutOfRange { vertex: 0, joint: 7, .. })
        ));
    }
}

mod previews_and_posing_cli {
    use rigel::asset;
    use std::path::PathBuf;
    use std::process::Command;

    /// A file of the shared rigged data.
    fn data(file: &str) -> PathBuf {
        crate::rigged_data_dir().join(file)
    }

    const HORSE: &str = "0ad/skeletal__horse.glb";
    const HUMAN: &str = "mpfb/mpfb_game_engine_male_young_averagemuscle_averageweight.glb";

    fn rigel(args: &[&std::ffi::OsStr]) -> std::process::Output {
        Command::new(env!("CARGO_BIN_EXE_rigel")).args(args).output().unwrap()
    }

    fn os<S: AsRef<std::ffi::OsStr> + ?Sized>(s: &S) -> &std::ffi::OsStr {
        s.as_ref()
    }

    #[test]
    fn render_writes_a_two_view_preview_of_a_real_rig() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("horse.png");
        let run = rigel(&[
            os("render"),
            data(HORSE).as_os_str(),
            os("-o"),
            out.as_os_str(),
            os("--size"),
            os("160"),
            os("--names"),
        ]);
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        let image = image::open(&out).unwrap().to_rgba8();
        assert_eq!(image.dimensions(), (320, 160));
        // Both views show the mesh (many distinct skin colours) and white bones on a dark background.
        for view in 0..2 {
            let pixels: Vec<_> = (0..160)
                .flat_map(|y| (0..160).map(move |x| (view * 160 + x, y)))
                .map(|(x, y)| image.get_pixel(x, y).0)
                .collect();
            let background = pixels.iter().filter(|p| p[..3] == [41, 43, 48]).count();
            let bone = pixels.iter().filter(|p| p[..3] == [245, 245, 245]).count();
            assert!(
                background > 160 * 160 / 4 && background < 160 * 160 * 9 / 10,
                "view {view}: {background}"
            );
            assert!(bone > 50, "view {view}: {bone}");
            let colours: std::collections::BTreeSet<[u8; 3]> =
                pixels.iter().map(|p| [p[0], p[1], p[2]]).collect();
            assert!(colours.len() > 200);
        }
        // Posed previews differ from the rest preview and are reproducible.
        let posed = |seed: &str, name: &str| {
            let path = dir.path().join(name);
            let run = rigel(&[
                os("render"),
                data(HORSE).as_os_str(),
                os("-o"),
                path.as_os_str(),
                os("--size"),
                os("96"),
                os("--pose"),
                os("random"),
                os("--seed"),
                os(seed),
            ]);
            assert!(run.status.success());
            std::fs::read(path).unwrap()
        };
        assert_eq!(posed("4", "a.png"), posed("4", "b.png"));
        assert_ne!(posed("4", "a.png"), posed("5", "c.png"));
    }

    #[test]
    fn pose_writes_a_reloadable_posed_rig() {
        let dir = tempfile::tempdir().unwrap();
        let rest = asset::load(data(HUMAN)).unwrap();
        let out = dir.path().join("posed.glb");
        let run = rigel(&[
            os("pose"),
            data(HUMAN).as_os_str(),
            os("-o"),
            out.as_os_str(),
            os("--pose"),
            os("random"),
            os("--seed"),
            os("2"),
        ]);
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        let posed = asset::load(&out).unwrap();
        let (a, b) = (rest.skeleton.as_ref().unwrap(), posed.skeleton.as_ref().unwrap());
        assert_eq!(
            a.joints.iter().map(|j| &j.name).collect::<Vec<_>>(),
            b.joints.iter().map(|j| &j.name).collect::<Vec<_>>()
        );
        assert_eq!(posed.mesh.positions.len(), rest.mesh.positions.len());
        let moved = rest
            .mesh
            .positions
            .iter()
            .zip(&posed.mesh.positions)
            .filter(|(p, q)| (**p - **q).length() > 1e-3)
            .count();
        assert!(moved > rest.mesh.positions.len() / 2, "{moved}");
        // Bones keep their lengths through the pose and the export.
        for (j, joint) in a.joints.iter().enumerate() {
            if let Some(p) = joint.parent {
                let la = (joint.rest_position - a.joints[p].rest_position).length();
                let lb = (b.joints[j].rest_position - b.joints[p].rest_position).length();
                assert!((la - lb).abs() < 1e-3 * (1.0 + la), "{}: {la} vs {lb}", joint.name);
            }
        }
        // The rest preset reproduces the input.
        let rest_out = dir.path().join("rest.glb");
        assert!(rigel(&[
            os("pose"),
            data(HUMAN).as_os_str(),
            os("-o"),
            rest_out.as_os_str(),
            os("--pose"),
            os("rest")
        ])
        .status
        .success());
        let again = asset::load(&rest_out).unwrap();
        assert!(rest
            .mesh
            .positions
            .iter()
            .zip(&again.mesh.positions)
            .all(|(p, q)| (*p - *q).length() < 1e-5));
        crate::assets::assert_valid(&[out, rest_out]);
    }

    #[test]
    fn bad_render_and_pose_requests_fail_without_output() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("out.png");
        let missing = dir.path().join("missing.glb");
        let obj = dir.path().join("tri.obj");
        std::fs::write(&obj, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        let (horse, jpg, glb) = (data(HORSE), dir.path().join("out.jpg"), dir.path().join("out.glb"));
        let cases: Vec<Vec<&std::ffi::OsStr>> = vec![
            vec![os("render"), missing.as_os_str(), os("-o"), png.as_os_str()],
            vec![os("render"), horse.as_os_str(), os("-o"), jpg.as_os_str()],
            vec![os("render"), horse.as_os_str(), os("-o"), png.as_os_str(), os("--size"), os("4")],
            vec![os("render"), obj.as_os_str(), os("-o"), png.as_os_str(), os("--pose"), os("swing")],
            vec![os("pose"), obj.as_os_str(), os("-o"), glb.as_os_str()],
        ];
        for args in cases {
            let run = rigel(&args);
            assert!(!run.status.success(), "{args:?}");
            let stderr = String::from_utf8_lossy(&run.stderr);
            assert!(stderr.starts_with("error: "), "{args:?}");
            // An unrigged input is named in the message.
            assert!(!args.contains(&obj.as_os_str()) || stderr.contains("tri.obj"), "{stderr}");
        }
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, vec![std::ffi::OsString::from("tri.obj")]);
        // A static mesh still renders (neutral colour, no skeleton).
        assert!(rigel(&[os("render"), obj.as_os_str(), os("-o"), png.as_os_str(), os("--size"), os("64")])
            .status
            .success());
    }
}

mod cleanup {
    use super::cuboid;
    use glam::Vec3;
    use rigel::geometry::{clean_mesh, GeometryError};

    /// A box whose six faces each carry their own four vertices (a "triangle soup" export).
    fn split_box() -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let (positions, triangles) = cuboid(Vec3::splat(-0.5), Vec3::splat(0.5));
        let mut split_positions = Vec::new();
        let mut split_triangles = Vec::new();
        for pair in triangles.chunks(2) {
            let base = split_positions.len() as u32;
            let quad = [pair[0][0], pair[0][1], pair[0][2], pair[1][2]];
            split_positions.extend(quad.iter().map(|&v| positions[v as usize]));
            split_triangles.push([base, base + 1, base + 2]);
            split_triangles.push([base, base + 2, base + 3]);
        }
        (split_positions, split_triangles)
    }

    #[test]
    fn split_box_welds_into_a_closed_manifold() {
        let (positions, triangles) = split_box();
        let cleaned = clean_mesh(&positions, &triangles, 0.0).unwrap();
        assert_eq!((cleaned.positions.len(), cleaned.triangles.len()), (8, 12));
        assert_eq!(cleaned.report.merged_vertices, 16);
        assert_eq!(cleaned.report.boundary_edges, 0);
        assert!(cleaned.report.non_manifold_edges.is_empty());
        for (old, &new) in cleaned.vertex_map.iter().enumerate() {
            assert_eq!(cleaned.positions[new as usize], positions[old]);
        }
    }

    #[test]
    fn degenerate_duplicate_and_fin_triangles_are_found() {
        let (mut positions, mut triangles) = split_box();
        triangles.push([triangles[3][2], triangles[3][1], triangles[3][0]]); // duplicate, flipped
        triangles.push([0, 0, 5]); // repeated corner
        let far = positions.len() as u32;
        positions.push(Vec3::new(0.5, 0.5, 0.5) + Vec3::splat(1e-7)); // a near-copy of a corner
        positions.push(Vec3::new(2.0, 0.0, 0.0));
        positions.push(Vec3::new(3.0, 0.0, 0.0));
        triangles.push([far + 1, far + 2, far + 1]); // repeated corner
        triangles.push([0, 1, far + 1]); // a fin: a third triangle on edge (0, 1)
        let exact = clean_mesh(&positions, &triangles, 0.0).unwrap();
        assert_eq!(exact.report.duplicate_triangles, 1);
        assert_eq!(exact.report.degenerate_triangles, 2);
        assert_eq!(exact.triangles.len(), 13);
        let (a, b) = (exact.vertex_map[0], exact.vertex_map[1]);
        assert_eq!(exact.report.non_manifold_edges, vec![[a.min(b), a.max(b)]]);
        assert_eq!(exact.report.boundary_edges, 2);
        assert_eq!(exact.positions.len(), 8 + 3);
        // With a tolerance the near-copy joins its corner.
        let welded = clean_mesh(&positions, &triangles, 1e-5).unwrap();
        assert_eq!(welded.positions.len(), 8 + 2);
        let corner = positions.iter().position(|&p| p == Vec3::splat(0.5)).unwrap();
        assert_eq!(welded.vertex_map[far as usize], welded.vertex_map[corner]);
        assert_eq!(welded.positions[welded.vertex_map[far as usize] as usize], Vec3::splat(0.5));
        // Zero-area (collinear) triangles are degenerate too.
        let line = [Vec3::ZERO, Vec3::X, Vec3::X * 2.0];
        assert_eq!(clean_mesh(&line, &[[0, 1, 2]], 0.0).unwrap().report.degenerate_triangles, 1);
        assert_eq!(clean_mesh(&line, &[[0, 1, 2]], -1.0).unwrap_err(), GeometryError::BadTolerance(-1.0));
        assert!(clean_mesh(&[Vec3::NAN], &[], 0.0).is_err());
    }
}
