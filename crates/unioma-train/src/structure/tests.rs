use burn::tensor::{DType, Tensor, TensorData};
use ndarray::{Array2, Axis};
use unioma_kernels::rbf_kernel;

use super::couplings::{pull_back, push_forward, row_assignment};
use super::embedding::unit_kernel;
use super::*;
use crate::config::{BarycenterCouplings, CouplingInit, Couplings, EmbeddingKernel};
use crate::host::values;
use crate::objectives::l2_normalise;

/// f64 on the CPU; f32 on GPU test devices (wgpu has no f64 on most adapters), where a
/// tolerance widens to `f32_tol`.
fn precision(tol: f64, f32_tol: f64) -> (DType, f64) {
    if crate::device::test_choice() == crate::config::ComputeDevice::Cpu {
        (DType::F64, tol)
    } else {
        (DType::F32, f32_tol)
    }
}

fn cloud(n: usize, d: usize, seed: u64) -> Array2<f64> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    Array2::from_shape_fn((n, d), |_| rng.random::<f64>() - 0.5)
}

/// Solved couplings from `p qᵀ`, the start of the plain solver the tests compare with.
const SOLVED: Couplings = Couplings::Solved {
    start: CouplingInit::Product,
};

/// Solved couplings and barycenter, an uncapped embedding gamma; `f` changes the rest.
fn opts_with(f: impl FnOnce(&mut StructureConfig)) -> StructureOptions {
    let mut config = StructureConfig {
        embedding_gamma_max: 1e12,
        couplings: SOLVED,
        ..StructureConfig::default()
    };
    f(&mut config);
    StructureOptions {
        config,
        parallel: true,
    }
}

fn opts() -> StructureOptions {
    opts_with(|_| {})
}

/// Stage 1's barycenter on rayon's threads or one modality after the other (the trainer's
/// choice on two threads): the same `C*`, bit for bit.
#[test]
fn consensus_is_the_same_in_parallel_and_serially() {
    let n = 24;
    let ks: Vec<Array2<f64>> = (0..4)
        .map(|s| {
            rbf_kernel(cloud(n, 2 + s % 2, 50 + s as u64).view(), None)
                .unwrap()
                .0
        })
        .collect();
    let rows = vec![(0..n).collect::<Vec<usize>>(); 4];
    let lambda = [0.4, 0.3, 0.2, 0.1];
    let at = |parallel| StructureOptions { parallel, ..opts() };
    let par = at(true).consensus(&ks, &rows, &lambda, n).unwrap();
    let ser = at(false).consensus(&ks, &rows, &lambda, n).unwrap();
    assert_eq!(par, ser);
}

#[test]
fn the_barycenter_started_at_the_pairing_ends_at_or_below_the_pairing_objective() {
    let n = 16;
    let ks: Vec<Array2<f64>> = (0..3)
        .map(|s| rbf_kernel(cloud(n, 3, 30 + s).view(), None).unwrap().0)
        .collect();
    let rows = vec![(0..n).collect::<Vec<usize>>(); 3];
    let lambda = [0.5, 0.3, 0.2];
    let objective = |c: &Array2<f64>| -> f64 {
        // Each GW from the pairing (Frank–Wolfe only descends from its start).
        ks.iter()
            .zip(lambda)
            .map(|(k, l)| {
                let t = pairing_coupling(n, &rows[0]).unwrap();
                let r = unioma_ot::gromov_wasserstein_from(
                    c.view(),
                    k.view(),
                    None,
                    None,
                    Some(t.view()),
                    &opts().gw_options(),
                )
                .unwrap();
                l * r.value
            })
            .sum()
    };
    let at = |couplings| opts_with(|c| c.barycenter_couplings = couplings);
    let held = at(BarycenterCouplings::Pairing).consensus(&ks, &rows, &lambda, n);
    let pairing_objective: f64 = ks
        .iter()
        .zip(lambda)
        .map(|(k, l)| {
            let t = Array2::<f64>::eye(n) / n as f64;
            let c = held.as_ref().unwrap();
            l * unioma_ot::gw_value(c.view(), k.view(), t.view(), unioma_ot::Loss::Square).unwrap()
        })
        .sum();
    let solved = at(BarycenterCouplings::Solved)
        .consensus(&ks, &rows, &lambda, n)
        .unwrap();
    assert!(
        objective(&solved) <= pairing_objective + 1e-12,
        "{} vs {pairing_objective}",
        objective(&solved)
    );
}

/// `d` of the embeddings `z` (rows normalised here) at a fixed plan and kernel bandwidth.
fn term_at(z: &Array2<f64>, cstar: &Array2<f64>, plan: &Array2<f64>, gamma: Option<f64>) -> f64 {
    let zn = z / &z
        .map_axis(Axis(1), |r| r.dot(&r).sqrt())
        .insert_axis(Axis(1));
    let g = zn.dot(&zn.t());
    let k = match gamma {
        Some(gamma) => g.mapv(|g| (-gamma * (2.0 - 2.0 * g).max(0.0)).exp()),
        None => g.mapv(|g| (g + 1.0) / 2.0),
    };
    unioma_ot::gw_value(cstar.view(), k.view(), plan.view(), unioma_ot::Loss::Square).unwrap()
}

/// The graph term's value equals the host value, and its gradient (through the graph's
/// normalisation) the finite differences of `d` with the plan and gamma held.
fn check_term_and_gradient(kernel: EmbeddingKernel, couplings: Couplings, rows: Vec<usize>) {
    let device = crate::device::test_device().autodiff();
    let (dtype, tol) = precision(1e-10, 1e-5);
    let (n, nm, d) = (12, rows.len(), 4);
    let cstar = rbf_kernel(cloud(n, 3, 1).view(), None).unwrap().0;
    let z0 = cloud(nm, d, 2);
    let z = Tensor::<2>::from_data(
        TensorData::new(z0.iter().copied().collect::<Vec<_>>(), [nm, d]),
        (&device, dtype),
    )
    .require_grad();
    let o = opts_with(|c| {
        c.embedding_kernel = kernel;
        c.couplings = couplings;
    });
    let GwTerms {
        terms,
        values: vals,
        ..
    } = gw_terms(
        &cstar,
        &[l2_normalise(z.clone())],
        std::slice::from_ref(&rows),
        &o,
        None,
    )
    .unwrap();
    let graph = values(terms[0].clone())[0];
    assert!((graph - vals[0]).abs() < tol, "{graph} vs {}", vals[0]);
    let g = values(z.grad(&terms[0].backward()).unwrap());

    let zn0 = &z0
        / &z0
            .map_axis(Axis(1), |r| r.dot(&r).sqrt())
            .insert_axis(Axis(1));
    let uk = unit_kernel(zn0.view(), kernel, o.config.embedding_gamma_max);
    let plan = match couplings {
        Couplings::Solved { .. } => {
            unioma_ot::gromov_wasserstein(
                cstar.view(),
                uk.kernel().view(),
                None,
                None,
                &o.gw_options(),
            )
            .unwrap()
            .plan
        }
        Couplings::Pairing => pairing_coupling(n, &rows).unwrap(),
    };
    let gamma = uk.gamma();
    let exact = term_at(&z0, &cstar, &plan, gamma);
    // f32 devices: the embeddings round at ~6e-8 before the host takes them.
    let exact_tol = precision(1e-12, 1e-6).1;
    assert!(
        (vals[0] - exact).abs() < exact_tol,
        "{} vs {exact}",
        vals[0]
    );
    let h = 1e-6;
    for (i, j) in [(0usize, 0usize), (3, 2), (nm - 1, 3)] {
        let mut zp = z0.clone();
        zp[[i, j]] += h;
        let mut zm = z0.clone();
        zm[[i, j]] -= h;
        let fd =
            (term_at(&zp, &cstar, &plan, gamma) - term_at(&zm, &cstar, &plan, gamma)) / (2.0 * h);
        let an = g[i * d + j];
        // f32: the graph's normalisation rounds at ~1e-7 relative per op, FD is in f64.
        let tol = precision(1e-6, 1e-4).1;
        assert!(
            (fd - an).abs() < tol * (1.0 + fd.abs()),
            "{kernel:?} {couplings:?} ({i}, {j}): fd {fd} vs graph {an}"
        );
    }
}

#[test]
fn graph_term_has_the_host_value_and_the_gradient_of_finite_differences() {
    let all: Vec<usize> = (0..12).collect();
    check_term_and_gradient(EmbeddingKernel::Rbf, SOLVED, all.clone());
    check_term_and_gradient(EmbeddingKernel::Cosine, SOLVED, all.clone());
    check_term_and_gradient(EmbeddingKernel::Rbf, Couplings::Pairing, all);
    // A modality on every second batch position (q = 2 / n).
    let half: Vec<usize> = (0..12).step_by(2).collect();
    check_term_and_gradient(EmbeddingKernel::Cosine, Couplings::Pairing, half.clone());
    check_term_and_gradient(EmbeddingKernel::Rbf, Couplings::Pairing, half);
}

#[test]
fn held_pairing_couplings_give_the_entrywise_distance() {
    let device = crate::device::test_device();
    let (dtype, tol) = precision(1e-10, 1e-6);
    let n = 10;
    let cstar = rbf_kernel(cloud(n, 3, 4).view(), None).unwrap().0;
    let z = cloud(n, 3, 5);
    let zn = &z
        / &z.map_axis(Axis(1), |r| r.dot(&r).sqrt())
            .insert_axis(Axis(1));
    let k = embedding_kernel(zn.view(), EmbeddingKernel::Rbf, 1e12);
    let zt = Tensor::<2>::from_data(
        TensorData::new(zn.iter().copied().collect::<Vec<_>>(), [n, 3]),
        (&device, dtype),
    );
    let all: Vec<usize> = (0..n).collect();
    let held = opts_with(|c| c.couplings = Couplings::Pairing);
    let GwTerms {
        terms,
        values: vals,
        ..
    } = gw_terms(
        &cstar,
        std::slice::from_ref(&zt),
        std::slice::from_ref(&all),
        &held,
        None,
    )
    .unwrap();
    // T = I / n: d = sum_ik (C*_ik - K_ik)^2 / n^2.
    let want = (&cstar - &k).mapv(|d| d * d).sum() / (n * n) as f64;
    // f32: the embeddings round at ~6e-8 before the value is taken in f64.
    let exact = precision(1e-12, 1e-6).1;
    assert!((vals[0] - want).abs() < exact, "{} vs {want}", vals[0]);
    assert!((values(terms[0].clone())[0] - want).abs() < tol);
    // The solved coupling can only do better.
    let solved = gw_terms(&cstar, &[zt], &[all], &opts(), None)
        .unwrap()
        .values;
    assert!(solved[0] <= want + exact, "{} vs {want}", solved[0]);
}

#[test]
fn products_with_assignment_couplings_match_the_dense_ones() {
    let c = rbf_kernel(cloud(6, 2, 7).view(), None).unwrap().0;
    let k = rbf_kernel(cloud(3, 2, 8).view(), None).unwrap().0;
    let sparse = pairing_coupling(6, &[0, 2, 4]).unwrap();
    let dense = &sparse * 0.5 + 1.0 / 36.0; // feasible, not an assignment
    assert!(row_assignment(&dense).is_none());
    for t in [&sparse, &dense] {
        let g = pull_back(t, &c);
        let want = t.t().dot(&c).dot(t);
        assert!(g.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-15));
        let h = push_forward(t, &k);
        let want = t.dot(&k).dot(&t.t());
        assert!(h.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-15));
    }
}

#[test]
fn pairing_couplings_are_feasible_or_absent() {
    let t = pairing_coupling(6, &[0, 2, 4]).unwrap();
    assert_eq!(t[[1, 0]], 1.0 / 6.0);
    assert_eq!(t[[5, 2]], 1.0 / 6.0);
    assert!(t
        .sum_axis(Axis(1))
        .iter()
        .all(|r| (r - 1.0 / 6.0).abs() < 1e-15));
    assert_eq!(
        pairing_coupling(3, &[0, 1, 2]).unwrap(),
        Array2::<f64>::eye(3) / 3.0
    );
    assert!(pairing_coupling(5, &[0, 2, 4]).is_none());
    assert!(pairing_coupling(6, &[0, 1, 4]).is_none());
}

#[test]
fn precomputed_rbf_distances_give_the_per_batch_kernel() {
    let mut f = InputFeatures::new(InputKernel::Rbf, cloud(40, 5, 3));
    let rows = [7usize, 0, 31, 12, 5, 39, 20];
    let per_batch = f.kernel_of(&rows).unwrap();
    f.precompute();
    assert!(f.distances.is_some());
    let looked_up = f.kernel_of(&rows).unwrap();
    let diff = (&per_batch - &looked_up)
        .mapv(f64::abs)
        .fold(0.0, |a: f64, &b| a.max(b));
    assert!(diff < 1e-12, "{diff}");
}

#[test]
fn consensus_of_identical_kernels_is_that_kernel() {
    let k = rbf_kernel(cloud(10, 2, 3).view(), None).unwrap().0;
    let all: Vec<usize> = (0..10).collect();
    let rows = [all.clone(), all.clone()];
    let c = opts()
        .consensus(&[k.clone(), k.clone()], &rows, &[0.5, 0.5], 10)
        .unwrap();
    assert!((&c - &k).iter().all(|d| d.abs() < 1e-9));
    let held = opts_with(|c| c.barycenter_couplings = BarycenterCouplings::Pairing);
    let c = held
        .consensus(&[k.clone(), k.clone()], &rows, &[0.5, 0.5], 10)
        .unwrap();
    assert!((&c - &k).iter().all(|d| d.abs() < 1e-12));
}

#[test]
fn the_barycenter_at_held_pairing_is_the_weighted_mean_and_minimises_at_that_pairing() {
    let n = 12;
    let ks: Vec<Array2<f64>> = (0..3)
        .map(|s| rbf_kernel(cloud(n, 2, 10 + s).view(), None).unwrap().0)
        .collect();
    let all: Vec<usize> = (0..n).collect();
    let rows = vec![all.clone(); 3];
    let lambda = [0.5, 0.3, 0.2];
    let held = opts_with(|c| c.barycenter_couplings = BarycenterCouplings::Pairing);
    let c = held.consensus(&ks, &rows, &lambda, n).unwrap();
    let mean = &ks[0] * 0.5 + &ks[1] * 0.3 + &ks[2] * 0.2;
    assert!((&c - &mean).iter().all(|d| d.abs() < 1e-12));
    // At T = I / n the objective sum_m lambda_m GW_T(C, K_m) is smallest at that C.
    let t = Array2::<f64>::eye(n) / n as f64;
    let objective = |c: &Array2<f64>| -> f64 {
        ks.iter()
            .zip(lambda)
            .map(|(k, l)| {
                l * unioma_ot::gw_value(c.view(), k.view(), t.view(), unioma_ot::Loss::Square)
                    .unwrap()
            })
            .sum()
    };
    let best = objective(&c);
    for (i, j) in [(0, 1), (3, 7), (11, 2)] {
        let mut other = c.clone();
        other[[i, j]] += 1e-3;
        assert!(objective(&other) > best);
    }
    // A downsampled modality (every second row) keeps the closed form's mass.
    let half: Vec<usize> = (0..n).step_by(2).collect();
    let kh = rbf_kernel(cloud(n / 2, 2, 20).view(), None).unwrap().0;
    let c = held
        .consensus(
            &[ks[0].clone(), kh.clone()],
            &[all.clone(), half],
            &[0.5, 0.5],
            n,
        )
        .unwrap();
    // Position p sits on row p / 2 of the downsampled modality.
    for p in 0..n {
        for q in 0..n {
            let want = 0.5 * ks[0][[p, q]] + 0.5 * kh[[p / 2, q / 2]];
            assert!((c[[p, q]] - want).abs() < 1e-12, "({p}, {q})");
        }
    }
}
