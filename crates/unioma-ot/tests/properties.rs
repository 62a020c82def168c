//! Property tests of the exact solver, with a fixed proptest seed so CI is deterministic.

use ndarray::{Array1, Array2};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use unioma_ot::*;

fn config(cases: u32) -> Config {
    Config {
        cases,
        rng_seed: RngSeed::Fixed(0x5eed_u64),
        failure_persistence: None,
        ..Config::default()
    }
}

/// Euclidean distances of `n` points in `d` dimensions, normalised by their maximum.
fn distances(points: &[f64], d: usize) -> Array2<f64> {
    let n = points.len() / d;
    let mut c = Array2::zeros((n, n));
    for i in 0..n {
        for k in 0..n {
            let s: f64 = (0..d)
                .map(|t| (points[i * d + t] - points[k * d + t]).powi(2))
                .sum();
            c[[i, k]] = s.sqrt();
        }
    }
    let m = c.iter().fold(0.0f64, |a, &b| a.max(b)).max(1e-12);
    c / m
}

fn cloud(n: std::ops::Range<usize>, d: usize) -> impl Strategy<Value = Array2<f64>> {
    n.prop_flat_map(move |n| prop::collection::vec(-1.0f64..1.0, n * d))
        .prop_map(move |pts| distances(&pts, d))
}

fn masses(n: usize) -> impl Strategy<Value = Array1<f64>> {
    prop::collection::vec(0.05f64..1.0, n).prop_map(|w| {
        let s: f64 = w.iter().sum();
        Array1::from_iter(w.into_iter().map(|x| x / s))
    })
}

fn permute(c: &Array2<f64>, perm: &[usize]) -> Array2<f64> {
    let n = perm.len();
    Array2::from_shape_fn((n, n), |(i, k)| c[[perm[i], perm[k]]])
}

fn marginal_error(t: &Array2<f64>, p: &Array1<f64>, q: &Array1<f64>) -> f64 {
    let r = t.sum_axis(ndarray::Axis(1)) - p;
    let c = t.sum_axis(ndarray::Axis(0)) - q;
    r.iter().chain(c.iter()).fold(0.0f64, |m, v| m.max(v.abs()))
}

proptest! {
    #![proptest_config(config(64))]

    /// GW(C, C) = 0: from p qᵀ the first LP sorts both sides by the same row sums, so it
    /// lands on the identity (random clouds have distinct row sums almost surely).
    #[test]
    fn self_distance_is_zero(c in cloud(2..40, 2)) {
        let r = gromov_wasserstein(c.view(), c.view(), None, None, &GwOptions::default()).unwrap();
        prop_assert!(r.value.abs() < 1e-12, "GW(C, C) = {}", r.value);
    }

    /// Relabelling the points of one side (rows and columns together) changes nothing.
    #[test]
    fn invariant_under_simultaneous_permutation(
        c1 in cloud(3..30, 2),
        c2 in cloud(3..30, 3),
        seed in any::<u64>(),
    ) {
        let n = c1.nrows();
        let mut perm: Vec<usize> = (0..n).collect();
        let mut s = seed | 1;
        for i in (1..n).rev() {
            s ^= s << 13; s ^= s >> 7; s ^= s << 17;
            perm.swap(i, (s % (i as u64 + 1)) as usize);
        }
        let a = gromov_wasserstein(c1.view(), c2.view(), None, None, &GwOptions::default()).unwrap();
        let b = gromov_wasserstein(permute(&c1, &perm).view(), c2.view(), None, None, &GwOptions::default()).unwrap();
        prop_assert!((a.value - b.value).abs() <= 1e-9 * (1.0 + a.value.abs()), "{} vs {}", a.value, b.value);
    }

    /// Symmetric square loss: GW(A, B) = GW(B, A). The check: the transpose of the (A, B)
    /// plan has the same value in the (B, A) problem (an identity), and the two solver runs,
    /// which follow transposed paths from p qᵀ, agree to 1e-9.
    #[test]
    fn symmetric_in_its_arguments(a in cloud(3..30, 2), b in cloud(3..30, 3)) {
        let ab = gromov_wasserstein(a.view(), b.view(), None, None, &GwOptions::default()).unwrap();
        let ba = gromov_wasserstein(b.view(), a.view(), None, None, &GwOptions::default()).unwrap();
        let swapped = gw_value(b.view(), a.view(), ab.plan.t(), Loss::Square).unwrap();
        prop_assert!((swapped - ab.value).abs() <= 1e-12 * (1.0 + ab.value.abs()));
        prop_assert!((ab.value - ba.value).abs() <= 1e-9 * (1.0 + ab.value.abs()), "{} vs {}", ab.value, ba.value);
    }

    /// Plans are feasible for any marginals, sizes, symmetry and loss; FW never ends above its
    /// start value.
    #[test]
    fn plans_are_feasible(
        (c1, p) in cloud(2..25, 2).prop_flat_map(|c| { let n = c.nrows(); (Just(c), masses(n)) }),
        (c2, q) in cloud(2..25, 3).prop_flat_map(|c| { let n = c.nrows(); (Just(c), masses(n)) }),
        skew in 0.0f64..0.5,
        kl in any::<bool>(),
    ) {
        // A skewed copy makes C2 asymmetric half of the time; KL needs positive entries.
        let mut c2 = c2;
        let n2 = c2.nrows();
        for i in 0..n2 { for k in 0..i { c2[[i, k]] += skew; } }
        let (loss, c1, c2) = if kl { (Loss::Kl, c1 + 0.1, c2 + 0.1) } else { (Loss::Square, c1, c2) };
        let opts = GwOptions { loss, ..Default::default() };
        let r = gromov_wasserstein(c1.view(), c2.view(), Some(p.view()), Some(q.view()), &opts).unwrap();
        prop_assert!(r.converged);
        prop_assert!(r.plan.iter().all(|&v| v >= 0.0));
        prop_assert!(marginal_error(&r.plan, &p, &q) <= 1e-9);
        let start = Array2::from_shape_fn((p.len(), q.len()), |(i, j)| p[i] * q[j]);
        let v0 = gw_value(c1.view(), c2.view(), start.view(), loss).unwrap();
        prop_assert!(r.value <= v0 + 1e-12);
    }

    /// The network simplex and the assignment solver agree on uniform square problems.
    #[test]
    fn simplex_matches_assignment(n in 1usize..30, seed in any::<u64>()) {
        let mut s = seed | 1;
        let cost = Array2::from_shape_fn((n, n), |_| { s ^= s << 13; s ^= s >> 7; s ^= s << 17; (s % 1000) as f64 / 100.0 });
        let (plan, v) = lp::exact_ot(None, None, cost.view()).unwrap();
        // Nearly uniform masses force the network simplex path.
        let mut a = Array1::from_elem(n, 1.0 / n as f64);
        if n > 1 { a[0] += 1e-13; a[1] -= 1e-13; }
        let (plan2, v2) = lp::exact_ot(Some(a.view()), None, cost.view()).unwrap();
        prop_assert!((v - v2).abs() <= 1e-9, "assignment {v} vs simplex {v2}");
        prop_assert!(marginal_error(&plan, &Array1::from_elem(n, 1.0 / n as f64), &Array1::from_elem(n, 1.0 / n as f64)) < 1e-12);
        prop_assert!(marginal_error(&plan2, &a, &Array1::from_elem(n, 1.0 / n as f64)) < 1e-12);
    }

    /// Entropic plans are feasible and converge.
    #[test]
    fn entropic_plans_are_feasible(c1 in cloud(2..15, 2), c2 in cloud(2..15, 3), eps in 0.005f64..0.2) {
        let opts = EntropicOptions { epsilon: eps, ..Default::default() };
        let r = entropic_gromov_wasserstein(c1.view(), c2.view(), None, None, None, &opts).unwrap();
        let p = Array1::from_elem(c1.nrows(), 1.0 / c1.nrows() as f64);
        let q = Array1::from_elem(c2.nrows(), 1.0 / c2.nrows() as f64);
        prop_assert!(r.plan.iter().all(|v| v.is_finite() && *v >= 0.0));
        prop_assert!(marginal_error(&r.plan, &p, &q) <= 1e-9);
    }
}

/// A feature cost `n1 x n2` in [0, 1) from a seed (xorshift).
fn features(n1: usize, n2: usize, seed: u64) -> Array2<f64> {
    let mut s = seed | 1;
    Array2::from_shape_fn((n1, n2), |_| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    })
}

/// A permutation of `0..n` from a seed (Fisher–Yates on xorshift).
fn shuffle(n: usize, seed: u64) -> Vec<usize> {
    let mut perm: Vec<usize> = (0..n).collect();
    let mut s = seed | 1;
    for i in (1..n).rev() {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        perm.swap(i, (s % (i as u64 + 1)) as usize);
    }
    perm
}

/// Structures with marginals, half of them asymmetric, half with the KL loss (which needs
/// positive entries).
fn problem() -> impl Strategy<Value = (Array2<f64>, Array1<f64>, Array2<f64>, Array1<f64>, Loss)> {
    (
        cloud(2..22, 2).prop_flat_map(|c| {
            let n = c.nrows();
            (Just(c), masses(n))
        }),
        cloud(2..22, 3).prop_flat_map(|c| {
            let n = c.nrows();
            (Just(c), masses(n))
        }),
        0.0f64..0.5,
        any::<bool>(),
    )
        .prop_map(|((c1, p), (mut c2, q), skew, kl)| {
            let n2 = c2.nrows();
            for i in 0..n2 {
                for k in 0..i {
                    c2[[i, k]] += skew;
                }
            }
            if kl {
                (c1 + 0.1, p, c2 + 0.1, q, Loss::Kl)
            } else {
                (c1, p, c2, q, Loss::Square)
            }
        })
}

proptest! {
    #![proptest_config(config(48))]

    /// alpha = 1 is exact GW: the same plan and value, bit for bit.
    #[test]
    fn fused_at_alpha_one_is_gw((c1, p, c2, q, loss) in problem(), seed in any::<u64>()) {
        let m = features(c1.nrows(), c2.nrows(), seed);
        let opts = GwOptions { loss, ..Default::default() };
        let gw = gromov_wasserstein(c1.view(), c2.view(), Some(p.view()), Some(q.view()), &opts).unwrap();
        let f = fused_gromov_wasserstein(m.view(), c1.view(), c2.view(), Some(p.view()), Some(q.view()), 1.0, &opts).unwrap();
        prop_assert_eq!(f.value, gw.value);
        prop_assert_eq!(f.gw_term, gw.value);
        prop_assert_eq!(&f.plan, &gw.plan);
        prop_assert_eq!(f.iterations, gw.iterations);
    }

    /// alpha = 0 is the OT linear program on M: its optimal cost, with a feasible plan.
    #[test]
    fn fused_at_alpha_zero_is_the_lp((c1, p, c2, q, loss) in problem(), seed in any::<u64>()) {
        let m = features(c1.nrows(), c2.nrows(), seed);
        let opts = GwOptions { loss, ..Default::default() };
        let f = fused_gromov_wasserstein(m.view(), c1.view(), c2.view(), Some(p.view()), Some(q.view()), 0.0, &opts).unwrap();
        let (_, lp) = lp::exact_ot(Some(p.view()), Some(q.view()), m.view()).unwrap();
        prop_assert!((f.value - lp).abs() <= 1e-12 * (1.0 + lp.abs()), "fused {} vs LP {lp}", f.value);
        prop_assert_eq!(f.value, f.linear_term);
        prop_assert!(marginal_error(&f.plan, &p, &q) <= 1e-9);
    }

    /// Fused plans are feasible, their terms are those of the plan, and the solve never ends
    /// above its start p qᵀ.
    #[test]
    fn fused_plans_are_feasible((c1, p, c2, q, loss) in problem(), seed in any::<u64>(), alpha in 0.0f64..1.0) {
        let m = features(c1.nrows(), c2.nrows(), seed);
        let opts = GwOptions { loss, ..Default::default() };
        let f = fused_gromov_wasserstein(m.view(), c1.view(), c2.view(), Some(p.view()), Some(q.view()), alpha, &opts).unwrap();
        prop_assert!(f.converged);
        prop_assert!(f.plan.iter().all(|&v| v >= 0.0));
        prop_assert!(marginal_error(&f.plan, &p, &q) <= 1e-9);
        let gw = gw_value(c1.view(), c2.view(), f.plan.view(), loss).unwrap();
        prop_assert!((gw - f.gw_term).abs() <= 1e-12 * (1.0 + gw.abs()));
        let start = Array2::from_shape_fn((p.len(), q.len()), |(i, j)| p[i] * q[j]);
        let v0 = (1.0 - alpha) * (&start * &m).sum()
            + alpha * gw_value(c1.view(), c2.view(), start.view(), loss).unwrap();
        prop_assert!(f.value <= v0 + 1e-12, "{} above the start's {v0}", f.value);
    }

    /// Relabelling the points of either side (structure, marginal and M together) changes
    /// neither the fused nor the semi-relaxed value.
    #[test]
    fn fused_and_semirelaxed_invariant_under_relabelling(
        (c1, p, c2, q, loss) in problem(),
        seed in any::<u64>(),
        alpha in 0.0f64..1.0,
    ) {
        let (n1, n2) = (c1.nrows(), c2.nrows());
        let m = features(n1, n2, seed);
        let (s1, s2) = (shuffle(n1, seed ^ 0xa5a5), shuffle(n2, seed ^ 0x5a5a));
        let c1p = permute(&c1, &s1);
        let c2p = permute(&c2, &s2);
        let pp = Array1::from_iter(s1.iter().map(|&i| p[i]));
        let qp = Array1::from_iter(s2.iter().map(|&j| q[j]));
        let mp = Array2::from_shape_fn((n1, n2), |(i, j)| m[[s1[i], s2[j]]]);
        let opts = GwOptions { loss, ..Default::default() };
        let a = fused_gromov_wasserstein(m.view(), c1.view(), c2.view(), Some(p.view()), Some(q.view()), alpha, &opts).unwrap();
        let b = fused_gromov_wasserstein(mp.view(), c1p.view(), c2p.view(), Some(pp.view()), Some(qp.view()), alpha, &opts).unwrap();
        prop_assert!((a.value - b.value).abs() <= 1e-9 * (1.0 + a.value.abs()), "fused {} vs {}", a.value, b.value);
        let a = semirelaxed_fused_gromov_wasserstein(m.view(), c1.view(), c2.view(), Some(p.view()), alpha, &opts).unwrap();
        let b = semirelaxed_fused_gromov_wasserstein(mp.view(), c1p.view(), c2p.view(), Some(pp.view()), alpha, &opts).unwrap();
        prop_assert!((a.value - b.value).abs() <= 1e-9 * (1.0 + a.value.abs()), "semi-relaxed {} vs {}", a.value, b.value);
    }

    /// Semi-relaxed GW relaxes the second marginal: started from exact GW's plan (feasible for
    /// it) it ends at most at GW's value, fused or not. From its own start p 1ᵀ / n2 it finds a
    /// local optimum that may lie above GW's.
    #[test]
    fn semirelaxed_at_most_gw_from_its_plan((c1, p, c2, q, loss) in problem(), seed in any::<u64>(), alpha in 0.0f64..1.0) {
        let m = features(c1.nrows(), c2.nrows(), seed);
        let opts = GwOptions { loss, ..Default::default() };
        let gw = gromov_wasserstein(c1.view(), c2.view(), Some(p.view()), Some(q.view()), &opts).unwrap();
        let sr = semirelaxed_gromov_wasserstein_from(c1.view(), c2.view(), Some(p.view()), Some(gw.plan.view()), &opts).unwrap();
        prop_assert!(sr.value <= gw.value + 1e-12, "srGW {} vs GW {}", sr.value, gw.value);
        let f = fused_gromov_wasserstein(m.view(), c1.view(), c2.view(), Some(p.view()), Some(q.view()), alpha, &opts).unwrap();
        let sf = GwSolver::new()
            .solve_semirelaxed_fused(m.view(), c1.view(), c2.view(), Some(p.view()), alpha, Some(f.plan.view()), &opts)
            .unwrap();
        prop_assert!(sf.value <= f.value + 1e-12, "srFGW {} vs FGW {}", sf.value, f.value);
    }

    /// Semi-relaxed plans carry p on their rows and report their column sums as q; the value
    /// is that of the plan and never above the start p 1ᵀ / n2; alpha = 1 is the plain solve.
    #[test]
    fn semirelaxed_plans_are_feasible((c1, p, c2, _q, loss) in problem(), seed in any::<u64>()) {
        let (n1, n2) = (c1.nrows(), c2.nrows());
        let opts = GwOptions { loss, ..Default::default() };
        let r = semirelaxed_gromov_wasserstein(c1.view(), c2.view(), Some(p.view()), &opts).unwrap();
        prop_assert!(r.converged);
        prop_assert!(r.plan.iter().all(|&v| v >= 0.0));
        let rows = r.plan.sum_axis(ndarray::Axis(1)) - &p;
        prop_assert!(rows.iter().all(|v| v.abs() <= 1e-9));
        let cols = r.plan.sum_axis(ndarray::Axis(0)) - &r.q;
        prop_assert!(cols.iter().all(|v| v.abs() <= 1e-15));
        let v = gw_value(c1.view(), c2.view(), r.plan.view(), loss).unwrap();
        prop_assert!((v - r.value).abs() <= 1e-12 * (1.0 + v.abs()));
        let start = Array2::from_shape_fn((n1, n2), |(i, _)| p[i] / n2 as f64);
        let v0 = gw_value(c1.view(), c2.view(), start.view(), loss).unwrap();
        prop_assert!(r.value <= v0 + 1e-12);
        let m = features(n1, n2, seed);
        let f = semirelaxed_fused_gromov_wasserstein(m.view(), c1.view(), c2.view(), Some(p.view()), 1.0, &opts).unwrap();
        prop_assert_eq!(f.value, r.value);
        prop_assert_eq!(&f.plan, &r.plan);
    }

    /// Entropic semi-relaxed plans keep p on their rows and stay finite for small epsilon.
    #[test]
    fn entropic_semirelaxed_plans_are_feasible((c1, p, c2, _q, loss) in problem(), eps in 0.002f64..0.2) {
        let opts = SemirelaxedEntropicOptions { epsilon: eps, loss, max_iter: 300, ..Default::default() };
        let r = entropic_semirelaxed_gromov_wasserstein(c1.view(), c2.view(), Some(p.view()), None, &opts).unwrap();
        prop_assert!(r.plan.iter().all(|v| v.is_finite() && *v >= 0.0));
        let rows = r.plan.sum_axis(ndarray::Axis(1)) - &p;
        prop_assert!(rows.iter().all(|v| v.abs() <= 1e-12));
        let v = gw_value(c1.view(), c2.view(), r.plan.view(), loss).unwrap();
        prop_assert!((v - r.value).abs() <= 1e-12 * (1.0 + v.abs()));
    }
}
