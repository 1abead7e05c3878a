use super::*;
use crate::geometry::uv_sphere;

fn sphere(radius: f32) -> Mesh {
    let (positions, triangles) = uv_sphere(Vec3::ZERO, radius, 24, 48);
    let normals = positions.iter().map(|p| p.normalize()).collect();
    Mesh { positions, normals, triangles, ..Mesh::default() }
}

fn small_config() -> LiftConfig {
    LiftConfig { views: 12, image_size: 96, ..LiftConfig::default() }
}

#[test]
fn bilinear_sampling_reads_pixel_centres_exactly_and_pads_with_zero() {
    let map = FeatureMap { width: 2, height: 2, channels: 1, data: vec![1.0, 2.0, 3.0, 4.0] };
    let mut out = [0.0];
    // Feature map at image resolution: a pixel centre reads that pixel.
    bilinear(&map, Vec2::new(1.5, 0.5), 2, 2, &mut out);
    assert_eq!(out[0], 2.0);
    // The image centre is the mean of all four.
    bilinear(&map, Vec2::new(1.0, 1.0), 2, 2, &mut out);
    assert_eq!(out[0], 2.5);
    // A feature map coarser than the image (a ViT's patch grid) is sampled in image coordinates.
    bilinear(&map, Vec2::new(16.0, 16.0), 32, 32, &mut out);
    assert_eq!(out[0], 2.5);
    // The image corner lies half a feature pixel outside: three of four taps are zero padding.
    bilinear(&map, Vec2::ZERO, 2, 2, &mut out);
    assert_eq!(out[0], 0.25);
}

#[test]
fn position_encoding_is_sin_and_cos_of_octaves() {
    let mut out = [0.0; 12];
    position_encoding(Vec3::new(0.25, 0.0, -0.5), 2, &mut out);
    let pi = std::f32::consts::PI;
    let expected = [
        (0.25 * pi).sin(),
        (0.25 * pi).cos(),
        0.0,
        1.0,
        (-0.5 * pi).sin(),
        (-0.5 * pi).cos(),
        (0.5 * pi).sin(),
        (0.5 * pi).cos(),
        0.0,
        1.0,
        (-pi).sin(),
        (-pi).cos(),
    ];
    for (a, b) in out.iter().zip(expected) {
        assert!((a - b).abs() < 1e-6, "{out:?}");
    }
}

#[test]
fn surface_points_get_their_own_normal_because_hidden_views_are_left_out() {
    let mesh = sphere(0.4);
    let lifter = Lifter { backbone: &GeometricBackbone, config: small_config() };
    assert_eq!(lifter.width(), GEOMETRIC_CHANNELS + 24);
    let (lifted, timings) = lifter.lift(&mesh, &[&mesh.positions]).unwrap();
    let features = &lifted[0];
    assert_eq!(features.len(), mesh.positions.len() * lifter.width());
    assert!(timings.render_ms > 0.0 && timings.sample_ms > 0.0);
    for (v, row) in features.chunks_exact(lifter.width()).enumerate() {
        let normal = Vec3::new(row[0], row[1], row[2]);
        // Averaged over the views that see the point, the normal stays close to its own; over all
        // views it would be pulled towards the front faces' normals (about zero on average).
        assert!(normal.normalize().dot(mesh.normals[v]) > 0.95, "vertex {v}: {normal}");
        // Below 1 only where a silhouette pixel enters the bilinear footprint.
        assert!(row[4] > 0.5, "coverage {}", row[4]);
        // White albedo, scaled like the coverage where background pixels enter the footprint.
        assert!(row[5..8].iter().all(|&c| (c - row[4]).abs() < 1e-6), "albedo {:?}", &row[5..8]);
        // Depth relative to the camera distance: the surface is within the sphere's radius of it.
        assert!(row[3].abs() <= 0.41, "depth {}", row[3]);
    }
    let coverage: f32 = features.chunks_exact(lifter.width()).map(|row| row[4]).sum();
    assert!(
        coverage / mesh.positions.len() as f32 > 0.95,
        "mean coverage {}",
        coverage / mesh.positions.len() as f32
    );
}

#[test]
fn a_point_no_view_sees_takes_the_mean_over_all_views() {
    let mesh = sphere(0.4);
    let lifter = Lifter { backbone: &GeometricBackbone, config: small_config() };
    let centre = [Vec3::ZERO];
    let (lifted, _) = lifter.lift(&mesh, &[&centre]).unwrap();
    let row = &lifted[0];
    // Every view shows the sphere's near side in front of the centre: coverage 1 from the fallback,
    // and the near-side normals of views all around cancel out.
    assert_eq!(row[4], 1.0);
    assert!(Vec3::new(row[0], row[1], row[2]).length() < 0.35, "{:?}", &row[..3]);
}

#[test]
fn textured_albedo_is_decoded_from_srgb() {
    let mut mesh = sphere(0.3);
    mesh.uvs = vec![Vec2::new(0.5, 0.5); mesh.positions.len()];
    mesh.base_color_texture = Some(image::RgbaImage::from_pixel(4, 4, image::Rgba([255, 188, 0, 255])));
    let albedo = vertex_albedo(&mesh);
    assert!((albedo[0] - Vec3::new(1.0, 0.503, 0.0)).abs().max_element() < 2e-3, "{}", albedo[0]);
}

#[test]
fn lifting_gives_the_same_bits_on_one_and_two_threads() {
    let mesh = sphere(0.35);
    let lifter = Lifter { backbone: &GeometricBackbone, config: small_config() };
    let points: Vec<Vec3> = (0..1500).map(|i| Vec3::new((i as f32 * 0.37).sin(), 0.2, 0.1) * 0.4).collect();
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| lifter.lift(&mesh, &[&mesh.positions, &points]).unwrap().0)
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.len(), 2);
    assert!(one
        .iter()
        .zip(&two)
        .all(|(a, b)| a.iter().map(|x| x.to_bits()).eq(b.iter().map(|x| x.to_bits()))));
}
