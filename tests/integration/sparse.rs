//! Sparse voxels on real data: a rigged asset voxelised at 64^3 through convolution, down/up-sampling,
//! subdivision and windowed attention, and the `sparse-conv` / `conv3d` benchmarks' JSON reports.

use std::sync::Arc;

use crate::cli::rigel;
use rigel::rng::Rng;
use rigel::sparse::{self, SparseConv3d, SparseTensor};
use rigel::tensor::Tensor;

/// The 64^3 surface voxels of a real asset as one batch item.
fn asset_voxels(id: &str) -> Vec<[i32; 4]> {
    let mut asset = rigel::asset::load(crate::rigged_data_dir().join(format!("{id}.glb"))).unwrap();
    asset.normalize();
    let voxels =
        rigel::geometry::voxel::voxelize_surface(&asset.mesh.positions, &asset.mesh.triangles, 64).unwrap();
    voxels.iter().map(|v| [0, v[0] as i32, v[1] as i32, v[2] as i32]).collect()
}

#[test]
fn real_asset_through_a_sparse_encoder_stage() {
    let coords = asset_voxels("0ad/skeletal__Croc");
    assert!(coords.len() > 1000, "{} voxels", coords.len());
    let mut rng = Rng::new(1);
    let vb = rigel::nn::VarBuilder::seeded(1);
    let c = 8;
    let x = SparseTensor::new(coords.clone(), Tensor::randn(&[coords.len(), c], 1.0, &mut rng), 1).unwrap();
    let convs: Vec<SparseConv3d> = (0..3).map(|i| SparseConv3d::new(&vb.pp(i), c, c, 3).unwrap()).collect();

    // Real-data values: the convolution at sampled voxels against a direct neighbour sum.
    let y = convs[0].forward(&x).unwrap();
    let (xv, yv, wv) = (x.feats().to_vec(), y.feats().to_vec(), convs[0].weight.get().to_vec());
    let bv = convs[0].bias.as_ref().unwrap().get().to_vec();
    let hash = x.coord_set().hash();
    for row in (0..coords.len()).step_by(97) {
        let p = coords[row];
        let mut want: Vec<f64> = bv.iter().map(|&b| b as f64).collect();
        for o in 0..27 {
            let q = [p[0], p[1] + o / 9 - 1, p[2] + o / 3 % 3 - 1, p[3] + o % 3 - 1];
            if let Some(src) = hash.get(q) {
                for i in 0..c {
                    for (j, w) in want.iter_mut().enumerate() {
                        *w += xv[src as usize * c + i] as f64 * wv[(o as usize * c + i) * c + j] as f64;
                    }
                }
            }
        }
        for (j, w) in want.iter().enumerate() {
            assert!((yv[row * c + j] as f64 - w).abs() < 1e-4 * (1.0 + w.abs()), "voxel {p:?} channel {j}");
        }
    }

    // A stage: conv, conv, downsample, conv, upsample, attention; one kernel map per resolution.
    let h = convs[1].forward(&y.map_feats(|f| Ok(f.silu())).unwrap()).unwrap();
    assert_eq!(x.coord_set().kernel_map_builds(), 1);
    let coarse = sparse::downsample(&h, 2).unwrap();
    assert!(coarse.len() < coords.len() && coarse.coords().windows(2).all(|w| w[0] < w[1]));
    let coarse = convs[2].forward(&coarse).unwrap();
    let up = sparse::upsample(&coarse).unwrap();
    assert!(Arc::ptr_eq(up.coord_set(), x.coord_set()));
    let attn = rigel::nn::MultiHeadAttention::self_attention(&vb.pp("attn"), c, 2, false).unwrap();
    let out = sparse::windowed_self_attention(&attn, &up, 8, sparse::swin_shift(1, 8)).unwrap();
    out.feats().mul(out.feats()).unwrap().mean_all().backward().unwrap();
    for conv in &convs {
        let g = conv.weight.grad().unwrap().to_vec();
        assert!(g.iter().all(|v| v.is_finite()) && g.iter().any(|&v| v != 0.0));
    }

    // Subdivide to 128^3 and pool back: the coordinates return exactly.
    let fine = sparse::subdivide(&x).unwrap();
    assert_eq!(fine.len(), 8 * coords.len());
    assert_eq!(sparse::downsample(&fine, 2).unwrap().coords(), x.coords());
}

#[test]
fn sparse_and_dense_conv_benchmarks_report_json() {
    for (kernel, size, shape_part) in
        [("sparse-conv", "0ad/skeletal__Croc:4", "C4->4"), ("conv3d", "8x4", "8^3:C4->4")]
    {
        let lines = crate::bench::bench_json(kernel, size, 1);
        assert_eq!(lines.len(), 1, "{lines:?}");
        let line = &lines[0];
        assert_eq!(line["name"], kernel);
        assert!(line["shape"].as_str().unwrap().contains(shape_part), "{line}");
        assert_eq!(line["threads"], 1);
        for key in ["median_ms", "gflops", "sgemm_gflops", "ratio_to_sgemm"] {
            assert!(line[key].as_f64().unwrap() > 0.0, "{key} in {line}");
        }
        if kernel == "sparse-conv" {
            assert!(line["voxels"].as_u64().unwrap() > 1000);
        }
    }
    let out = rigel().args(["bench", "sparse-conv", "--size", "no/such_asset:8"]).output().unwrap();
    assert!(!out.status.success());
}
