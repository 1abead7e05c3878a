//! `rigel bench <kernel>`: times one kernel on representative shapes and prints the median time and
//! GFLOP/s, or its own work rate (render: megapixels per second) (`--json`: one object per shape with
//! `name`, `shape`, `threads`, `median_ms`, `gflops` (giga work units per second), plus `cpu_ms` and
//! `gflops_per_cpu_s` from the process CPU time, which a shared machine disturbs less).
//!
//! Kernels live in a small registry ([`KERNELS`]): each entry names itself, lists its default shapes,
//! names its work rate and prepares inputs for a shape string. Adding a benchmark means adding one
//! entry. Threads come from the global `--threads` option.
//!
//! `train-step` (sizes `gpt`, `gpt-cross`: `rigel::models::gpt_bench`) times whole training steps
//! and reports each phase, so it has its own loop ([`run_train_step`]): rows with `name`, `size`,
//! `threads`, `median_ms` (forward, loss, backward and optimiser), `forward_ms` (with the loss),
//! `backward_ms`, `optimizer_ms` (AdamW and gradient zeroing), each the median over the timed steps.

use super::CliResult;
use rigel_kernels::attention::{attention_backward, attention_forward, AttentionShape};
use rigel_kernels::gathered::gathered_gemm;
use rigel_kernels::gemm::{sgemm, Accum, MatMut, MatRef};
use rigel_kernels::{isa, Par};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Kernel to run: gemm, attention, attention-backward, gathered-gemm, sparse-conv, conv3d, flexicubes,
    /// fma-peak, render, elementwise, train-step.
    kernel: String,
    /// Shapes (repeatable or comma-separated); the kernel's representative shapes when absent.
    /// gemm: N or MxNxK; attention: L or LxD (B=1, H=8); gathered-gemm: ROWS or ROWSxC;
    /// sparse-conv: C or ASSET_ID:C (a rigged asset voxelised at 64^3, C -> C, k = 3); conv3d: RxC;
    /// flexicubes: N (dense N^3) or sparseN; fma-peak: M (millions of iterations); render: PX (the
    /// largest rigged asset) or spherePX (a 50k-triangle sphere), a PX x PX view, optionally :IMAGES, the
    /// images to fill joined by '+' (color, normal, depth, mask, triangle, barycentric; all when absent);
    /// elementwise: OP or OP:RxC (add_bias, gelu, softmax, layer_norm, transpose, sum_last, bias_gelu;
    /// 16384x1024); train-step: gpt or gpt-cross.
    #[arg(long, value_delimiter = ',')]
    size: Vec<String>,
    /// Timed runs per shape (after warm-up); the median is reported.
    #[arg(long, default_value_t = 7)]
    repeats: usize,
    /// Print one JSON object per shape.
    #[arg(long)]
    json: bool,
}

/// A prepared benchmark for one shape: its label, work, and a closure that runs it once.
struct Prepared {
    shape: String,
    flops: f64,
    run: Box<dyn FnMut()>,
    /// Further report fields (voxel counts, comparisons), in order.
    extra: Vec<(&'static str, serde_json::Value)>,
    /// Further runs timed in the same rounds as `run`.
    companions: Vec<Companion>,
}

/// A run timed in the same rounds as a benchmark's main one, so their ratio is not skewed by load that
/// changes between measurements (a backward pass, a kernel-map build, the plain-SGEMM yardstick named
/// `sgemm`). Reported as `{name}_ms` and, when it does arithmetic, `{name}_gflops` and
/// `{name}_ratio_to_sgemm`.
struct Companion {
    name: &'static str,
    flops: f64,
    run: Box<dyn FnMut()>,
}

/// One entry of the registry.
struct BenchKernel {
    name: &'static str,
    default_sizes: &'static [&'static str],
    prepare: fn(&str) -> Result<Prepared, String>,
    /// How the text report names its work rate, and that rate per `gflops` unit (1 for arithmetic;
    /// render's work unit is the output pixel, shown in megapixels).
    rate: (&'static str, f64),
}

/// The text report's rate for kernels whose work unit is a floating-point operation.
const GFLOPS: (&str, f64) = ("GFLOP/s", 1.0);

const KERNELS: &[BenchKernel] = &[
    BenchKernel {
        name: "gemm",
        default_sizes: &["256", "512", "1024", "2048", "20000x64x64", "4096x1024x1024"],
        prepare: prepare_gemm,
        rate: GFLOPS,
    },
    BenchKernel {
        name: "attention",
        default_sizes: &["1024", "4096"],
        prepare: prepare_attention_forward,
        rate: GFLOPS,
    },
    BenchKernel {
        name: "attention-backward",
        default_sizes: &["1024", "4096"],
        prepare: prepare_attention_backward,
        rate: GFLOPS,
    },
    BenchKernel {
        name: "gathered-gemm",
        default_sizes: &["20000x64"],
        prepare: prepare_gathered,
        rate: GFLOPS,
    },
    BenchKernel {
        name: "sparse-conv",
        default_sizes: &["32", "64"],
        prepare: prepare_sparse_conv,
        rate: GFLOPS,
    },
    BenchKernel { name: "conv3d", default_sizes: &["64x32"], prepare: prepare_conv3d, rate: GFLOPS },
    BenchKernel {
        name: "flexicubes",
        default_sizes: &["64", "128", "256", "sparse256"],
        prepare: prepare_flexicubes,
        rate: GFLOPS,
    },
    BenchKernel { name: "fma-peak", default_sizes: &["20"], prepare: prepare_fma_peak, rate: GFLOPS },
    BenchKernel {
        name: "render",
        default_sizes: &["512", "sphere512"],
        prepare: prepare_render,
        rate: ("Mpixel/s", 1e3),
    },
    BenchKernel {
        name: "elementwise",
        default_sizes: &["add_bias", "gelu", "softmax", "layer_norm", "transpose", "sum_last", "bias_gelu"],
        prepare: prepare_elementwise,
        rate: ("GB/s", 1.0),
    },
];

/// Parses `AxBx...` into exactly one of the accepted arities, filling missing dimensions by `expand`.
fn dims(size: &str, expand: fn(&[usize]) -> Option<Vec<usize>>) -> Result<Vec<usize>, String> {
    let parsed: Result<Vec<usize>, _> = size.split('x').map(|d| d.trim().parse::<usize>()).collect();
    let parsed = parsed.map_err(|_| format!("size {size:?} is not of the form N or NxMx..."))?;
    if parsed.contains(&0) {
        return Err(format!("size {size:?} has a zero dimension"));
    }
    expand(&parsed).ok_or_else(|| format!("size {size:?} has the wrong number of dimensions"))
}

/// Deterministic inputs in [-1, 1).
fn inputs(len: usize, seed: u32) -> Vec<f32> {
    (0..len)
        .map(|i| ((i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 8) as f32 / 8_388_608.0 - 1.0)
        .collect()
}

fn prepare_gemm(size: &str) -> Result<Prepared, String> {
    let d = dims(size, |d| match d {
        [n] => Some(vec![*n, *n, *n]),
        [m, n, k] => Some(vec![*m, *n, *k]),
        _ => None,
    })?;
    let (m, n, k) = (d[0], d[1], d[2]);
    let (a, b, mut c) = (inputs(m * k, 1), inputs(k * n, 2), vec![0.0f32; m * n]);
    Ok(Prepared {
        shape: format!("{m}x{n}x{k}"),
        flops: 2.0 * (m * n * k) as f64,
        run: Box::new(move || {
            let (a, b) = (MatRef::row_major(&a, m, k), MatRef::row_major(&b, k, n));
            sgemm(Accum::Replace, a, b, MatMut::row_major(&mut c, m, n), Par::Rayon)
        }),
        extra: vec![],
        companions: vec![],
    })
}

/// B = 1, H = 8, non-causal self-attention of `L` tokens at head dim `D` (default 64).
fn attention_dims(size: &str) -> Result<(usize, usize, usize), String> {
    let d = dims(size, |d| match d {
        [l] => Some(vec![*l, 64]),
        [l, d] => Some(vec![*l, *d]),
        _ => None,
    })?;
    Ok((8, d[0], d[1]))
}

/// Attention inputs shared by the forward and backward benchmarks.
struct AttentionData {
    heads: usize,
    dim: usize,
    offsets: [usize; 2],
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
}

impl AttentionData {
    fn new(heads: usize, len: usize, dim: usize) -> Self {
        let n = len * heads * dim;
        AttentionData { heads, dim, offsets: [0, len], q: inputs(n, 3), k: inputs(n, 4), v: inputs(n, 5) }
    }

    fn shape(&self) -> AttentionShape<'_> {
        AttentionShape {
            heads: self.heads,
            head_dim: self.dim,
            value_dim: self.dim,
            q_offsets: &self.offsets,
            kv_offsets: &self.offsets,
            causal: false,
            scale: 1.0 / (self.dim as f32).sqrt(),
        }
    }
}

fn prepare_attention_forward(size: &str) -> Result<Prepared, String> {
    let (h, l, d) = attention_dims(size)?;
    let data = AttentionData::new(h, l, d);
    let (mut out, mut lse) = (vec![0.0f32; l * h * d], vec![0.0f32; l * h]);
    Ok(Prepared {
        shape: format!("B1xH{h}xL{l}xD{d}"),
        // QK^T and PV: 2 L^2 D multiply-adds per head.
        flops: 4.0 * (h * l * l * d) as f64,
        run: Box::new(move || {
            attention_forward(&data.shape(), &data.q, &data.k, &data.v, &mut out, &mut lse, Par::Rayon)
        }),
        extra: vec![],
        companions: vec![],
    })
}

fn prepare_attention_backward(size: &str) -> Result<Prepared, String> {
    let (h, l, d) = attention_dims(size)?;
    let data = AttentionData::new(h, l, d);
    let (mut out, mut lse) = (vec![0.0f32; l * h * d], vec![0.0f32; l * h]);
    attention_forward(&data.shape(), &data.q, &data.k, &data.v, &mut out, &mut lse, Par::Rayon);
    let dout = inputs(out.len(), 6);
    let (mut dq, mut dk, mut dv) =
        (vec![0.0f32; out.len()], vec![0.0f32; out.len()], vec![0.0f32; out.len()]);
    Ok(Prepared {
        shape: format!("B1xH{h}xL{l}xD{d}"),
        // Five L^2 D products per head: S, dP, dV, dK, dQ (the two-pass schedule, taken when there are
        // too few (segment, head) units for the threads, also recomputes S and dP).
        flops: 10.0 * (h * l * l * d) as f64,
        run: Box::new(move || {
            let shape = data.shape();
            attention_backward(
                &shape,
                &data.q,
                &data.k,
                &data.v,
                &out,
                &lse,
                &dout,
                &mut dq,
                &mut dk,
                &mut dv,
                Par::Rayon,
            )
        }),
        extra: vec![],
        companions: vec![],
    })
}

/// A sparse-convolution tap: every one of `ROWS` input rows feeds one distinct output row.
fn prepare_gathered(size: &str) -> Result<Prepared, String> {
    let d = dims(size, |d| match d {
        [rows] => Some(vec![*rows, 64]),
        [rows, c] => Some(vec![*rows, *c]),
        _ => None,
    })?;
    let (rows, c) = (d[0], d[1]);
    let (x, w, mut y) = (inputs(rows * c, 7), inputs(c * c, 8), vec![0.0f32; rows * c]);
    // A fixed scrambled one-to-one map, sorted by output row as a kernel map would be.
    let stride = (rows / 2 + 1..).find(|s| gcd(*s, rows) == 1).unwrap_or(1);
    let pairs: Vec<(u32, u32)> = (0..rows).map(|o| (((o * stride) % rows) as u32, o as u32)).collect();
    Ok(Prepared {
        shape: format!("{rows}x{c}x{c}"),
        flops: 2.0 * (rows * c * c) as f64,
        run: Box::new(move || gathered_gemm(&x, c, &w, c, &pairs, &mut y, Par::Rayon)),
        extra: vec![],
        companions: vec![sgemm_companion(rows, c, c)],
    })
}

/// FlexiCubes inference extraction of a sphere (radius 0.35) sdf: `N` on a dense `N^3` grid, or
/// `sparseN` on the voxels within 2 cells of the surface (a TRELLIS-style shell, evaluated dilated). The
/// reported work counts 40 flops per (dual vertex, edge) pair (interpolation, averaging and L_dev).
/// Dense runs report the sphere's area and volume errors; a shell's unowned inner corners default to
/// outside, so a sparse run also extracts an inner (inward-facing) shell, as TRELLIS does before its
/// invisible-face removal, and reports only `watertight` and its voxel count.
fn prepare_flexicubes(size: &str) -> Result<Prepared, String> {
    use rigel::flexicubes::{extract_dense, extract_sparse, surface_stats, DenseFields, SparseVoxels};
    use rigel::tensor::{no_grad, Tensor};
    let sparse = size.starts_with("sparse");
    let res = dims(size.trim_start_matches("sparse"), |d| (d.len() == 1).then(|| d.to_vec()))?[0];
    if res > 1024 {
        return Err(format!("flexicubes resolution {res} is above 1024"));
    }
    let radius = 0.35f64;
    let sdf_at = |v: [usize; 3]| {
        let p = v.map(|c| c as f64 / res as f64 - 0.5);
        ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - radius) as f32
    };
    let mut extra = Vec::new();
    let mut extract: Box<dyn FnMut() -> rigel::flexicubes::FlexiMesh> = if sparse {
        let band = 2.0 / res as f32;
        let (mut coords, mut features) = (Vec::new(), Vec::new());
        for x in 0..res {
            for y in 0..res {
                for z in 0..res {
                    let corners: Vec<f32> =
                        (0..8).map(|k| sdf_at([x + (k & 1), y + (k >> 1 & 1), z + (k >> 2 & 1)])).collect();
                    if corners.iter().any(|s| s.abs() <= band) {
                        coords.push([x as i32, y as i32, z as i32]);
                        features.extend(corners);
                        features.extend(std::iter::repeat_n(0.0, 45));
                    }
                }
            }
        }
        let features = Tensor::from_vec(features, &[coords.len(), 53]).map_err(|e| e.to_string())?;
        extra.push(("voxels", coords.len().into()));
        let voxels = SparseVoxels { res, coords, features, color_channels: 0, sdf_bias: 0.0 };
        Box::new(move || no_grad(|| extract_sparse(&voxels, false)).expect("valid sparse voxels").mesh)
    } else {
        let n = res + 1;
        let mut values = Vec::with_capacity(n * n * n);
        for x in 0..n {
            for y in 0..n {
                for z in 0..n {
                    values.push(sdf_at([x, y, z]));
                }
            }
        }
        let sdf = Tensor::from_vec(values, &[n * n * n]).map_err(|e| e.to_string())?;
        let fields = DenseFields { res, sdf, deform: None, weights: None, color: None };
        Box::new(move || no_grad(|| extract_dense(&fields, false)).expect("valid dense grid"))
    };
    let mesh = extract();
    let stats = surface_stats(&mesh.positions(), &mesh.faces);
    let area = 4.0 * std::f64::consts::PI * radius * radius;
    let volume = area * radius / 3.0;
    extra.push(("watertight", stats.watertight.into()));
    if !sparse {
        extra.push(("area_rel_err", ((stats.area - area).abs() / area).into()));
        extra.push(("volume_rel_err", ((stats.volume - volume).abs() / volume).into()));
    }
    extra.push(("faces", mesh.faces.len().into()));
    Ok(Prepared {
        shape: if sparse { format!("sparse{res}^3") } else { format!("{res}^3") },
        flops: 40.0 * mesh.l_dev.numel() as f64,
        run: Box::new(move || drop(extract())),
        extra,
        companions: vec![],
    })
}

/// The FMA ceiling ([`rigel_kernels::peak`]): `M` million iterations of the probe on every pool thread
/// at once, so the rate is the ceiling of the whole thread count.
fn prepare_fma_peak(size: &str) -> Result<Prepared, String> {
    use rigel_kernels::peak::fma_peak;
    let millions = dims(size, |d| (d.len() == 1).then(|| d.to_vec()))?[0];
    let iterations =
        millions.checked_mul(1_000_000).ok_or_else(|| format!("fma-peak size {size} is too large"))?;
    let per_probe = 2.0 * fma_peak(0).len() as f64 * iterations as f64;
    Ok(Prepared {
        shape: format!("{millions}M"),
        flops: per_probe * rayon::current_num_threads() as f64,
        run: Box::new(move || drop(std::hint::black_box(rayon::broadcast(|_| fma_peak(iterations))))),
        extra: vec![],
        companions: vec![],
    })
}

/// One `PX x PX` view (a Hammersley camera, as multiview lifting renders) of the largest shared asset or
/// of a 50,244-triangle UV sphere, into reused images. Its work unit is the output pixel, so `gflops`
/// reads as gigapixels per second; `triangles` and `covered` (pixels on the surface, when the mask is
/// filled) come with it.
fn prepare_render(size: &str) -> Result<Prepared, String> {
    use rigel::render::{hammersley_cameras, ImageSet, RenderMesh, RenderOptions, Renderer};
    let (size, images) = match size.split_once(':') {
        None => (size, ImageSet::ALL),
        Some((size, names)) => {
            let mut images = ImageSet::NONE;
            for name in names.split('+') {
                *match name {
                    "color" => &mut images.color,
                    "normal" => &mut images.normal,
                    "depth" => &mut images.depth,
                    "mask" => &mut images.mask,
                    "triangle" => &mut images.triangle,
                    "barycentric" => &mut images.barycentric,
                    _ => return Err(format!("render image {name:?} is not one of color, normal, depth, mask, triangle, barycentric")),
                } = true;
            }
            (size, images)
        }
    };
    let sphere = size.starts_with("sphere");
    let px = dims(size.trim_start_matches("sphere"), |d| (d.len() == 1).then(|| d.to_vec()))?[0];
    let px = u32::try_from(px).map_err(|_| format!("render size {px} is too large"))?;
    let (positions, triangles, label) = if sphere {
        let (positions, triangles) = rigel::geometry::uv_sphere(glam::Vec3::ZERO, 0.45, 160, 158);
        (positions, triangles, "sphere".to_string())
    } else {
        let path = rigged_data().join(format!("{LARGEST_ASSET}.glb"));
        let mut asset = rigel::asset::load(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        asset.normalize();
        (asset.mesh.positions, asset.mesh.triangles, LARGEST_ASSET.to_string())
    };
    let triangle_count = triangles.len();
    let camera = hammersley_cameras(4, glam::Vec2::new(0.3, 0.6), px).map_err(|e| e.to_string())?.remove(1);
    let options = RenderOptions { images, ..RenderOptions::default() };
    // The mesh lives as long as the process, so the timed closures can share it and its prepared form.
    let mesh =
        RenderMesh { positions: positions.leak(), triangles: triangles.leak(), normals: None, colors: None };
    let prepared = mesh.prepare().map_err(|e| e.to_string())?;
    let mut renderer = Renderer::default();
    let covered = renderer.render(&prepared, &camera, &options).map_err(|e| e.to_string())?.coverage();
    let extra = vec![("triangles", triangle_count.into()), ("covered", covered.into())];
    // A view's cost is the timed run; the once-per-mesh preparation is timed beside it (`prepare_ms`).
    let prepare = Companion {
        name: "prepare",
        flops: 0.0,
        run: Box::new(move || drop(mesh.prepare().expect("benchmark meshes are valid"))),
    };
    Ok(Prepared {
        shape: format!("{label}:{px}x{px}"),
        flops: px as f64 * px as f64,
        // The timed run renders only (counting coverage is not part of a view's cost).
        run: Box::new(move || {
            renderer.render(&prepared, &camera, &options).expect("benchmark meshes render");
        }),
        extra,
        companions: vec![prepare],
    })
}

/// An elementwise op of a training step on `[R, C]` (default `[16384, 1024]`): the forward through the
/// tensor API (a fresh output each run, as in a step) and, as the `backward` companion, its backward as
/// the autograd node computes it (add_bias: the bias gradient, a sum over rows; gelu: the tanh form's
/// derivative from the saved input; softmax: from the saved output; layer_norm: dx, dgamma and dbeta;
/// transpose: the transposing copy of the gradient back; sum_last: the gradient broadcast over rows;
/// bias_gelu: add_bias then gelu fused in one pass, its backward dz and the bias gradient).
/// Outputs come from the buffer pool as the tensor layer's do. The work unit is the byte moved (each
/// input read and each output written once), so rates read GB/s.
fn prepare_elementwise(size: &str) -> Result<Prepared, String> {
    use rigel::tensor::Tensor;
    use rigel_kernels::elementwise::{bias_unary_backward, unary_backward, Unary};
    use rigel_kernels::norm::{layer_norm_backward, layer_norm_forward};
    use rigel_kernels::pool;
    use rigel_kernels::softmax::softmax_backward_rows;
    use std::hint::black_box;
    let (op, shape) = size.split_once(':').unwrap_or((size, "16384x1024"));
    let d = dims(shape, |d| (d.len() == 2).then(|| d.to_vec()))?;
    let (rows, cols) = (d[0], d[1]);
    let n = rows * cols;
    let tensor = |shape: &[usize], seed| {
        Tensor::from_vec(inputs(shape.iter().product(), seed), shape).expect("values fit the shape")
    };
    let (x, g) = (tensor(&[rows, cols], 21), tensor(&[rows, cols], 22));
    let (xv, gv) = (x.to_vec(), g.to_vec());
    let bytes = |arrays: usize| (arrays * n * 4) as f64;
    type Run = Box<dyn FnMut()>;
    let (forward, backward, forward_bytes, backward_bytes): (Run, Run, f64, f64) = match op {
        "add_bias" => {
            let bias = tensor(&[cols], 23);
            (
                Box::new(move || drop(black_box(x.add(&bias).expect("shapes broadcast")))),
                Box::new(move || drop(black_box(g.sum(0, false).expect("axis 0 exists")))),
                bytes(2),
                bytes(1),
            )
        }
        "gelu" => (
            Box::new(move || drop(black_box(x.gelu_tanh()))),
            Box::new(move || {
                let mut dx = pool::take(n);
                unary_backward(Unary::GeluTanh, &xv, &gv, &mut dx, Par::Rayon);
                pool::give(black_box(dx));
            }),
            bytes(2),
            bytes(3),
        ),
        "softmax" => {
            let y = x.softmax(-1).map_err(|e| e.to_string())?.to_vec();
            (
                Box::new(move || drop(black_box(x.softmax(-1).expect("axis -1 exists")))),
                Box::new(move || {
                    let mut dx = pool::take(n);
                    softmax_backward_rows(&y, &gv, &mut dx, cols, false);
                    pool::give(black_box(dx));
                }),
                bytes(2),
                bytes(3),
            )
        }
        "layer_norm" => {
            let (gamma, beta) = (tensor(&[cols], 24), tensor(&[cols], 25));
            let gamma_values = gamma.to_vec();
            let (mut y, mut mean, mut rstd) = (vec![0.0; n], vec![0.0; rows], vec![0.0; rows]);
            let (gs, bs) = (Some(&gamma_values[..]), Some(&beta.to_vec()[..]));
            layer_norm_forward(&xv, cols, gs, bs, 1e-5, &mut y, &mut mean, &mut rstd);
            (
                Box::new(move || {
                    drop(black_box(x.layer_norm(Some(&gamma), Some(&beta), 1e-5).expect("affine of C")))
                }),
                Box::new(move || {
                    let (mut dx, mut dgamma, mut dbeta) = (pool::take(n), vec![0.0; cols], vec![0.0; cols]);
                    let gamma = Some(&gamma_values[..]);
                    let (dg, db) = (Some(&mut dgamma[..]), Some(&mut dbeta[..]));
                    layer_norm_backward(&xv, &gv, cols, gamma, &mean, &rstd, &mut dx, dg, db);
                    pool::give(black_box(dx));
                    black_box((dgamma, dbeta));
                }),
                bytes(2),
                bytes(3),
            )
        }
        "transpose" => {
            let g = tensor(&[cols, rows], 22);
            (
                Box::new(move || drop(black_box(x.t().expect("rank 2").contiguous()))),
                Box::new(move || drop(black_box(g.t().expect("rank 2").contiguous()))),
                bytes(2),
                bytes(2),
            )
        }
        "sum_last" => {
            let g = tensor(&[rows, 1], 22);
            (
                Box::new(move || drop(black_box(x.sum(-1, true).expect("axis -1 exists")))),
                Box::new(move || drop(black_box(g.expand(&[rows, cols]).expect("broadcasts").contiguous()))),
                bytes(1),
                bytes(1),
            )
        }
        "bias_gelu" => {
            let bias = tensor(&[cols], 23);
            let bias_values = bias.to_vec();
            (
                Box::new(move || {
                    drop(black_box(x.add_bias_unary(&bias, Unary::GeluTanh).expect("bias of C")))
                }),
                Box::new(move || {
                    let mut dz = pool::take(n);
                    bias_unary_backward(Unary::GeluTanh, &xv, &bias_values, &[], &gv, &mut dz, Par::Rayon);
                    let dz = Tensor::from_vec(dz, &[rows, cols]).expect("values fit the shape");
                    drop(black_box(dz.sum(0, false).expect("axis 0 exists")));
                }),
                bytes(2),
                bytes(4),
            )
        }
        _ => {
            return Err(format!(
            "elementwise op {op:?} is not one of add_bias, gelu, softmax, layer_norm, transpose, sum_last, \
                 bias_gelu"
        ))
        }
    };
    Ok(Prepared {
        shape: format!("{op}:{rows}x{cols}"),
        flops: forward_bytes,
        run: forward,
        extra: vec![],
        companions: vec![Companion { name: "backward", flops: backward_bytes, run: backward }],
    })
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// The shared rigged assets: `../shared` beside the repository (CI), or two levels up from a worktree.
fn rigged_data() -> std::path::PathBuf {
    let beside = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/rigged"));
    let above = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/rigged"));
    if beside.is_dir() { beside } else { above }.to_path_buf()
}
/// The largest shared rigged asset (26.8k triangles), which the render benchmark draws.
const LARGEST_ASSET: &str = "mpfb/mpfb_game_engine_female_child_averagemuscle_averageweight";
/// The asset sparse-conv uses when the size names none.
const DEFAULT_SPARSE_ASSET: &str = "0ad/skeletal__animal_lion";

/// The plain `m x k` by `k x n` SGEMM yardstick of the convolution benchmarks (as a companion run).
fn sgemm_companion(m: usize, n: usize, k: usize) -> Companion {
    let (a, b, mut c) = (inputs(m * k, 11), inputs(k * n, 12), vec![0.0f32; m * n]);
    Companion {
        name: "sgemm",
        flops: 2.0 * (m * n * k) as f64,
        run: Box::new(move || {
            let (a, b) = (MatRef::row_major(&a, m, k), MatRef::row_major(&b, k, n));
            sgemm(Accum::Replace, a, b, MatMut::row_major(&mut c, m, n), Par::Rayon)
        }),
    }
}

/// Submanifold k = 3 convolution, C -> C, on a rigged asset's 64^3 surface voxels: the forward pass,
/// timed in the same rounds as the kernel-map build, the two backward products (`backward_input`: dX,
/// `backward_weight`: dW, each as many flops as the forward) and a plain SGEMM of the same total flops
/// (`pairs x C x C`, every neighbour pair one dense row); reports the voxel and pair counts.
fn prepare_sparse_conv(size: &str) -> Result<Prepared, String> {
    use rigel::sparse::conv::{input_grad, weight_grad};
    use rigel::sparse::KernelMap;
    let (asset_id, channels) = match size.rsplit_once(':') {
        Some((id, c)) => (id, c),
        None => (DEFAULT_SPARSE_ASSET, size),
    };
    let c = dims(channels, |d| (d.len() == 1).then(|| d.to_vec()))?[0];
    let path = rigged_data().join(format!("{asset_id}.glb"));
    let mut asset = rigel::asset::load(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    asset.normalize();
    let voxels = rigel::geometry::voxel::voxelize_surface(&asset.mesh.positions, &asset.mesh.triangles, 64)
        .map_err(|e| format!("{asset_id}: {e}"))?;
    let coords: Vec<[i32; 4]> = voxels.iter().map(|v| [0, v[0] as i32, v[1] as i32, v[2] as i32]).collect();
    let n = coords.len();
    let (xv, wv, gv) = (inputs(n * c, 13), inputs(27 * c * c, 14), inputs(n * c, 15));
    let dy = gv.clone();
    let feats = rigel::tensor::Tensor::from_vec(xv.clone(), &[n, c]).map_err(|e| e.to_string())?;
    let weight = rigel::tensor::Tensor::from_vec(wv.clone(), &[27, c, c]).map_err(|e| e.to_string())?;
    let x = rigel::sparse::SparseTensor::new(coords, feats, 1).map_err(|e| e.to_string())?;
    let map = x.coord_set().kernel_map(3).map_err(|e| e.to_string())?;
    let pairs = map.total_pairs(n);
    let flops = 2.0 * (pairs * c * c) as f64;
    let set = x.coord_set().clone();
    let build = Companion {
        name: "kernel_map_build",
        flops: 0.0,
        run: Box::new(move || drop(KernelMap::build(&set, 3).expect("kernel 3 is valid"))),
    };
    let dx_map = map.clone();
    let backward_input = Companion {
        name: "backward_input",
        flops,
        run: Box::new(move || drop(input_grad(&dx_map, &wv, c, c, &dy))),
    };
    let backward_weight = Companion {
        name: "backward_weight",
        flops,
        run: Box::new(move || drop(weight_grad(&map, &xv, c, &gv, c))),
    };
    Ok(Prepared {
        shape: format!("{asset_id}@64^3:N{n}:C{c}->{c}:k3"),
        flops,
        run: Box::new(move || {
            rigel::sparse::submanifold_conv(&x, &weight, None).expect("benchmark shapes are valid");
        }),
        extra: vec![("voxels", n.into()), ("pairs", pairs.into())],
        companions: vec![build, backward_input, backward_weight, sgemm_companion(pairs, c, c)],
    })
}

/// Dense kernel-3 padding-1 convolution of a `R^3 x C` channels-last grid, C -> C: the forward pass,
/// timed in the same rounds as a forward + backward step (`train_step`, dX and dW: three times the
/// flops) and a plain SGEMM of the same flops (`27 R^3 x C x C`).
fn prepare_conv3d(size: &str) -> Result<Prepared, String> {
    use rigel::sparse::dense::conv3d;
    let d = dims(size, |d| match d {
        [r] => Some(vec![*r, 32]),
        [r, c] => Some(vec![*r, *c]),
        _ => None,
    })?;
    let (r, c) = (d[0], d[1]);
    let x = rigel::tensor::Tensor::from_vec(inputs(r * r * r * c, 15), &[1, r, r, r, c])
        .map_err(|e| e.to_string())?;
    let weight =
        rigel::tensor::Tensor::from_vec(inputs(27 * c * c, 16), &[27, c, c]).map_err(|e| e.to_string())?;
    let flops = 2.0 * (27 * r * r * r * c * c) as f64;
    let (x_leaf, w_leaf) = (x.requires_grad(), weight.requires_grad());
    let train_step = Companion {
        name: "train_step",
        flops: 3.0 * flops,
        run: Box::new(move || {
            let y = conv3d(&x_leaf, &w_leaf, None).expect("benchmark shapes are valid");
            y.sum_all().backward().expect("a scalar loss");
        }),
    };
    Ok(Prepared {
        shape: format!("{r}^3:C{c}->{c}:k3"),
        flops,
        run: Box::new(move || drop(conv3d(&x, &weight, None).expect("benchmark shapes are valid"))),
        extra: vec![],
        companions: vec![train_step, sgemm_companion(27 * r * r * r, c, c)],
    })
}

/// CPU time consumed so far by all threads of this process (Linux `/proc`), `None` elsewhere. On a shared
/// machine it excludes the time other processes held the cores, unlike the wall clock.
fn process_cpu_time() -> Option<Duration> {
    let mut total = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        total += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(Duration::from_nanos(total))
}

/// Median wall time and median CPU time of the timed runs, and the median wall time of each companion.
struct Timing {
    wall: Duration,
    cpu: Option<Duration>,
    companions: Vec<Duration>,
}

fn median(mut v: Vec<Duration>) -> Option<Duration> {
    v.sort();
    v.get(v.len() / 2).copied()
}

/// Runs `prepared` until warm (at least one run and 0.2 s), then `repeats` timed rounds of the main run
/// followed by each companion.
fn measure(prepared: &mut Prepared, repeats: usize) -> Timing {
    let warm_start = Instant::now();
    while {
        (prepared.run)();
        prepared.companions.iter_mut().for_each(|c| (c.run)());
        warm_start.elapsed() < Duration::from_millis(200)
    } {}
    let (mut walls, mut cpus) = (Vec::new(), Vec::new());
    let mut companion_walls = vec![Vec::new(); prepared.companions.len()];
    for _ in 0..repeats.max(1) {
        let (start, cpu_start) = (Instant::now(), process_cpu_time());
        (prepared.run)();
        walls.push(start.elapsed());
        if let (Some(before), Some(after)) = (cpu_start, process_cpu_time()) {
            cpus.push(after.saturating_sub(before));
        }
        for (companion, times) in prepared.companions.iter_mut().zip(&mut companion_walls) {
            let start = Instant::now();
            (companion.run)();
            times.push(start.elapsed());
        }
    }
    let complete = cpus.len() == walls.len();
    // Runs shorter than the scheduler's accounting granularity can read as zero CPU time: no figure then.
    let cpu = median(cpus).filter(|c| complete && !c.is_zero());
    let companions = companion_walls.into_iter().map(|t| median(t).expect("at least one run")).collect();
    Timing { wall: median(walls).expect("at least one run"), cpu, companions }
}

/// Report fields of the companion runs: times, rates, and rates relative to the `sgemm` companion (whose
/// rate also becomes the main run's `sgemm_gflops`).
fn companion_fields(prepared: &Prepared, timing: &Timing) -> Vec<(String, serde_json::Value)> {
    let rates: Vec<f64> = prepared
        .companions
        .iter()
        .zip(&timing.companions)
        .map(|(c, t)| c.flops / t.as_secs_f64() / 1e9)
        .collect();
    let sgemm = prepared.companions.iter().position(|c| c.name == "sgemm").map(|i| rates[i]);
    let mut fields = Vec::new();
    for ((companion, time), rate) in prepared.companions.iter().zip(&timing.companions).zip(&rates) {
        if companion.name == "sgemm" {
            fields.push(("sgemm_gflops".to_string(), (*rate).into()));
            continue;
        }
        fields.push((format!("{}_ms", companion.name), (time.as_secs_f64() * 1e3).into()));
        if companion.flops > 0.0 {
            fields.push((format!("{}_gflops", companion.name), (*rate).into()));
            if let Some(sgemm) = sgemm {
                fields.push((format!("{}_ratio_to_sgemm", companion.name), (rate / sgemm).into()));
            }
        }
    }
    fields
}

/// The benchmark with its own loop (see the module doc).
const TRAIN_STEP: &str = "train-step";

/// `rigel bench train-step`: two warm-up steps, then `repeats` timed steps per size on a fixed batch.
fn run_train_step(args: &Args) -> CliResult {
    use rigel::models::gpt_bench::{Batch, GptConfig, StepTimes, TrainStep};
    let sizes: Vec<String> =
        if args.size.is_empty() { vec!["gpt".into(), "gpt-cross".into()] } else { args.size.clone() };
    let threads = rayon::current_num_threads();
    let isa = isa::active().name();
    if !args.json {
        println!("{TRAIN_STEP} ({isa}, {threads} thread{})", if threads == 1 { "" } else { "s" });
    }
    for size in &sizes {
        let config = match size.as_str() {
            "gpt" => GptConfig::gpt(),
            "gpt-cross" => GptConfig::gpt_cross(),
            other => return Err(format!("unknown {TRAIN_STEP} size {other:?}; known: gpt, gpt-cross").into()),
        };
        let mut step = TrainStep::new(&config, 0).map_err(|e| e.to_string())?;
        let batch = Batch::synthetic(&config, 1);
        let mut times: Vec<StepTimes> = Vec::new();
        let mut loss = f32::NAN;
        for round in 0..2 + args.repeats.max(1) {
            let (l, t) = step.run(&batch).map_err(|e| e.to_string())?;
            if round >= 2 {
                loss = l;
                times.push(t);
            }
        }
        let ms = |phase: fn(&StepTimes) -> Duration| {
            median(times.iter().map(phase).collect()).expect("timed steps").as_secs_f64() * 1e3
        };
        let median_ms = ms(|t| t.forward + t.backward + t.optimizer);
        let (forward_ms, backward_ms, optimizer_ms) =
            (ms(|t| t.forward), ms(|t| t.backward), ms(|t| t.optimizer));
        // Forward GEMM and attention flops, backward counted as twice them.
        let gflops = 3.0 * config.forward_flops() / median_ms / 1e6;
        if args.json {
            let report = serde_json::json!({
                "name": TRAIN_STEP,
                "size": size,
                "threads": threads,
                "median_ms": median_ms,
                "forward_ms": forward_ms,
                "backward_ms": backward_ms,
                "optimizer_ms": optimizer_ms,
                "gflops": gflops,
                "loss": loss,
                "isa": isa,
            });
            println!("{report}");
        } else {
            println!(
                "  {size:<10} {median_ms:>9.2} ms (forward {forward_ms:.2}, backward {backward_ms:.2}, \
                 optimizer {optimizer_ms:.2}) {gflops:>7.1} GFLOP/s"
            );
        }
    }
    Ok(())
}

pub fn run(args: Args) -> CliResult {
    if args.kernel == TRAIN_STEP {
        return run_train_step(&args);
    }
    let kernel = KERNELS.iter().find(|k| k.name == args.kernel).ok_or_else(|| {
        let names: Vec<&str> = KERNELS.iter().map(|k| k.name).chain([TRAIN_STEP]).collect();
        format!("unknown benchmark kernel {:?}; known: {}", args.kernel, names.join(", "))
    })?;
    let sizes: Vec<String> = if args.size.is_empty() {
        kernel.default_sizes.iter().map(|s| s.to_string()).collect()
    } else {
        args.size.clone()
    };
    let prepared: Vec<Prepared> = sizes.iter().map(|s| (kernel.prepare)(s)).collect::<Result<_, _>>()?;
    let threads = rayon::current_num_threads();
    let isa = isa::active().name();
    if !args.json {
        outln!("{} ({isa}, {threads} thread{})", kernel.name, if threads == 1 { "" } else { "s" })?;
    }
    for mut p in prepared {
        let timing = measure(&mut p, args.repeats);
        let median_ms = timing.wall.as_secs_f64() * 1e3;
        let gflops = p.flops / timing.wall.as_secs_f64() / 1e9;
        // Throughput per busy thread from CPU time: what the kernel achieves while it holds a core.
        let gflops_per_cpu_s = timing.cpu.map(|cpu| p.flops / cpu.as_secs_f64() / 1e9);
        let mut extra: Vec<(String, serde_json::Value)> =
            p.extra.iter().map(|(k, v)| (k.to_string(), v.clone())).collect();
        extra.extend(companion_fields(&p, &timing));
        // A benchmark that measured a plain-SGEMM yardstick also reports its own speed relative to it.
        if let Some(sgemm) = extra.iter().find(|(k, _)| k == "sgemm_gflops").and_then(|(_, v)| v.as_f64()) {
            extra.push(("ratio_to_sgemm".to_string(), (gflops / sgemm).into()));
        }
        if args.json {
            let mut report = serde_json::json!({
                "name": kernel.name,
                "shape": p.shape,
                "threads": threads,
                "median_ms": median_ms,
                "gflops": gflops,
                "cpu_ms": timing.cpu.map(|c| c.as_secs_f64() * 1e3),
                "gflops_per_cpu_s": gflops_per_cpu_s,
                "isa": isa,
            });
            for (key, value) in &extra {
                report[key.as_str()] = value.clone();
            }
            outln!("{report}")?;
        } else {
            let extra: Vec<String> = extra.iter().map(|(k, v)| format!("{k}={v}")).collect();
            let (unit, scale) = kernel.rate;
            let per_core =
                gflops_per_cpu_s.map_or(String::new(), |g| format!(" ({:.1} per CPU-second)", g * scale));
            outln!(
                "  {:<24} {median_ms:>10.3} ms {:>9.1} {unit}{per_core}  {}",
                p.shape,
                gflops * scale,
                extra.join(" ")
            )?;
        }
    }
    Ok(())
}
