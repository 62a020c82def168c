//! Kernel values against hand computations, TCK clustering with missing data, error cases.
// 0.707107 below is the printed test value of docs/kernels.md, not a stand-in for 1/sqrt(2).
#![allow(clippy::approx_constant)]

use nalgebra::{DMatrix, SymmetricEigen};
use ndarray::{array, Array2, Array3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use unioma_kernels::tck::kernel_from_posteriors;
use unioma_kernels::*;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn tck_kernel_value_from_posteriors() {
    let q1 = array![[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]];
    let q2 = array![[0.9, 0.1, 0.0], [0.8, 0.2, 0.0], [0.0, 0.0, 1.0]];
    let k = kernel_from_posteriors(&[q1, q2]);
    let want = array![
        [2.0, 1.698099, 0.0],
        [1.698099, 2.0, 0.707107],
        [0.0, 0.707107, 2.0]
    ];
    for (a, b) in k.iter().zip(want.iter()) {
        assert!(close(*a, *b, 1e-6), "{k}");
    }
}

#[test]
fn rbf_cosine_linear_by_hand() {
    let x = array![[0.0, 0.0], [3.0, 4.0], [6.0, 8.0]];
    // Squared distances 25, 100, 25: median 25.
    let (k, g) = rbf_kernel(x.view(), None).unwrap();
    assert!(close(g, 1.0 / 25.0, 1e-15));
    assert!(close(k[[0, 1]], (-1.0f64).exp(), 1e-15));
    assert!(close(k[[0, 2]], (-4.0f64).exp(), 1e-15));
    assert_eq!(k.diag().to_vec(), vec![1.0; 3]);
    let c = cosine_kernel(x.view()).unwrap();
    assert_eq!(c[[0, 1]], 0.0);
    assert!(close(c[[1, 2]], 1.0, 1e-15));
    let l = linear_kernel(x.view()).unwrap();
    assert_eq!(l[[1, 2]], 50.0);
    let u = unit_diagonal(&l);
    assert!(close(u[[1, 2]], 1.0, 1e-15) && u[[1, 1]] == 1.0);
    // Standardisation uses training statistics (sample std).
    let s = Standardizer::fit(x.view()).unwrap();
    assert_eq!(s.mean, vec![3.0, 4.0]);
    assert!(close(s.std[0], 3.0, 1e-12) && close(s.std[1], 4.0, 1e-12));
    let z = s.transform(array![[3.0, 8.0]].view()).unwrap();
    assert!(close(z[[0, 0]], 0.0, 1e-15) && close(z[[0, 1]], 1.0, 1e-15));
}

#[test]
fn cka_knn_trace_by_hand() {
    let k = array![
        [1.0, 0.9, 0.1, 0.0],
        [0.9, 1.0, 0.2, 0.1],
        [0.1, 0.2, 1.0, 0.8],
        [0.0, 0.1, 0.8, 1.0]
    ];
    assert!(close(cka(k.view(), k.view()).unwrap(), 1.0, 1e-12));
    let scaled = &k * 7.5;
    assert!(close(cka(k.view(), scaled.view()).unwrap(), 1.0, 1e-12));
    // Hand value: HIH = I - J/3 with |.|² = 2; b centred has trace 4/3 and |.|² = 16/9, so
    // CKA = (4/3) / sqrt(2 · 16/9) = 1/√2.
    let a = Array2::<f64>::eye(3);
    let b = array![[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    assert!(close(
        cka(a.view(), b.view()).unwrap(),
        std::f64::consts::FRAC_1_SQRT_2,
        1e-12
    ));
    // k-NN overlap: neighbour lists {1},{0},{3},{2} vs a kernel that swaps samples 1 and 2.
    let swapped = array![
        [1.0, 0.1, 0.9, 0.0],
        [0.1, 1.0, 0.2, 0.8],
        [0.9, 0.2, 1.0, 0.1],
        [0.0, 0.8, 0.1, 1.0]
    ];
    assert!(close(
        knn_overlap(k.view(), k.view(), 1).unwrap(),
        1.0,
        1e-15
    ));
    assert!(close(
        knn_overlap(k.view(), swapped.view(), 1).unwrap(),
        0.0,
        1e-15
    ));
    // k = 2: rows share 2, 1, 1 and 2 of their two neighbours.
    assert!(close(
        knn_overlap(k.view(), swapped.view(), 2).unwrap(),
        0.75,
        1e-15
    ));
    let t = Array2::eye(4) / 4.0;
    // tr(K T K Tᵀ) with T = I/4 is |K|_F² / 16.
    assert!(close(
        trace_term(k.view(), k.view(), t.view()).unwrap(),
        (&k * &k).sum() / 16.0,
        1e-15
    ));
    assert!(gw_structure(k.view(), k.view()).unwrap().abs() < 1e-12);
}

/// Series from three clearly different processes: sinusoids of 1, 2.5 and 4 cycles with phase
/// noise, two variables; a fraction `missing` of values removed at random, or with `gap` one
/// contiguous gap of half the length per series.
fn processes(
    per: usize,
    t: usize,
    missing: f64,
    gap: bool,
    seed: u64,
) -> (Array3<f64>, Vec<usize>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let freqs = [1.0, 2.5, 4.0];
    let n = per * freqs.len();
    let mut x = Array3::zeros((n, t, 2));
    let mut labels = Vec::with_capacity(n);
    for (p, f) in freqs.iter().enumerate() {
        for s in 0..per {
            let i = p * per + s;
            labels.push(p);
            let phase: f64 = rng.random_range(0.0..0.6);
            for tt in 0..t {
                let arg = std::f64::consts::TAU * f * tt as f64 / t as f64 + phase;
                x[[i, tt, 0]] = arg.sin() + 0.2 * (rng.random::<f64>() - 0.5);
                x[[i, tt, 1]] = 0.5 * arg.cos() + 0.2 * (rng.random::<f64>() - 0.5);
            }
            if gap {
                let len = t / 2;
                let start = rng.random_range(0..=t - len);
                for tt in start..start + len {
                    x[[i, tt, 0]] = f64::NAN;
                    x[[i, tt, 1]] = f64::NAN;
                }
            }
        }
    }
    if missing > 0.0 {
        for v in x.iter_mut() {
            if rng.random::<f64>() < missing {
                *v = f64::NAN;
            }
        }
    }
    (x, labels)
}

/// Spectral clustering (Ng, Jordan & Weiss): top eigenvectors of D^-1/2 K D^-1/2, rows
/// normalised, then k-means with seeded restarts.
fn spectral(k: &Array2<f64>, clusters: usize) -> Vec<usize> {
    let n = k.nrows();
    let d: Vec<f64> = (0..n).map(|i| k.row(i).sum().max(1e-12).sqrt()).collect();
    let m = DMatrix::from_fn(n, n, |i, j| k[[i, j]] / (d[i] * d[j]));
    let eig = SymmetricEigen::new(m);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let mut y = vec![vec![0.0; clusters]; n];
    for (i, yi) in y.iter_mut().enumerate() {
        for (c, &e) in order.iter().take(clusters).enumerate() {
            yi[c] = eig.eigenvectors[(i, e)];
        }
        let norm = yi.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
        yi.iter_mut().for_each(|v| *v /= norm);
    }
    kmeans(&y, clusters, 20)
}

fn kmeans(y: &[Vec<f64>], k: usize, restarts: u64) -> Vec<usize> {
    let dist = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, z)| (x - z).powi(2)).sum::<f64>();
    let mut best = (f64::INFINITY, vec![0; y.len()]);
    for r in 0..restarts {
        let mut rng = ChaCha8Rng::seed_from_u64(r);
        let mut centres: Vec<Vec<f64>> = (0..k)
            .map(|_| y[rng.random_range(0..y.len())].clone())
            .collect();
        let mut assign = vec![0; y.len()];
        for _ in 0..50 {
            for (i, p) in y.iter().enumerate() {
                assign[i] = (0..k)
                    .min_by(|&a, &b| dist(p, &centres[a]).total_cmp(&dist(p, &centres[b])))
                    .unwrap();
            }
            for (c, centre) in centres.iter_mut().enumerate() {
                let members: Vec<&Vec<f64>> = y
                    .iter()
                    .zip(&assign)
                    .filter(|(_, &a)| a == c)
                    .map(|(p, _)| p)
                    .collect();
                if !members.is_empty() {
                    for d in 0..centre.len() {
                        centre[d] =
                            members.iter().map(|p| p[d]).sum::<f64>() / members.len() as f64;
                    }
                }
            }
        }
        let cost: f64 = y
            .iter()
            .zip(&assign)
            .map(|(p, &a)| dist(p, &centres[a]))
            .sum();
        if cost < best.0 {
            best = (cost, assign);
        }
    }
    best.1
}

/// Adjusted Rand index (Hubert & Arabie 1985).
fn ari(a: &[usize], b: &[usize]) -> f64 {
    let ka = a.iter().max().unwrap() + 1;
    let kb = b.iter().max().unwrap() + 1;
    let mut table = vec![vec![0f64; kb]; ka];
    for (&x, &y) in a.iter().zip(b) {
        table[x][y] += 1.0;
    }
    let c2 = |v: f64| v * (v - 1.0) / 2.0;
    let sum_ij: f64 = table.iter().flatten().map(|&v| c2(v)).sum();
    let sum_a: f64 = table.iter().map(|r| c2(r.iter().sum())).sum();
    let sum_b: f64 = (0..kb).map(|j| c2(table.iter().map(|r| r[j]).sum())).sum();
    let expected = sum_a * sum_b / c2(a.len() as f64);
    (sum_ij - expected) / (0.5 * (sum_a + sum_b) - expected)
}

fn tck_kernel(x: &Array3<f64>, seed: u64) -> (Tck, Array2<f64>) {
    let opts = TckOptions {
        seed,
        ..Default::default()
    };
    let (model, f) = Tck::fit(x.view(), &opts).unwrap();
    let k = f.dot(&f.t()) / model.ensemble_size() as f64;
    (model, k)
}

#[test]
fn tck_recovers_processes_with_missing_values() {
    for (missing, bar) in [(0.0, 0.9), (0.3, 0.9), (0.5, 0.6)] {
        let (x, labels) = processes(30, 40, missing, false, 11);
        let (model, k) = tck_kernel(&x, 5);
        assert_eq!(model.ensemble_size(), 30 * 9, "N < 100: C = 10, G = 30");
        // Symmetric, unit diagonal, PSD within round-off.
        let n = k.nrows();
        for i in 0..n {
            assert!(close(k[[i, i]], 1.0, 1e-12));
            for j in 0..n {
                assert!(close(k[[i, j]], k[[j, i]], 1e-12));
            }
        }
        let eig = SymmetricEigen::new(DMatrix::from_fn(n, n, |i, j| k[[i, j]]));
        assert!(eig.eigenvalues.iter().all(|&e| e > -1e-9), "not PSD");
        let score = ari(&spectral(&k, 3), &labels);
        eprintln!("missing {missing}: ARI {score:.3}");
        assert!(score > bar, "missing {missing}: ARI {score}");
    }
}

#[test]
fn tck_is_deterministic_and_predicts_new_series() {
    let (x, _) = processes(12, 30, 0.2, false, 3);
    let (m1, k1) = tck_kernel(&x, 9);
    let (m2, k2) = tck_kernel(&x, 9);
    assert_eq!(k1, k2);
    assert_eq!(m1, m2);
    let (_, k3) = tck_kernel(&x, 10);
    assert_ne!(k1, k3);
    // Saved and loaded, the model gives the training features again; new series get features
    // against the same ensemble.
    let loaded = Tck::from_json(&m1.to_json()).unwrap();
    let f_train = loaded.features(x.view()).unwrap();
    let k_again = f_train.dot(&f_train.t()) / loaded.ensemble_size() as f64;
    for (a, b) in k_again.iter().zip(k1.iter()) {
        assert!(close(*a, *b, 1e-12));
    }
    let (x_new, _) = processes(4, 30, 0.2, false, 4);
    let f_new = loaded.features(x_new.view()).unwrap();
    let cross = f_new.dot(&f_train.t());
    assert_eq!(cross.dim(), (12, 36));
    assert!(cross.iter().all(|v| v.is_finite() && *v >= 0.0));
}

/// Long contiguous gaps: TCK clusters clearly better than an RBF on zero- or mean-filled
/// series (printed figures go to BENCHMARKS.md).
#[test]
fn tck_beats_filled_rbf_on_gappy_series() {
    let (x, labels) = processes(30, 40, 0.0, true, 21);
    let (_, k) = tck_kernel(&x, 2);
    let tck_ari = ari(&spectral(&k, 3), &labels);
    let (n, t, v) = x.dim();
    let mut results = vec![];
    for fill in ["zero", "mean"] {
        let mut flat = Array2::zeros((n, t * v));
        for i in 0..n {
            let obs: Vec<f64> = x
                .slice(ndarray::s![i, .., ..])
                .iter()
                .copied()
                .filter(|d| !d.is_nan())
                .collect();
            let mean = obs.iter().sum::<f64>() / obs.len() as f64;
            for (k2, val) in x.slice(ndarray::s![i, .., ..]).iter().enumerate() {
                flat[[i, k2]] = if val.is_nan() {
                    if fill == "zero" {
                        0.0
                    } else {
                        mean
                    }
                } else {
                    *val
                };
            }
        }
        let z = Standardizer::fit(flat.view())
            .unwrap()
            .transform(flat.view())
            .unwrap();
        let (krbf, _) = rbf_kernel(z.view(), None).unwrap();
        results.push(ari(&spectral(&krbf, 3), &labels));
    }
    eprintln!(
        "gaps: TCK ARI {tck_ari:.3}, RBF zero-filled {:.3}, mean-filled {:.3}",
        results[0], results[1]
    );
    assert!(tck_ari > 0.8, "TCK ARI {tck_ari}");
    for r in results {
        assert!(tck_ari > r + 0.2, "TCK {tck_ari} vs RBF {r}");
    }
}

#[test]
fn errors_name_the_input() {
    let mut x = array![[0.0, 1.0], [2.0, 3.0]];
    x[[1, 0]] = f64::NAN;
    assert!(matches!(
        rbf_kernel(x.view(), None),
        Err(KernelError::NonFinite { name: "X", .. })
    ));
    let same = array![[1.0], [1.0], [1.0]];
    assert!(matches!(
        rbf_kernel(same.view(), None),
        Err(KernelError::Bandwidth(_))
    ));
    assert!(matches!(
        rbf_kernel(same.view(), Some(-1.0)),
        Err(KernelError::InvalidOption { .. })
    ));
    let mut series = Array3::from_elem((3, 10, 2), 0.5);
    series.slice_mut(ndarray::s![1, .., ..]).fill(f64::NAN);
    assert!(matches!(
        Tck::fit(series.view(), &TckOptions::default()),
        Err(KernelError::AllMissing { index: 1 })
    ));
    let (good, _) = processes(4, 12, 0.0, false, 1);
    let (model, _) = Tck::fit(
        good.view(),
        &TckOptions {
            randomisations: 2,
            ..Default::default()
        },
    )
    .unwrap();
    let three_vars = Array3::from_elem((2, 12, 3), 0.1);
    assert!(matches!(
        model.features(three_vars.view()),
        Err(KernelError::ModelMismatch {
            fitted_v: 2,
            got_v: 3,
            ..
        })
    ));
    assert!(matches!(
        Tck::from_json("{\"format\": 1}"),
        Err(KernelError::Model(_))
    ));
    let k3 = Array2::<f64>::eye(3);
    let k4 = Array2::<f64>::eye(4);
    assert!(matches!(
        cka(k3.view(), k4.view()),
        Err(KernelError::Shape { name: "K2", .. })
    ));
    assert!(matches!(
        knn_overlap(k3.view(), k3.view(), 3),
        Err(KernelError::InvalidOption { name: "k", .. })
    ));
}

#[test]
fn robust_to_offsets_constant_columns_and_hostile_models() {
    // Features near 1e8 with unit spread: the centred distances are exact.
    let x = array![[1e8, 0.0], [1e8 + 1.0, 0.0], [1e8 + 0.5, 0.5]];
    let d2 = unioma_kernels::vector::squared_distances(x.view());
    assert!(
        close(d2[[0, 1]], 1.0, 1e-6) && close(d2[[0, 2]], 0.5, 1e-6),
        "{d2}"
    );
    // A constant column is left unscaled instead of being divided by round-off.
    let c = array![[0.1, 1.0], [0.1, 2.0], [0.1, 3.0]];
    let s = Standardizer::fit(c.view()).unwrap();
    assert_eq!(s.std[0], 1.0);
    let z = s.transform(array![[0.2, 2.0]].view()).unwrap();
    assert!(z[[0, 0]].abs() < 1.0);
    // Hostile or broken model files are refused, not used.
    let (good, _) = processes(4, 12, 0.0, false, 1);
    let (model, _) = Tck::fit(
        good.view(),
        &TckOptions {
            randomisations: 2,
            ..Default::default()
        },
    )
    .unwrap();
    let mut m = model.clone();
    m.gmms[0].t_start = usize::MAX;
    assert!(matches!(
        Tck::from_json(&m.to_json()),
        Err(KernelError::Model(_))
    ));
    let mut m = model.clone();
    m.gmms[0].theta[0] = -1.0;
    assert!(matches!(
        Tck::from_json(&m.to_json()),
        Err(KernelError::Model(_))
    ));
    let mut m = model.clone();
    m.gmms.clear();
    assert!(matches!(
        Tck::from_json(&m.to_json()),
        Err(KernelError::Model(_))
    ));
    // Each broken field is named.
    let named = |edit: &dyn Fn(&mut Tck), field: &str| {
        let mut m = model.clone();
        edit(&mut m);
        match Tck::from_json(&m.to_json()) {
            Err(KernelError::Model(msg)) => assert!(msg.contains(field), "{field}: {msg}"),
            other => panic!("{field}: {other:?}"),
        }
    };
    named(&|m| m.gmms[0].s2[0] = 0.0, "s2");
    named(&|m| m.gmms[0].theta[0] += 0.5, "theta sums to");
    named(&|m| m.gmms[0].t_start = 1000, "t_start");
    named(&|m| m.gmms[0].theta.push(0.0), "theta has");
    let huge = TckOptions {
        randomisations: usize::MAX,
        ..Default::default()
    };
    assert!(matches!(
        Tck::fit(good.view(), &huge),
        Err(KernelError::InvalidOption { .. })
    ));
}
