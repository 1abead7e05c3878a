//! Gradient checks (the tensor layer's op harness) and identities for the sparse ops.

use std::sync::Arc;

use super::*;
use crate::rng::Rng;
use crate::tensor::harness::{InputSpec, OpCase, RefArray};
use crate::tensor::Tensor;

/// Random voxels of a `res^3` grid per item, each present with probability `density`, in x-major order.
fn random_coords(rng: &mut Rng, batch: usize, res: i32, density: f32) -> Vec<Coord> {
    let mut coords = Vec::new();
    for b in 0..batch as i32 {
        for x in 0..res {
            for y in 0..res {
                for z in 0..res {
                    if rng.uniform() < density {
                        coords.push([b, x, y, z]);
                    }
                }
            }
        }
    }
    coords
}

/// Dense f64 convolution with zero padding: scatter the rows into a `[B, R, R, R, C_in]` grid, convolve
/// every site, and read the result back at the active sites.
fn dense_reference_conv(
    coords: &[Coord],
    res: usize,
    kernel: usize,
    x: &RefArray,
    w: &RefArray,
    b: Option<&RefArray>,
) -> RefArray {
    let (c_in, c_out) = (w.shape[1], w.shape[2]);
    let batch = coords.iter().map(|c| c[0] as usize + 1).max().unwrap_or(0);
    let site = |b: usize, p: [usize; 3]| ((b * res + p[0]) * res + p[1]) * res + p[2];
    let mut grid = vec![0.0f64; batch * res * res * res * c_in];
    for (row, c) in coords.iter().enumerate() {
        let s = site(c[0] as usize, [c[1] as usize, c[2] as usize, c[3] as usize]);
        grid[s * c_in..][..c_in].copy_from_slice(&x.data[row * c_in..][..c_in]);
    }
    let r = (kernel / 2) as i64;
    let mut dense = vec![0.0f64; batch * res * res * res * c_out];
    for bi in 0..batch {
        for px in 0..res {
            for py in 0..res {
                for pz in 0..res {
                    let out = site(bi, [px, py, pz]);
                    for (o, (dx, dy, dz)) in (-r..=r)
                        .flat_map(|dx| (-r..=r).flat_map(move |dy| (-r..=r).map(move |dz| (dx, dy, dz))))
                        .enumerate()
                    {
                        let q = [px as i64 + dx, py as i64 + dy, pz as i64 + dz];
                        if q.iter().any(|&v| v < 0 || v >= res as i64) {
                            continue;
                        }
                        let input = site(bi, [q[0] as usize, q[1] as usize, q[2] as usize]);
                        for i in 0..c_in {
                            let xv = grid[input * c_in + i];
                            for j in 0..c_out {
                                dense[out * c_out + j] += xv * w.data[(o * c_in + i) * c_out + j];
                            }
                        }
                    }
                }
            }
        }
    }
    RefArray::from_fn(&[coords.len(), c_out], |idx| {
        let c = coords[idx[0]];
        let s = site(c[0] as usize, [c[1] as usize, c[2] as usize, c[3] as usize]);
        dense[s * c_out + idx[1]] + b.map_or(0.0, |b| b.data[idx[1]])
    })
}

#[test]
fn submanifold_conv_matches_dense_reference_with_gradients() {
    for (kernel, seed) in [(3usize, 1u64), (1, 2)] {
        let mut rng = Rng::new(seed);
        let (res, batch, c_in, c_out) = (5usize, 2usize, 3usize, 2usize);
        let coords = random_coords(&mut rng, batch, res as i32, 0.35);
        let set = Arc::new(SparseCoords::new(coords.clone(), batch).unwrap());
        let taps = kernel.pow(3);
        let case = OpCase::new(
            format!("submanifold_conv k={kernel}"),
            vec![
                InputSpec::new(&[coords.len(), c_in]),
                InputSpec::new(&[taps, c_in, c_out]),
                InputSpec::new(&[c_out]),
            ],
            |t| {
                let x = SparseTensor::from_shared(Arc::clone(&set), t[0].clone()).unwrap();
                let y = submanifold_conv(&x, &t[1], Some(&t[2])).unwrap();
                assert!(Arc::ptr_eq(y.coord_set(), &set), "output sites are the input sites");
                Ok(y.feats().clone())
            },
            |r| dense_reference_conv(&coords, res, kernel, &r[0], &r[1], Some(&r[2])),
        );
        case.check(seed);
    }
}

#[test]
fn submanifold_conv_is_thread_count_independent_and_caches_its_map() {
    let mut rng = Rng::new(9);
    let coords = random_coords(&mut rng, 2, 18, 0.4);
    let c = 16;
    let feats = Tensor::randn(&[coords.len(), c], 1.0, &mut rng);
    let weights: Vec<Tensor> = (0..3).map(|_| Tensor::randn(&[27, c, c], 0.1, &mut rng)).collect();
    let bias = Tensor::randn(&[c], 0.1, &mut rng);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let x0 = SparseTensor::new(coords.clone(), feats.clone().requires_grad(), 2).unwrap();
            let ws: Vec<Tensor> = weights.iter().map(|w| w.clone().requires_grad()).collect();
            let b = bias.clone().requires_grad();
            let mut x = x0.clone();
            for w in &ws {
                x = submanifold_conv(&x, w, Some(&b)).unwrap();
            }
            assert_eq!(
                x0.coord_set().kernel_map_builds(),
                1,
                "three layers on one coordinate set build one map"
            );
            x.feats().mul(x.feats()).unwrap().sum_all().backward().unwrap();
            let mut out = vec![x.feats().clone(), x0.feats().grad().unwrap(), b.grad().unwrap()];
            out.extend(ws.iter().map(|w| w.grad().unwrap()));
            out
        })
    };
    let (one, two) = (run(1), run(2));
    for (a, b) in one.iter().zip(&two) {
        assert!(a.bit_eq(b), "1 and 2 threads differ");
    }
}

#[test]
fn downsample_sorts_parents_and_upsample_restores_children() {
    let mut rng = Rng::new(4);
    let mut coords = random_coords(&mut rng, 2, 8, 0.3);
    // A z-major order: the downsample must still emit sorted parents.
    coords.sort_by_key(|c| (c[0], c[3], c[2], c[1]));
    let c = 3;
    let x = SparseTensor::new(coords.clone(), Tensor::randn(&[coords.len(), c], 1.0, &mut rng), 2).unwrap();
    let coarse = downsample(&x, 2).unwrap();
    assert!(coarse.coords().windows(2).all(|w| w[0] < w[1]), "parents sorted by (b, x, y, z)");
    let link = coarse.coord_set().downsample_link().unwrap();
    for (child, &p) in coords.iter().zip(&link.parent) {
        let parent = coarse.coords()[p as usize];
        assert_eq!(parent, [child[0], child[1] / 2, child[2] / 2, child[3] / 2]);
    }
    // Means: recompute in f64.
    let xv = x.feats().to_vec();
    let cv = coarse.feats().to_vec();
    for (p, row) in cv.chunks(c).enumerate() {
        let children: Vec<usize> = (0..coords.len()).filter(|&i| link.parent[i] as usize == p).collect();
        for (j, &got) in row.iter().enumerate() {
            let want = children.iter().map(|&i| xv[i * c + j] as f64).sum::<f64>() / children.len() as f64;
            assert!((got as f64 - want).abs() < 1e-6, "parent {p} channel {j}");
        }
    }
    let up = upsample(&coarse).unwrap();
    assert!(Arc::ptr_eq(up.coord_set(), x.coord_set()), "upsample returns to the original coordinate set");
    let uv = up.feats().to_vec();
    for (i, &p) in link.parent.iter().enumerate() {
        assert_eq!(&uv[i * c..][..c], &cv[p as usize * c..][..c]);
    }
    assert!(matches!(upsample(&x), Err(SparseError::NoDownsampleLink)));
}

#[test]
fn subdivide_then_downsample_is_the_identity() {
    let mut rng = Rng::new(6);
    let coords = random_coords(&mut rng, 2, 6, 0.3);
    let x = SparseTensor::new(coords.clone(), Tensor::randn(&[coords.len(), 4], 1.0, &mut rng), 2).unwrap();
    let fine = subdivide(&x).unwrap();
    assert_eq!(fine.len(), 8 * x.len());
    assert_eq!(
        fine.coords()[..8],
        [0, 1, 2, 3, 4, 5, 6, 7].map(|k| {
            let c = coords[0];
            [c[0], 2 * c[1] + (k >> 2), 2 * c[2] + ((k >> 1) & 1), 2 * c[3] + (k & 1)]
        })
    );
    let back = downsample(&fine, 2).unwrap();
    assert_eq!(back.coords(), x.coords());
    for (got, want) in back.feats().to_vec().iter().zip(x.feats().to_vec()) {
        assert!((got - want).abs() <= 1e-6 * want.abs(), "the mean of 8 copies: {got} vs {want}");
    }
    assert_eq!(back.layout(), x.layout());
}

#[test]
fn spatial_ops_pass_gradient_checks() {
    let mut rng = Rng::new(8);
    let coords = random_coords(&mut rng, 2, 4, 0.4);
    let set = Arc::new(SparseCoords::new(coords.clone(), 2).unwrap());
    let n = coords.len();
    let parent_of = |c: &Coord| [c[0], c[1] / 2, c[2] / 2, c[3] / 2];
    let mut parents: Vec<Coord> = coords.iter().map(parent_of).collect();
    parents.sort();
    parents.dedup();
    let down = OpCase::new(
        "sparse downsample",
        vec![InputSpec::new(&[n, 3])],
        |t| {
            Ok(downsample(&SparseTensor::from_shared(Arc::clone(&set), t[0].clone()).unwrap(), 2)
                .unwrap()
                .feats()
                .clone())
        },
        |r| {
            RefArray::from_fn(&[parents.len(), 3], |i| {
                let rows: Vec<usize> = (0..n).filter(|&k| parent_of(&coords[k]) == parents[i[0]]).collect();
                rows.iter().map(|&k| r[0].data[k * 3 + i[1]]).sum::<f64>() / rows.len() as f64
            })
        },
    );
    down.check(1);
    let coarse_set =
        downsample(&SparseTensor::from_shared(Arc::clone(&set), Tensor::zeros(&[n, 1])).unwrap(), 2).unwrap();
    let m = coarse_set.len();
    let up = OpCase::new(
        "sparse upsample",
        vec![InputSpec::new(&[m, 2])],
        |t| Ok(upsample(&coarse_set.with_feats(t[0].clone()).unwrap()).unwrap().feats().clone()),
        |r| {
            RefArray::from_fn(&[n, 2], |i| {
                let p = parents.binary_search(&parent_of(&coords[i[0]])).unwrap();
                r[0].data[p * 2 + i[1]]
            })
        },
    );
    up.check(2);
    let sub = OpCase::new(
        "sparse subdivide",
        vec![InputSpec::new(&[n, 2])],
        |t| {
            Ok(subdivide(&SparseTensor::from_shared(Arc::clone(&set), t[0].clone()).unwrap())
                .unwrap()
                .feats()
                .clone())
        },
        |r| RefArray::from_fn(&[8 * n, 2], |i| r[0].data[i[0] / 8 * 2 + i[1]]),
    );
    sub.check(3);
}

#[test]
fn sparse_norms_pass_gradient_checks() {
    let mut rng = Rng::new(10);
    // Item 1 is empty: its statistics must not touch the others.
    let mut coords = random_coords(&mut rng, 1, 4, 0.3);
    coords.extend(random_coords(&mut rng, 1, 4, 0.3).into_iter().map(|c| [2, c[1], c[2], c[3]]));
    let set = Arc::new(SparseCoords::new(coords.clone(), 3).unwrap());
    let layout = set.layout().to_vec();
    let (n, c, groups) = (coords.len(), 4usize, 2usize);
    let group_norm = OpCase::new(
        "sparse group norm",
        vec![InputSpec::new(&[n, c]), InputSpec::new(&[c]), InputSpec::new(&[c])],
        |t| {
            Ok(sparse_group_norm(
                &SparseTensor::from_shared(Arc::clone(&set), t[0].clone()).unwrap(),
                groups,
                Some(&t[1]),
                Some(&t[2]),
                1e-5,
            )
            .unwrap()
            .feats()
            .clone())
        },
        |r| {
            let item_of = |row: usize| layout.iter().position(|l| l.contains(&row)).unwrap();
            let per = c / groups;
            RefArray::from_fn(&[n, c], |i| {
                let (row, ch) = (i[0], i[1]);
                let (rows, g) = (layout[item_of(row)].clone(), ch / per);
                let vals: Vec<f64> = rows
                    .flat_map(|k| (g * per..(g + 1) * per).map(move |j| (k, j)))
                    .map(|(k, j)| r[0].data[k * c + j])
                    .collect();
                let mean = vals.iter().sum::<f64>() / vals.len() as f64;
                let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len() as f64;
                (r[0].data[row * c + ch] - mean) / (var + 1e-5).sqrt() * r[1].data[ch] + r[2].data[ch]
            })
        },
    );
    group_norm.check(4);
    let layer_norm = OpCase::new(
        "sparse layer norm",
        vec![InputSpec::new(&[n, c]), InputSpec::new(&[c]), InputSpec::new(&[c])],
        |t| {
            Ok(sparse_layer_norm(
                &SparseTensor::from_shared(Arc::clone(&set), t[0].clone()).unwrap(),
                Some(&t[1]),
                Some(&t[2]),
                1e-5,
            )
            .unwrap()
            .feats()
            .clone())
        },
        |r| {
            RefArray::from_fn(&[n, c], |i| {
                let row = &r[0].data[i[0] * c..][..c];
                let mean = row.iter().sum::<f64>() / c as f64;
                let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / c as f64;
                (row[i[1]] - mean) / (var + 1e-5).sqrt() * r[1].data[i[1]] + r[2].data[i[1]]
            })
        },
    );
    layer_norm.check(5);
}

/// f64 attention of row `i` over the rows `j` with `same(i, j)`, `[N, H, D]` inputs.
fn reference_masked_attention(
    q: &RefArray,
    k: &RefArray,
    v: &RefArray,
    same: impl Fn(usize, usize) -> bool,
) -> RefArray {
    let (n, h, d) = (q.shape[0], q.shape[1], q.shape[2]);
    let scale = 1.0 / (d as f64).sqrt();
    RefArray::from_fn(&[n, h, d], |idx| {
        let (i, head, e) = (idx[0], idx[1], idx[2]);
        let keys: Vec<usize> = (0..n).filter(|&j| same(i, j)).collect();
        let scores: Vec<f64> = keys
            .iter()
            .map(|&j| (0..d).map(|t| q.at(&[i, head, t]) * k.at(&[j, head, t])).sum::<f64>() * scale)
            .collect();
        let top = scores.iter().cloned().fold(f64::MIN, f64::max);
        let weights: Vec<f64> = scores.iter().map(|s| (s - top).exp()).collect();
        let total: f64 = weights.iter().sum();
        keys.iter().zip(&weights).map(|(&j, w)| w / total * v.at(&[j, head, e])).sum()
    })
}

#[test]
fn swin_windows_are_non_cyclic_batch_keyed_and_match_masked_attention() {
    let mut rng = Rng::new(12);
    // Two items with overlapping coordinates on a 12^3 grid: windows of 4, shifted by 2.
    let coords = random_coords(&mut rng, 2, 12, 0.012);
    let set = SparseCoords::new(coords.clone(), 2).unwrap();
    let (window, shift) = (4usize, swin_shift(1, 4));
    assert_eq!((swin_shift(0, 8), swin_shift(1, 8), swin_shift(2, 8)), (0, 4, 0));
    let partition = Partition::windows(&set, window, shift).unwrap();
    let key = |c: &Coord| [c[0], (c[1] + 2) / 4, (c[2] + 2) / 4, (c[3] + 2) / 4];
    for seg in partition.offsets.windows(2) {
        let rows = &partition.order[seg[0]..seg[1]];
        assert!(!rows.is_empty() && rows.len() <= window.pow(3));
        assert!(rows.iter().all(|&r| key(&coords[r]) == key(&coords[rows[0]])));
    }
    // Non-cyclic: x = 1 (window 0) and x = 11 (window 3) never share a window.
    let edge = SparseCoords::new(vec![[0, 1, 0, 0], [0, 11, 0, 0]], 1).unwrap();
    assert_eq!(Partition::windows(&edge, 4, 2).unwrap().offsets, vec![0, 1, 2]);
    let (n, h, d) = (coords.len(), 2, 3);
    let case = OpCase::new(
        "swin window attention",
        vec![InputSpec::new(&[n, h, d]), InputSpec::new(&[n, h, d]), InputSpec::new(&[n, h, d])],
        |t| Ok(partition.attention(&t[0], &t[1], &t[2]).unwrap()),
        |r| reference_masked_attention(&r[0], &r[1], &r[2], |i, j| key(&coords[i]) == key(&coords[j])),
    );
    case.check(7);
    let items = Partition::items(&set);
    let full = OpCase::new(
        "full per-item attention",
        vec![InputSpec::new(&[n, h, d]), InputSpec::new(&[n, h, d]), InputSpec::new(&[n, h, d])],
        |t| Ok(items.attention(&t[0], &t[1], &t[2]).unwrap()),
        |r| reference_masked_attention(&r[0], &r[1], &r[2], |i, j| coords[i][0] == coords[j][0]),
    );
    full.check(8);
}

#[test]
fn windowed_self_attention_layer_keeps_coordinates() {
    let mut rng = Rng::new(13);
    let coords = random_coords(&mut rng, 2, 16, 0.05);
    let x = SparseTensor::new(coords.clone(), Tensor::randn(&[coords.len(), 8], 1.0, &mut rng), 2).unwrap();
    let attn = crate::nn::MultiHeadAttention::self_attention(&crate::nn::VarBuilder::seeded(13), 8, 2, true)
        .unwrap();
    let y = windowed_self_attention(&attn, &x, 8, 4).unwrap();
    assert!(Arc::ptr_eq(y.coord_set(), x.coord_set()));
    // One window covering each whole item keeps every row in place: exactly the per-item attention.
    let one_window = windowed_self_attention(&attn, &x, 16, 0).unwrap();
    let full = full_self_attention(&attn, &x).unwrap();
    assert!(one_window.feats().bit_eq(full.feats()));
    assert!(y.feats().values().iter().all(|v| v.is_finite()));
    assert!(!y.feats().bit_eq(full.feats()), "8^3 windows differ from whole-item attention");
}

#[test]
fn morton_codes_interleave_with_x_most_significant() {
    for (x, y, z) in [(0u32, 0u32, 0u32), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)] {
        assert_eq!(serialize::morton_code(x, y, z), (4 * x + 2 * y + z) as u64);
    }
    assert_eq!(serialize::morton_code(2, 0, 0), 0b100_000);
    assert_eq!(serialize::morton_code(0x1f_ffff, 0x1f_ffff, 0x1f_ffff), (1u64 << 63) - 1);
    let mut rng = Rng::new(14);
    for _ in 0..200 {
        let (x, y, z) = (rng.below(1 << 21) as u32, rng.below(1 << 21) as u32, rng.below(1 << 21) as u32);
        let code = serialize::morton_code(x, y, z);
        let bits =
            |shift: u32| (0..21).fold(0u32, |acc, i| acc | (((code >> (3 * i + shift)) & 1) as u32) << i);
        assert_eq!((bits(2), bits(1), bits(0)), (x, y, z));
    }
    let coords = vec![[1, 0, 0, 0], [0, 1, 1, 1], [0, 0, 0, 1], [0, 1, 0, 0]];
    assert_eq!(serialize::z_order(&coords), vec![2, 3, 1, 0]);
}

/// f64 kernel-3 padding-1 convolution of a channels-last grid.
fn reference_conv3d(x: &RefArray, w: &RefArray, b: &RefArray) -> RefArray {
    let (dims, c_out) = (&x.shape, w.shape[2]);
    let (c_in, gx, gy, gz) = (dims[4], dims[1] as i64, dims[2] as i64, dims[3] as i64);
    RefArray::from_fn(&[dims[0], dims[1], dims[2], dims[3], c_out], |i| {
        let mut sum = b.data[i[4]];
        for o in 0..27 {
            let q = [
                i[1] as i64 + o as i64 / 9 - 1,
                i[2] as i64 + (o as i64 / 3) % 3 - 1,
                i[3] as i64 + o as i64 % 3 - 1,
            ];
            if q[0] < 0 || q[1] < 0 || q[2] < 0 || q[0] >= gx || q[1] >= gy || q[2] >= gz {
                continue;
            }
            for ci in 0..c_in {
                sum += x.at(&[i[0], q[0] as usize, q[1] as usize, q[2] as usize, ci]) * w.at(&[o, ci, i[4]]);
            }
        }
        sum
    })
}

#[test]
fn dense_conv3d_ops_pass_gradient_checks() {
    let conv = OpCase::new(
        "conv3d k3 pad 1",
        vec![InputSpec::new(&[2, 3, 4, 5, 2]), InputSpec::new(&[27, 2, 3]), InputSpec::new(&[3])],
        |t| Ok(dense::conv3d(&t[0], &t[1], Some(&t[2])).unwrap()),
        |r| reference_conv3d(&r[0], &r[1], &r[2]),
    );
    conv.check(21);
    let down = OpCase::new(
        "conv3d k2 stride 2",
        vec![InputSpec::new(&[2, 2, 4, 2, 3]), InputSpec::new(&[8, 3, 2]), InputSpec::new(&[2])],
        |t| Ok(dense::conv3d_down2(&t[0], &t[1], Some(&t[2])).unwrap()),
        |r| {
            let x = &r[0];
            RefArray::from_fn(&[2, 1, 2, 1, 2], |i| {
                let mut sum = r[2].data[i[4]];
                for child in 0..8 {
                    let p = [2 * i[1] + child / 4, 2 * i[2] + child / 2 % 2, 2 * i[3] + child % 2];
                    for c in 0..3 {
                        sum += x.at(&[i[0], p[0], p[1], p[2], c]) * r[1].at(&[child, c, i[4]]);
                    }
                }
                sum
            })
        },
    );
    down.check(22);
    let shuffle = OpCase::new(
        "pixel shuffle 3d",
        vec![InputSpec::new(&[1, 2, 1, 2, 16])],
        |t| Ok(dense::pixel_shuffle_3d(&t[0]).unwrap()),
        |r| {
            RefArray::from_fn(&[1, 4, 2, 4, 2], |i| {
                let child = (i[1] % 2) * 4 + (i[2] % 2) * 2 + i[3] % 2;
                r[0].at(&[i[0], i[1] / 2, i[2] / 2, i[3] / 2, i[4] * 8 + child])
            })
        },
    );
    shuffle.check(23);
    let norm = OpCase::new(
        "channel layer norm",
        vec![InputSpec::new(&[1, 2, 2, 1, 4]), InputSpec::new(&[4]), InputSpec::new(&[4])],
        |t| Ok(dense::channel_layer_norm(&t[0], Some(&t[1]), Some(&t[2]), 1e-5).unwrap()),
        |r| {
            RefArray::from_fn(&[1, 2, 2, 1, 4], |i| {
                let vals: Vec<f64> = (0..4).map(|c| r[0].at(&[i[0], i[1], i[2], i[3], c])).collect();
                let mean = vals.iter().sum::<f64>() / 4.0;
                let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 4.0;
                (vals[i[4]] - mean) / (var + 1e-5).sqrt() * r[1].data[i[4]] + r[2].data[i[4]]
            })
        },
    );
    norm.check(24);
}

#[test]
fn sparse_conv_equals_dense_conv3d_at_active_sites() {
    let mut rng = Rng::new(30);
    let (res, c_in, c_out) = (10usize, 5usize, 7usize);
    let coords = random_coords(&mut rng, 2, res as i32, 0.3);
    let feats = Tensor::randn(&[coords.len(), c_in], 1.0, &mut rng);
    let (w, b) = (Tensor::randn(&[27, c_in, c_out], 0.3, &mut rng), Tensor::randn(&[c_out], 0.3, &mut rng));
    let sparse =
        submanifold_conv(&SparseTensor::new(coords.clone(), feats.clone(), 2).unwrap(), &w, Some(&b))
            .unwrap();
    let site =
        |c: &Coord| ((c[0] as usize * res + c[1] as usize) * res + c[2] as usize) * res + c[3] as usize;
    let mut grid = vec![0.0f32; 2 * res * res * res * c_in];
    let fv = feats.to_vec();
    for (row, c) in coords.iter().enumerate() {
        grid[site(c) * c_in..][..c_in].copy_from_slice(&fv[row * c_in..][..c_in]);
    }
    let dense = dense::conv3d(&Tensor::from_vec(grid, &[2, res, res, res, c_in]).unwrap(), &w, Some(&b))
        .unwrap()
        .to_vec();
    let sv = sparse.feats().to_vec();
    for (row, c) in coords.iter().enumerate() {
        for j in 0..c_out {
            let (got, want) = (sv[row * c_out + j], dense[site(c) * c_out + j]);
            assert!(
                (got - want).abs() <= 1e-4 * (1.0 + want.abs()),
                "voxel {c:?} channel {j}: {got} vs {want}"
            );
        }
    }
}

#[test]
fn dense_conv3d_is_thread_count_independent() {
    let mut rng = Rng::new(31);
    let x = Tensor::randn(&[1, 12, 10, 14, 8], 1.0, &mut rng);
    let w = Tensor::randn(&[27, 8, 16], 0.2, &mut rng);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let (x, w) = (x.clone().requires_grad(), w.clone().requires_grad());
            let y = dense::conv3d(&x, &w, None).unwrap();
            y.mul(&y).unwrap().sum_all().backward().unwrap();
            [y, x.grad().unwrap(), w.grad().unwrap()]
        })
    };
    let (one, two) = (run(1), run(2));
    for (a, b) in one.iter().zip(&two) {
        assert!(a.bit_eq(b));
    }
}
