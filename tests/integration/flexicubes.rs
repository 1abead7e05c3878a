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
    sdf: Box<dyn Fn([f32; 3]) -> f32 + Send + Sync>,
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

/// The voxels with a corner sdf within `band` of zero, in the TRELLIS layout (zero deform and weights).
fn shell_voxels(res: usize, exact: &[f32], band: f32) -> SparseVoxels {
    let n = res + 1;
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
    SparseVoxels {
        res,
        coords,
        features: Tensor::from_vec(features, &[m, 53]).unwrap(),
        color_channels: 0,
        sdf_bias: 0.0,
    }
}

#[test]
fn sparse_dilated_extraction_equals_dense() {
    // sdf quantised to 2^-16 so that averaging up to 8 equal copies is exact.
    let res = 32;
    let quantised = |p: [f32; 3]| (torus(p) * 65536.0).round() / 65536.0;
    let n = res + 1;
    let exact = sample(res, &quantised);
    let voxels = shell_voxels(res, &exact, 1.5 / res as f32);
    // The dense field as the sparse path sees it: owned corners exact, every other vertex +1.
    let mut owned = vec![false; n * n * n];
    for c in &voxels.coords {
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
fn extraction_is_bit_identical_with_one_and_two_threads() {
    // 64^3 so that both the dense slabs and the sparse candidate chunks split over several tasks.
    let res = 64;
    let exact = sample(res, &torus);
    let voxels = shell_voxels(res, &exact, 2.0 / res as f32);
    let run = |threads: usize, training: bool| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let sparse = extract_sparse(&voxels, training).unwrap();
            let (dense, _) = dense_mesh(res, exact.clone(), training);
            (sparse, dense)
        })
    };
    for training in [false, true] {
        let ((sparse1, dense1), (sparse2, dense2)) = (run(1, training), run(2, training));
        assert!(
            sparse1.mesh.vertices.bit_eq(&sparse2.mesh.vertices) && sparse1.mesh.faces == sparse2.mesh.faces
        );
        assert!(sparse1.mesh.l_dev.bit_eq(&sparse2.mesh.l_dev) && sparse1.tsdf_v.bit_eq(&sparse2.tsdf_v));
        assert!(dense1.vertices.bit_eq(&dense2.vertices) && dense1.faces == dense2.faces);
        assert!(dense1.l_dev.bit_eq(&dense2.l_dev));
        assert!(!dense1.faces.is_empty() && !sparse1.mesh.faces.is_empty());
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

/// Points on the true surface of each shape at about `spacing` apart; the boxes' face grids include
/// their boundary lines, so the sharp edges and corners are sampled exactly.
fn surface_samples(name: &str, spacing: f32) -> Vec<glam::Vec3> {
    let count = |len: f32| ((len / spacing).ceil() as usize).max(1);
    match name {
        "sphere" => {
            let r = 0.35f32;
            let n = count(4.0 * std::f32::consts::PI * r * r / spacing);
            let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
            (0..n)
                .map(|i| {
                    let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
                    let t = golden * i as f32;
                    glam::Vec3::new((1.0 - y * y).sqrt() * t.cos(), y, (1.0 - y * y).sqrt() * t.sin()) * r
                })
                .collect()
        }
        "torus" => {
            let (big, small) = (0.25f32, 0.1f32);
            let tau = std::f32::consts::TAU;
            let (nu, nv) = (count(tau * (big + small)), count(tau * small));
            (0..nu * nv)
                .map(|i| {
                    let (u, v) = ((i / nv) as f32 * tau / nu as f32, (i % nv) as f32 * tau / nv as f32);
                    let ring = big + small * v.cos();
                    glam::Vec3::new(ring * u.cos(), ring * u.sin(), small * v.sin())
                })
                .collect()
        }
        _ => {
            let h = if name == "box" { [0.3f32, 0.2, 0.25] } else { [0.35, 0.3, 0.04] };
            let mut out = Vec::new();
            for axis in 0..3 {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let (nu, nv) = (count(2.0 * h[u]), count(2.0 * h[v]));
                for side in [-1.0f32, 1.0] {
                    for i in 0..=nu {
                        for j in 0..=nv {
                            let mut p = [0.0f32; 3];
                            p[axis] = side * h[axis];
                            p[u] = h[u] * (2.0 * i as f32 / nu as f32 - 1.0);
                            p[v] = h[v] * (2.0 * j as f32 / nv as f32 - 1.0);
                            out.push(glam::Vec3::from_array(p));
                        }
                    }
                }
            }
            out
        }
    }
}

/// For each query point, the nearest of `points` within one grid cell (a cell hash), if any.
fn nearest_within_cell(points: &[glam::Vec3], queries: &[glam::Vec3], cell: f32) -> Vec<Option<usize>> {
    let key = |p: glam::Vec3| (p / cell).floor().as_ivec3();
    let mut grid: std::collections::HashMap<glam::IVec3, Vec<usize>> = std::collections::HashMap::new();
    for (i, &p) in points.iter().enumerate() {
        grid.entry(key(p)).or_default().push(i);
    }
    queries
        .iter()
        .map(|&q| {
            let k = key(q);
            let mut best: Option<(f32, usize)> = None;
            for n in 0..27 {
                let cell_key = k + glam::IVec3::new(n / 9 - 1, n / 3 % 3 - 1, n % 3 - 1);
                for &i in grid.get(&cell_key).into_iter().flatten() {
                    let d = points[i].distance_squared(q);
                    if d <= cell * cell && best.is_none_or(|(b, _)| d < b) {
                        best = Some((d, i));
                    }
                }
            }
            best.map(|(_, i)| i)
        })
        .collect()
}

/// Fits FlexiCubes' own parameters (per-vertex deformation and per-cube beta/alpha/gamma weights; the
/// sdf stays the analytic one sampled at the grid vertices) by AdamW on
/// `mean f(v)^2` over the training-split vertices (dual and centre; f the analytic sdf, its gradient by
/// central differences) `+ mean |nearest vertex - p|^2` over dense true-surface samples p (sharp edges
/// included) `+ l_dev_weight mean(L_dev)`. Returns the inference meshes' stats before and after.
fn fit_shape(
    shape: &Shape,
    res: usize,
    iterations: usize,
    lr: f32,
    l_dev_weight: f32,
) -> (SurfaceStats, SurfaceStats) {
    use rigel::nn::Param;
    use rigel::optim::{AdamW, AdamWConfig};
    use rigel::tensor::IndexTensor;
    let n = res + 1;
    let values = sample(res, &*shape.sdf);
    // The surface cubes never change (the sdf signs are fixed), so only their weights and the
    // deformation of their corners are parameters; every other entry stays at its default.
    let (mut cubes, mut vertices) = (Vec::new(), Vec::new());
    for cube in 0..res * res * res {
        let (x, y, z) = (cube / (res * res), cube / res % res, cube % res);
        let corners: Vec<usize> =
            (0..8).map(|k| ((x + (k & 1)) * n + y + (k >> 1 & 1)) * n + z + (k >> 2 & 1)).collect();
        let inside = corners.iter().filter(|&&v| values[v] < 0.0).count();
        if inside > 0 && inside < 8 {
            cubes.push(cube);
            vertices.extend(corners);
        }
    }
    vertices.sort_unstable();
    vertices.dedup();
    let sdf = Tensor::from_vec(values, &[n * n * n]).unwrap();
    let channels = rigel::flexicubes::WEIGHT_CHANNELS;
    let deform = Param::new(Tensor::zeros(&[vertices.len(), 3]));
    let weights = Param::new(Tensor::zeros(&[cubes.len(), channels]));
    let spread = |rows: &[usize], cols: usize, total: usize, small: Tensor| {
        let data = rows.iter().flat_map(|&r| std::iter::repeat_n(r, cols)).collect();
        let index = IndexTensor { data, shape: vec![rows.len(), cols] };
        Tensor::zeros(&[total, cols]).scatter_add(0, &index, &small).unwrap()
    };
    let fields = |training| {
        let fields = DenseFields {
            res,
            sdf: sdf.clone(),
            deform: Some(spread(&vertices, 3, n * n * n, deform.get())),
            weights: Some(spread(&cubes, channels, res * res * res, weights.get())),
            color: None,
        };
        extract_dense(&fields, training).unwrap()
    };
    let stats = |mesh: &rigel::flexicubes::FlexiMesh| surface_stats(&mesh.positions(), &mesh.faces);
    let before = stats(&fields(false));
    let cell = 1.0 / res as f32;
    let targets = surface_samples(shape.name, 0.5 * cell);
    let target_tensor =
        Tensor::from_vec(targets.iter().flat_map(|p| p.to_array()).collect(), &[targets.len(), 3]).unwrap();
    let config = AdamWConfig { weight_decay: 0.0, ..AdamWConfig::default() };
    let (mut opt_deform, mut opt_weights) = (AdamW::new(config), AdamW::new(config));
    for it in 0..iterations {
        let mesh = fields(true);
        let points: Vec<glam::Vec3> = mesh.positions().iter().map(|&p| glam::Vec3::from_array(p)).collect();
        // d/dv f(v)^2 = 2 f grad f: a linear surrogate with that gradient.
        let h = 1e-4f32;
        let f = |p: glam::Vec3| (shape.sdf)(p.to_array());
        let mut surface_value = 0.0f64;
        let surrogate: Vec<f32> = points
            .iter()
            .flat_map(|&p| {
                let s = f(p);
                surface_value += (s * s) as f64;
                let grad = glam::Vec3::new(
                    f(p + glam::Vec3::X * h) - f(p - glam::Vec3::X * h),
                    f(p + glam::Vec3::Y * h) - f(p - glam::Vec3::Y * h),
                    f(p + glam::Vec3::Z * h) - f(p - glam::Vec3::Z * h),
                ) / (2.0 * h);
                (grad * (2.0 * s / points.len() as f32)).to_array()
            })
            .collect();
        let surface = mesh
            .vertices
            .mul(&Tensor::from_vec(surrogate, mesh.vertices.shape()).unwrap())
            .unwrap()
            .sum_all();
        let pairs: Vec<(usize, usize)> = nearest_within_cell(&points, &targets, cell)
            .into_iter()
            .enumerate()
            .filter_map(|(t, v)| v.map(|v| (t, v)))
            .collect();
        let (t_idx, v_idx): (Vec<usize>, Vec<usize>) = pairs.into_iter().unzip();
        let d = mesh
            .vertices
            .index_select(0, &IndexTensor::from_slice(&v_idx))
            .unwrap()
            .sub(&target_tensor.index_select(0, &IndexTensor::from_slice(&t_idx)).unwrap())
            .unwrap();
        let chamfer = d.mul(&d).unwrap().sum_all().scale(1.0 / targets.len() as f32);
        let loss = surface.add(&chamfer).unwrap().add(&mesh.l_dev.mean_all().scale(l_dev_weight)).unwrap();
        if it == 0 || it + 1 == iterations {
            eprintln!(
                "{} step {it}: mean f(v)^2 {:.3e}, chamfer term {:.3e}",
                shape.name,
                surface_value / points.len() as f64,
                chamfer.item().unwrap()
            );
        }
        deform.zero_grad();
        weights.zero_grad();
        loss.backward().unwrap();
        opt_deform.step(&deform, lr);
        opt_weights.step(&weights, lr);
    }
    (before, stats(&fields(false)))
}

/// Weight of mean(L_dev) in the fit. TRELLIS's 0.5 (against a rendering loss) keeps the bevels: L_dev
/// pulls each dual vertex towards equal distances from its crossings, i.e. off the sharp edge (box area
/// error 2.2 % after 25 steps at 0.5); a small weight keeps it as a tie-breaker.
const FIT_L_DEV_WEIGHT: f32 = 1e-3;

fn relative_errors(stats: &SurfaceStats, shape: &Shape) -> (f64, f64) {
    ((stats.area - shape.area).abs() / shape.area, (stats.volume - shape.volume).abs() / shape.volume)
}

/// Area and volume within 1 % of analytic at 64^3. With default weights a dual vertex is the mean of
/// its crossings, so the sharp edges of the boxes are bevelled by about half a cell (about 3.5 % of
/// their area); fitting FlexiCubes' deformation and weights ([`fit_shape`], 25 AdamW steps) places the
/// dual vertices on the edges. Smooth shapes are within 1 % already with the defaults.
#[test]
fn area_and_volume_within_one_percent_at_64_after_fitting_deformation_and_weights() {
    let results: Vec<_> = std::thread::scope(|scope| {
        let runs: Vec<_> = shapes()
            .into_iter()
            .map(|shape| {
                scope.spawn(move || {
                    let (before, after) = fit_shape(&shape, 64, 25, 0.1, FIT_L_DEV_WEIGHT);
                    (shape, before, after)
                })
            })
            .collect();
        runs.into_iter().map(|run| run.join().unwrap()).collect()
    });
    for (shape, before, after) in &results {
        let (area0, volume0) = relative_errors(before, shape);
        let (area, volume) = relative_errors(after, shape);
        eprintln!(
            "{}: default weights area err {area0:.5} volume err {volume0:.5}; fitted area err {area:.5} \
             volume err {volume:.5}",
            shape.name
        );
        assert!(after.watertight && after.volume > 0.0, "{}: fitted mesh not closed/outward", shape.name);
        assert!(area < 0.01, "{}: fitted area {} vs {}", shape.name, after.area, shape.area);
        assert!(volume < 0.01, "{}: fitted volume {} vs {}", shape.name, after.volume, shape.volume);
        if !shape.name.contains("box") && !shape.name.contains("plate") {
            assert!(area0 < 0.01 && volume0 < 0.01, "{}: default weights outside 1 %", shape.name);
        }
    }
}

#[test]
fn consistency_loss_is_the_mean_squared_deviation_from_the_shared_corner_average() {
    // Voxels (0,0,0) and (1,0,0) share the 4 vertices at x = 1: corners 1, 3, 5, 7 of the first and
    // 0, 2, 4, 6 of the second. sdf 0.5 vs 0.7 there average to 0.6, a deviation of 0.1 in 8 of the
    // 2 x 8 x 4 (sdf + deform) corner attributes: con_loss = 8 * 0.01 / 64.
    let mut features = vec![0.0f32; 2 * 53];
    features[..8].fill(0.5);
    features[53..53 + 8].fill(0.7);
    let voxels = SparseVoxels {
        res: 4,
        coords: vec![[0, 0, 0], [1, 0, 0]],
        features: Tensor::from_vec(features, &[2, 53]).unwrap(),
        color_channels: 0,
        sdf_bias: 0.0,
    };
    let result = extract_sparse(&voxels, false).unwrap();
    assert!((result.con_loss.item().unwrap() - 0.08 / 64.0).abs() < 1e-7);
    assert_eq!(result.tsdf_s.shape(), [12]);
    let shared = result.tsdf_s.values().iter().filter(|&&s| (s - 0.6).abs() < 1e-6).count();
    assert_eq!(shared, 4);
}
