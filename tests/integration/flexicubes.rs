//! FlexiCubes on analytic SDFs: watertight, manifold, outward-oriented meshes whose area and volume
//! match the analytic values; sparse (dilated) extraction equal to dense; random fields stay manifold.

use rigel::flexicubes::{
    extract_dense, extract_sparse, surface_stats, DenseFields, SparseVoxels, SurfaceStats,
};
use rigel::rng::Rng;
use rigel::tensor::Tensor;
use std::f64::consts::PI;

/// The sdf of `f` at every vertex of a `res^3` grid (world position `v / res - 0.5`).
fn sample(res: usize, f: &dyn Fn([f32; 3]) -> f32) -> Vec<f32> {
    let n = res + 1;
    let mut out = Vec::with_capacity(n * n * n);
    for x in 0..n {
        for y in 0..n {
            for z in 0..n {
                out.push(f([x, y, z].map(|v| v as f32 / res as f32 - 0.5)));
            }
        }
    }
    out
}

fn dense_mesh(res: usize, sdf: Vec<f32>, training: bool) -> (rigel::flexicubes::FlexiMesh, SurfaceStats) {
    let n = res + 1;
    let fields = DenseFields {
        res,
        sdf: Tensor::from_vec(sdf, &[n * n * n]).unwrap(),
        deform: None,
        weights: None,
        color: None,
    };
    let mesh = extract_dense(&fields, training).unwrap();
    let stats = surface_stats(&mesh.positions(), &mesh.faces);
    (mesh, stats)
}

fn length(p: [f32; 3]) -> f32 {
    (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
}

fn sphere(p: [f32; 3]) -> f32 {
    length(p) - 0.35
}

fn torus(p: [f32; 3]) -> f32 {
    let ring = (p[0] * p[0] + p[1] * p[1]).sqrt() - 0.25;
    (ring * ring + p[2] * p[2]).sqrt() - 0.1
}

fn box_sdf(half: [f32; 3]) -> impl Fn([f32; 3]) -> f32 {
    move |p| {
        let q: [f32; 3] = std::array::from_fn(|i| p[i].abs() - half[i]);
        let outside = length(q.map(|v| v.max(0.0)));
        outside + q[0].max(q[1]).max(q[2]).min(0.0)
    }
}

struct Shape {
    name: &'static str,
    sdf: Box<dyn Fn([f32; 3]) -> f32>,
    area: f64,
    volume: f64,
}

fn shapes() -> Vec<Shape> {
    let (big, small) = (0.25f64, 0.1f64);
    let b = [0.3f64, 0.2, 0.25];
    let plate = [0.35f64, 0.3, 0.04];
    let box_area = |h: [f64; 3]| 8.0 * (h[0] * h[1] + h[1] * h[2] + h[0] * h[2]);
    let box_volume = |h: [f64; 3]| 8.0 * h[0] * h[1] * h[2];
    vec![
        Shape {
            name: "sphere",
            sdf: Box::new(sphere),
            area: 4.0 * PI * 0.35f64.powi(2),
            volume: 4.0 / 3.0 * PI * 0.35f64.powi(3),
        },
        Shape {
            name: "torus",
            sdf: Box::new(torus),
            area: 4.0 * PI * PI * big * small,
            volume: 2.0 * PI * PI * big * small * small,
        },
        Shape {
            name: "box",
            sdf: Box::new(box_sdf(b.map(|v| v as f32))),
            area: box_area(b),
            volume: box_volume(b),
        },
        Shape {
            name: "thin plate",
            sdf: Box::new(box_sdf(plate.map(|v| v as f32))),
            area: box_area(plate),
            volume: box_volume(plate),
        },
    ]
}

#[test]
fn analytic_shapes_are_watertight_and_outward_at_several_resolutions() {
    for shape in shapes() {
        for res in [16, 32, 64] {
            for training in [false, true] {
                let (mesh, stats) = dense_mesh(res, sample(res, &*shape.sdf), training);
                assert!(
                    stats.watertight,
                    "{} at {res}^3 (training {training}) is not watertight",
                    shape.name
                );
                assert!(stats.volume > 0.0, "{} at {res}^3: inward orientation", shape.name);
                assert!(mesh.vertices.values().iter().all(|v| v.is_finite()));
            }
        }
    }
}

#[test]
fn area_and_volume_within_one_percent_at_64() {
    for shape in shapes() {
        let (_, stats) = dense_mesh(64, sample(64, &*shape.sdf), false);
        let area_err = (stats.area - shape.area).abs() / shape.area;
        let volume_err = (stats.volume - shape.volume).abs() / shape.volume;
        eprintln!("{}: area err {area_err:.5}, volume err {volume_err:.5}", shape.name);
        // With default weights a dual vertex is the mean of its crossings, so the 12 sharp edges of a box
        // are bevelled by about half a cell: (2 - sqrt 2) * cell / 2 of area per unit edge length (about
        // 3.5 % for these boxes at 64^3), and the bevels' volume is about 1 % of the thin plate's.
        // Smooth shapes must be within 1 %.
        let sharp = shape.name.contains("box") || shape.name.contains("plate");
        let (area_bound, volume_bound) = if sharp { (0.05, 0.02) } else { (0.01, 0.01) };
        assert!(area_err < area_bound, "{}: area {} vs {}", shape.name, stats.area, shape.area);
        assert!(volume_err < volume_bound, "{}: volume {} vs {}", shape.name, stats.volume, shape.volume);
    }
}

#[test]
fn sparse_dilated_extraction_equals_dense() {
    // sdf quantised to 2^-16 so that averaging up to 8 equal copies is exact.
    let res = 32;
    let quantised = |p: [f32; 3]| (torus(p) * 65536.0).round() / 65536.0;
    let band = 1.5 / res as f32;
    let n = res + 1;
    let exact = sample(res, &quantised);
    let at = |c: [usize; 3]| exact[(c[0] * n + c[1]) * n + c[2]];
    let mut coords = Vec::new();
    let mut features = Vec::new();
    for x in 0..res {
        for y in 0..res {
            for z in 0..res {
                let corners: Vec<f32> =
                    (0..8).map(|k| at([x + (k & 1), y + (k >> 1 & 1), z + (k >> 2 & 1)])).collect();
                if corners.iter().all(|s| s.abs() > band) {
                    continue;
                }
                coords.push([x as i32, y as i32, z as i32]);
                features.extend(&corners);
                features.extend(std::iter::repeat_n(0.0, 24 + 21));
            }
        }
    }
    let m = coords.len();
    let voxels = SparseVoxels {
        res,
        coords: coords.clone(),
        features: Tensor::from_vec(features, &[m, 53]).unwrap(),
        color_channels: 0,
        sdf_bias: 0.0,
    };
    // The dense field as the sparse path sees it: owned corners exact, every other vertex +1.
    let mut owned = vec![false; n * n * n];
    for c in &coords {
        for k in 0..8 {
            let v = [c[0] as usize + (k & 1), c[1] as usize + (k >> 1 & 1), c[2] as usize + (k >> 2 & 1)];
            owned[(v[0] * n + v[1]) * n + v[2]] = true;
        }
    }
    let dense_sdf: Vec<f32> = exact.iter().zip(&owned).map(|(&s, &o)| if o { s } else { 1.0 }).collect();
    for training in [false, true] {
        let sparse = extract_sparse(&voxels, training).unwrap();
        let (dense, stats) = dense_mesh(res, dense_sdf.clone(), training);
        assert!(stats.watertight);
        assert!(sparse.mesh.vertices.bit_eq(&dense.vertices));
        assert_eq!(sparse.mesh.faces, dense.faces);
        assert_eq!(sparse.con_loss.item().unwrap(), 0.0);
    }
}

#[test]
fn random_fields_give_closed_manifold_meshes() {
    // Random signs exercise every case and the ambiguity fix; a positive border closes the surface.
    let mut rng = Rng::new(7);
    for trial in 0..20 {
        let res = 10;
        let n = res + 1;
        let mut sdf = vec![0.0f32; n * n * n];
        for x in 0..n {
            for y in 0..n {
                for z in 0..n {
                    let border = [x, y, z].iter().any(|&v| v == 0 || v == res);
                    let s = rng.uniform_range(-1.0, 1.0);
                    sdf[(x * n + y) * n + z] = if border { s.abs() + 0.1 } else { s };
                }
            }
        }
        for training in [false, true] {
            let (mesh, stats) = dense_mesh(res, sdf.clone(), training);
            assert!(stats.watertight, "trial {trial} training {training}: not closed-manifold");
            assert!(mesh.faces.iter().flatten().all(|&v| (v as usize) < mesh.vertices.shape()[0]));
        }
    }
}

/// Nearest point of `to` for every point of `from` (brute force; small sets).
fn nearest(from: &[glam::Vec3], to: &[glam::Vec3]) -> Vec<usize> {
    from.iter()
        .map(|a| {
            (0..to.len())
                .min_by(|&i, &j| a.distance_squared(to[i]).total_cmp(&a.distance_squared(to[j])))
                .unwrap()
        })
        .collect()
}

#[test]
fn gradient_descent_on_sdf_values_fits_a_target_shape() {
    use rigel::nn::Param;
    use rigel::optim::{AdamW, AdamWConfig};
    use rigel::tensor::IndexTensor;
    // Target: points on an ellipsoid; start: the sdf of a smaller sphere on a 16^3 grid.
    let res = 16;
    let n = res + 1;
    let radii = glam::Vec3::new(0.33, 0.27, 0.24);
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    let target: Vec<glam::Vec3> = (0..600)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / 600.0;
            let r = (1.0 - y * y).sqrt();
            let t = golden * i as f32;
            glam::Vec3::new(r * t.cos(), y, r * t.sin()) * radii
        })
        .collect();
    let target_tensor =
        Tensor::from_vec(target.iter().flat_map(|p| p.to_array()).collect(), &[target.len(), 3]).unwrap();
    let sdf = Param::new(Tensor::from_vec(sample(res, &|p| length(p) - 0.2), &[n * n * n]).unwrap());
    let mut optimiser = AdamW::new(AdamWConfig { weight_decay: 0.0, ..AdamWConfig::default() });
    let mut chamfers = Vec::new();
    for _ in 0..40 {
        let fields = DenseFields { res, sdf: sdf.get(), deform: None, weights: None, color: None };
        let mesh = extract_dense(&fields, false).unwrap();
        let points: Vec<glam::Vec3> = mesh.positions().iter().map(|&p| glam::Vec3::from_array(p)).collect();
        chamfers.push(rigel::rig::metrics::chamfer(&points, &target).unwrap());
        // Differentiable Chamfer (squared): nearest pairs fixed per step, distances through the vertices.
        let to_target =
            target_tensor.index_select(0, &IndexTensor::from_slice(&nearest(&points, &target))).unwrap();
        let from_target =
            mesh.vertices.index_select(0, &IndexTensor::from_slice(&nearest(&target, &points))).unwrap();
        let d1 = mesh.vertices.sub(&to_target).unwrap();
        let d2 = from_target.sub(&target_tensor).unwrap();
        let loss = d1.mul(&d1).unwrap().mean_all().add(&d2.mul(&d2).unwrap().mean_all()).unwrap();
        sdf.zero_grad();
        loss.backward().unwrap();
        optimiser.step(&sdf, 3e-3);
    }
    let (first, last) = (chamfers[0], *chamfers.last().unwrap());
    eprintln!("chamfer {first:.5} -> {last:.5}");
    assert!(last < 0.5 * first, "chamfer {first} -> {last}");
    let fields = DenseFields { res, sdf: sdf.get(), deform: None, weights: None, color: None };
    let mesh = extract_dense(&fields, false).unwrap();
    assert!(surface_stats(&mesh.positions(), &mesh.faces).watertight);
}

#[test]
fn bench_flexicubes_reports_quality_fields() {
    let lines = crate::bench::bench_json("flexicubes", "32,sparse32", 1);
    assert_eq!(lines.len(), 2);
    for (line, shape) in lines.iter().zip(["32^3", "sparse32^3"]) {
        assert_eq!(line["name"], "flexicubes");
        assert_eq!(line["shape"], shape);
        assert!(line["median_ms"].as_f64().unwrap() > 0.0 && line["gflops"].as_f64().unwrap() > 0.0);
        assert_eq!(line["watertight"], true);
    }
    assert!(lines[0]["area_rel_err"].as_f64().unwrap() < 0.01);
    assert!(lines[0]["volume_rel_err"].as_f64().unwrap() < 0.01);
    assert!(lines[1]["voxels"].as_u64().unwrap() > 0);
    // The shell adds an inner surface to the sphere's outer one.
    assert!(lines[1]["faces"].as_u64().unwrap() > lines[0]["faces"].as_u64().unwrap());
    let bad = crate::cli::rigel().args(["bench", "flexicubes", "--size", "sparse"]).output().unwrap();
    assert!(!bad.status.success());
}
