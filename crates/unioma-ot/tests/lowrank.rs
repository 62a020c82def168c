//! Low-rank GW on point clouds: POT's runs (`tests/fixtures/pot/lowrank_*`, made by
//! `tests/fixtures/make_lowrank_fixtures.py`), exact GW on the same clouds, invariances,
//! marginals, and the typed errors.
//!
//! The figures each test measures are printed (`cargo test -- --nocapture` shows them).

use ndarray::{array, s, Array1, Array2, ArrayView2, Axis};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use unioma_ot::*;

mod pot;

use pot::{dir, expected, mat, vec1};

/// The low-rank cases, sorted.
fn cases() -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir(""))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("lowrank_"))
        .collect();
    v.sort();
    assert!(v.len() >= 8, "low-rank fixtures missing: {v:?}");
    v
}

/// A fixture case: clouds, weights, POT's start, and its options as ours.
struct Case {
    xs: Array2<f64>,
    xt: Array2<f64>,
    a: Array1<f64>,
    b: Array1<f64>,
    q0: Array2<f64>,
    r0: Array2<f64>,
    g0: Array1<f64>,
    opts: LowRankOptions,
    e: Value,
}

fn load(case: &str) -> Case {
    let e = expected(case);
    let o = &e["options"];
    let opts = LowRankOptions {
        rank: Some(e["rank"].as_u64().unwrap() as usize),
        reg: o["reg"].as_f64().unwrap(),
        rescale_cost: o["rescale_cost"].as_bool().unwrap(),
        stop_thr: o["stopThr"].as_f64().unwrap(),
        stop_thr_dykstra: o["stopThr_dykstra"].as_f64().unwrap(),
        max_iter: o["numItermax"].as_u64().unwrap() as usize,
        ..Default::default()
    };
    Case {
        xs: mat(case, "xs.npy"),
        xt: mat(case, "xt.npy"),
        a: vec1(case, "a.npy"),
        b: vec1(case, "b.npy"),
        q0: mat(case, "Q0.npy"),
        r0: mat(case, "R0.npy"),
        g0: vec1(case, "g0.npy"),
        opts,
        e,
    }
}

impl Case {
    fn solve(&self, opts: &LowRankOptions) -> LowRankGwResult {
        lowrank_gromov_wasserstein_samples(
            self.xs.view(),
            self.xt.view(),
            Some(self.a.view()),
            Some(self.b.view()),
            opts,
        )
        .unwrap()
    }
    fn solve_from_pot_start(&self) -> LowRankGwResult {
        let start = LowRankStart {
            q: self.q0.view(),
            r: self.r0.view(),
            g: self.g0.view(),
        };
        lowrank_gromov_wasserstein_samples_from(
            self.xs.view(),
            self.xt.view(),
            Some(self.a.view()),
            Some(self.b.view()),
            start,
            &self.opts,
        )
        .unwrap()
    }
}

fn sqdist(x: ArrayView2<'_, f64>) -> Array2<f64> {
    let n = x.nrows();
    Array2::from_shape_fn((n, n), |(i, k)| {
        let d = &x.row(i) - &x.row(k);
        d.dot(&d)
    })
}

fn max_abs_diff<D: ndarray::Dimension>(
    x: &ndarray::Array<f64, D>,
    y: &ndarray::Array<f64, D>,
) -> f64 {
    x.iter()
        .zip(y.iter())
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
}

/// `|P 1 - a|_1 + |Pᵀ 1 - b|_1`, the quantity Dykstra's threshold bounds.
fn marginal_l1(r: &LowRankGwResult, a: &Array1<f64>, b: &Array1<f64>) -> f64 {
    let (rows, cols) = r.marginals();
    (&rows - a).mapv(f64::abs).sum() + (&cols - b).mapv(f64::abs).sum()
}

/// `Qᵀ 1 = Rᵀ 1 = g`, `g >= alpha`, entries positive: the structure of the low-rank couplings
/// (`g` sums to `sum Q`, which is 1 within the L1 error of `Q 1`).
fn check_structure(r: &LowRankGwResult, opts: &LowRankOptions) {
    let alpha = opts.alpha;
    assert!(r.q.iter().chain(r.r.iter()).all(|&v| v > 0.0));
    assert!(r.g.iter().all(|&v| v >= alpha));
    let n_floor = (r.q.nrows().max(r.r.nrows()) as f64) * 1e-16;
    assert!(max_abs_diff(&r.q.sum_axis(Axis(0)), &r.g) <= 1e-12 + n_floor);
    assert!(max_abs_diff(&r.r.sum_axis(Axis(0)), &r.g) <= 1e-12 + n_floor);
    assert!((r.g.sum() - 1.0).abs() <= opts.stop_thr_dykstra);
}

/// `W2²` between the 1-d distributions `sum_i p_i δ(s_i)` and `sum_j q_j δ(t_j)` (the
/// monotone coupling).
fn w2_1d(s: &Array1<f64>, p: &Array1<f64>, t: &Array1<f64>, q: &Array1<f64>) -> f64 {
    let order = |x: &Array1<f64>| {
        let mut o: Vec<usize> = (0..x.len()).collect();
        o.sort_by(|&i, &j| x[i].total_cmp(&x[j]));
        o
    };
    let (os, ot) = (order(s), order(t));
    let (mut i, mut j) = (0, 0);
    let (mut ri, mut rj) = (p[os[0]], q[ot[0]]);
    let mut total = 0.0;
    while i < os.len() && j < ot.len() {
        let w = ri.min(rj);
        total += w * (s[os[i]] - t[ot[j]]).powi(2);
        ri -= w;
        rj -= w;
        if ri <= 0.0 {
            i += 1;
            if i < os.len() {
                ri = p[os[i]];
            }
        }
        if rj <= 0.0 {
            j += 1;
            if j < ot.len() {
                rj = q[ot[j]];
            }
        }
    }
    total
}

/// A lower bound on the square-loss GW objective of every coupling with marginals `p`, `q`:
/// by Jensen, `sum_kl (C1_ik - C2_jl)² P_kl >= ((C1 p)_i - (C2 q)_j)²`, so
/// `GW(P) >= sum_ij P_ij ((C1 p)_i - (C2 q)_j)² >= W2²` of the two 1-d laws.
fn gw_lower_bound(c1: &Array2<f64>, c2: &Array2<f64>, p: &Array1<f64>, q: &Array1<f64>) -> f64 {
    w2_1d(&c1.dot(p), p, &c2.dot(q), q)
}

#[test]
fn follows_pot_from_its_start() {
    for case in cases() {
        let c = load(&case);
        let r = c.solve_from_pot_start();
        let pot = c.e["value_of_plan"].as_f64().unwrap();
        let gap = (r.value - pot) / pot.abs();
        let dq = max_abs_diff(&r.q, &mat(&case, "Q.npy"));
        let dr = max_abs_diff(&r.r, &mat(&case, "R.npy"));
        let dg = max_abs_diff(&r.g, &vec1(&case, "g.npy"));
        let l1 = marginal_l1(&r, &c.a, &c.b);
        eprintln!(
            "{case}: ours {:.10} POT {pot:.10} relative gap {gap:+.1e}; max |dQ| {dq:.1e} |dR| {dr:.1e} \
             |dg| {dg:.1e}; {} iterations ({} Dykstra); marginal L1 {l1:.2e} (POT {:.2e})",
            r.value,
            r.iterations,
            r.dykstra_iterations,
            c.e["marginal_l1"].as_f64().unwrap()
        );
        // The same start and the same updates: the two runs differ by rounding only.
        assert!(gap.abs() <= 1e-9, "{case}: ours {} vs POT {pot}", r.value);
        assert!(dq.max(dr).max(dg) <= 1e-9, "{case}: factors differ");
        assert_eq!(
            r.converged,
            !c.e["pot_warned_not_converged"].as_bool().unwrap(),
            "{case}"
        );
        assert!(l1 <= c.opts.stop_thr_dykstra, "{case}: marginal L1 {l1}");
        check_structure(&r, &c.opts);
    }
}

#[test]
fn own_start_reaches_pot_values() {
    for case in cases() {
        let c = load(&case);
        let pot = c.e["value_of_plan"].as_f64().unwrap();
        let mut values: Vec<f64> = (0..5)
            .map(|seed| {
                let r = c.solve(&LowRankOptions { seed, ..c.opts });
                assert!(marginal_l1(&r, &c.a, &c.b) <= c.opts.stop_thr_dykstra);
                check_structure(&r, &c.opts);
                r.value
            })
            .collect();
        values.sort_by(f64::total_cmp);
        let (best, median) = (values[0], values[2]);
        eprintln!(
            "{case}: POT {pot:.6}, ours over seeds 0..5: best {best:.6} ({:+.1}%), median {median:.6} ({:+.1}%)",
            100.0 * (best - pot) / pot.abs(),
            100.0 * (median - pot) / pot.abs()
        );
        // Other random starts end at other local optima: the median of five may sit a little
        // above POT's single run (by at most 0.7% here), the best of five is lower.
        assert!(
            median <= pot + 0.02 * pot.abs(),
            "{case}: median {median} vs POT {pot}"
        );
        assert!(
            best <= pot + 1e-9 * pot.abs(),
            "{case}: best {best} vs POT {pot}"
        );
    }
}

#[test]
fn value_is_the_objective_of_the_plan() {
    for case in cases() {
        let c = load(&case);
        let r = c.solve(&c.opts);
        let plan = r.plan();
        let (d1, d2) = (sqdist(c.xs.view()), sqdist(c.xt.view()));
        let [sa, sb] = r.cost_scales;
        let used = gw_value(
            (&d1 * sa).view(),
            (&d2 * sb).view(),
            plan.view(),
            Loss::Square,
        )
        .unwrap();
        let raw = gw_value(d1.view(), d2.view(), plan.view(), Loss::Square).unwrap();
        assert!(
            (used - r.value_quad).abs() <= 1e-10 * used.abs(),
            "{case}: {used} vs {}",
            r.value_quad
        );
        assert!(
            (raw - r.value_unscaled).abs() <= 1e-10 * raw.abs(),
            "{case}: {raw} vs {}",
            r.value_unscaled
        );
        let entropy: f64 =
            r.q.iter()
                .chain(r.r.iter())
                .chain(r.g.iter())
                .map(|&v| v * (v + 1e-16).ln())
                .sum();
        let value = r.value_quad + c.opts.reg * entropy;
        assert!(
            (value - r.value).abs() <= 1e-12 * (1.0 + value.abs()),
            "{case}"
        );
        if !c.opts.rescale_cost {
            assert_eq!(r.cost_scales, [1.0, 1.0]);
            assert!((r.value_unscaled - r.value_quad).abs() <= 1e-12 * r.value_quad.abs());
        }
        // The marginals of the dense plan are those reported without forming it.
        let (rows, cols) = r.marginals();
        assert!(max_abs_diff(&plan.sum_axis(Axis(1)), &rows) <= 1e-15);
        assert!(max_abs_diff(&plan.sum_axis(Axis(0)), &cols) <= 1e-15);
    }
}

#[test]
fn marginals_within_dykstra_threshold() {
    let c = load("lowrank_120x80_r8_2d3d_nonuniform");
    for thr in [1e-3, 1e-6, 1e-9] {
        let opts = LowRankOptions {
            stop_thr_dykstra: thr,
            ..c.opts
        };
        let r = c.solve(&opts);
        let l1 = marginal_l1(&r, &c.a, &c.b);
        eprintln!(
            "threshold {thr:.0e}: marginal L1 error {l1:.2e}, {} projections not converged",
            r.dykstra_unconverged
        );
        assert_eq!(r.dykstra_unconverged, 0);
        assert!(l1 <= thr, "threshold {thr}: {l1}");
        check_structure(&r, &opts);
    }
}

/// Gaussian blobs (a cloud with structure) or uniform points in `[-1, 1]^d`.
fn cloud(rng: &mut ChaCha8Rng, n: usize, d: usize, blobs: bool) -> Array2<f64> {
    if !blobs {
        return Array2::from_shape_fn((n, d), |_| rng.random_range(-1.0..1.0));
    }
    Array2::from_shape_fn((n, d), |(i, t)| {
        let (centre, width) = if i < n / 3 { (2.0, 0.3) } else { (-2.0, 0.6) };
        let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random());
        let normal = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        (if t == 0 { centre } else { 0.0 }) + width * normal
    })
}

fn masses(rng: &mut ChaCha8Rng, n: usize) -> Array1<f64> {
    let w = Array1::from_shape_fn(n, |_| rng.random_range(0.2..1.0));
    let s = w.sum();
    w / s
}

#[test]
fn against_exact_gw() {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    // (n, structured, rank). Each instance is solved with POT's stopping rule and with a
    // tighter one: POT's rule stops once the iterates move little, which also happens on the
    // way out of the product coupling a bᵀ.
    let runs = [
        (48, false, 48),
        (48, true, 48),
        (64, true, 16),
        (64, false, 16),
        (128, true, 32),
        (128, false, 32),
        (256, true, 32),
        (512, true, 16),
    ];
    for (n, blobs, rank) in runs {
        let xs = cloud(&mut rng, n, 2, blobs);
        let xt = cloud(&mut rng, n, 3, blobs);
        let a = masses(&mut rng, n);
        let b = Array1::from_elem(n, 1.0 / n as f64);
        let pot_rule = LowRankOptions {
            rank: Some(rank),
            ..Default::default()
        };
        let tight = LowRankOptions {
            stop_thr: 1e-12,
            max_iter: 2000,
            ..pot_rule
        };
        let solve = |opts: &LowRankOptions| {
            lowrank_gromov_wasserstein_samples(xs.view(), xt.view(), Some(a.view()), None, opts)
                .unwrap()
        };
        let (lr_pot, lr) = (solve(&pot_rule), solve(&tight));
        let [sa, sb] = lr.cost_scales;
        let (c1, c2) = (sqdist(xs.view()) * sa, sqdist(xt.view()) * sb);
        let exact = gromov_wasserstein(
            c1.view(),
            c2.view(),
            Some(a.view()),
            Some(b.view()),
            &GwOptions::default(),
        )
        .unwrap();
        let lb = gw_lower_bound(&c1, &c2, &a, &b);
        let gap = |r: &LowRankGwResult| (r.value_quad - exact.value) / exact.value;
        eprintln!(
            "n {n} {} rank {rank}: exact (CG) {:.5}, lower bound {lb:.5}; low-rank {:.5} (gap \
             {:+.3}, {} iterations) with stop 1e-12 and 2000 iterations, {:.5} (gap {:+.3}, {} \
             iterations) with POT's stop",
            if blobs { "blobs" } else { "uniform" },
            exact.value,
            lr.value_quad,
            gap(&lr),
            lr.iterations,
            lr_pot.value_quad,
            gap(&lr_pot),
            lr_pot.iterations,
        );
        // All three are objectives of couplings: above the lower bound of their marginals.
        assert!(lb <= exact.value * (1.0 + 1e-12));
        for r in [&lr, &lr_pot] {
            let (p, q) = r.marginals();
            assert!(gw_lower_bound(&c1, &c2, &p, &q) <= r.value_quad * (1.0 + 1e-12));
        }
        // CG from a bᵀ finds a local optimum; full-rank runs can end below it. Uniform clouds
        // have no cluster structure for a few product blocks to follow.
        let bound = match (blobs, rank == n) {
            (_, true) => 0.1,
            (true, false) => 0.4,
            (false, false) => 2.0,
        };
        assert!(
            gap(&lr).abs() <= bound,
            "n {n} rank {rank}: gap {}",
            gap(&lr)
        );
    }
}

fn config(cases: u32) -> Config {
    Config {
        cases,
        rng_seed: RngSeed::Fixed(0x5eed_u64),
        failure_persistence: None,
        ..Config::default()
    }
}

fn points(n: std::ops::Range<usize>, d: usize) -> impl Strategy<Value = Array2<f64>> {
    n.prop_flat_map(move |n| prop::collection::vec(-1.0f64..1.0, n * d))
        .prop_map(move |v| {
            let n = v.len() / d;
            Array2::from_shape_vec((n, d), v).unwrap()
        })
}

fn weights(n: usize) -> impl Strategy<Value = Array1<f64>> {
    prop::collection::vec(0.1f64..1.0, n).prop_map(|w| {
        let s: f64 = w.iter().sum();
        Array1::from_iter(w.into_iter().map(|x| x / s))
    })
}

/// A positive start of rank `r` drawn from `seed`.
fn start(n: usize, m: usize, r: usize, seed: u64) -> (Array2<f64>, Array2<f64>, Array1<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draw = |rows: usize, cols: usize| {
        Array2::from_shape_fn((rows, cols), |_| rng.random_range(0.5..1.5))
    };
    let (q, rr, g) = (draw(n, r), draw(m, r), draw(1, r));
    let g = g.row(0).to_owned();
    (q, rr, &g / g.sum())
}

fn shuffle(n: usize, seed: u64) -> Vec<usize> {
    let mut perm: Vec<usize> = (0..n).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for i in (1..n).rev() {
        perm.swap(i, rng.random_range(0..=i));
    }
    perm
}

fn rows(x: &Array2<f64>, perm: &[usize]) -> Array2<f64> {
    x.select(Axis(0), perm)
}

fn solve_from(
    xs: &Array2<f64>,
    xt: &Array2<f64>,
    a: &Array1<f64>,
    st: &(Array2<f64>, Array2<f64>, Array1<f64>),
    opts: &LowRankOptions,
) -> LowRankGwResult {
    let start = LowRankStart {
        q: st.0.view(),
        r: st.1.view(),
        g: st.2.view(),
    };
    lowrank_gromov_wasserstein_samples_from(xs.view(), xt.view(), Some(a.view()), None, start, opts)
        .unwrap()
}

/// Options for the invariance tests: tight projections, so each iterate is a function of the
/// previous one up to rounding and not of where Dykstra's stopping test happened to fall.
fn invariance_opts() -> LowRankOptions {
    LowRankOptions {
        stop_thr_dykstra: 1e-11,
        max_iter: 200,
        rescale_cost: false,
        ..Default::default()
    }
}

proptest! {
    #![proptest_config(config(24))]

    /// Relabelling the samples (with the start's rows) relabels the factors and keeps the value.
    #[test]
    fn permutation_equivariant(
        (xs, a) in points(4..24, 2).prop_flat_map(|x| { let n = x.nrows(); (Just(x), weights(n)) }),
        xt in points(4..20, 3),
        rank in 1usize..4,
        seed in any::<u64>(),
    ) {
        let (n, m) = (xs.nrows(), xt.nrows());
        let st = start(n, m, rank, seed);
        let opts = invariance_opts();
        let base = solve_from(&xs, &xt, &a, &st, &opts);
        let (ps, pt) = (shuffle(n, seed ^ 1), shuffle(m, seed ^ 2));
        let st_p = (rows(&st.0, &ps), rows(&st.1, &pt), st.2.clone());
        let perm = solve_from(&rows(&xs, &ps), &rows(&xt, &pt), &a.select(Axis(0), &ps), &st_p, &opts);
        let tol = 1e-8 * base.value.abs().max(1e-3);
        prop_assert!((perm.value - base.value).abs() <= tol, "{} vs {}", perm.value, base.value);
        prop_assert!(max_abs_diff(&perm.q, &rows(&base.q, &ps)) <= 1e-8);
        prop_assert!(max_abs_diff(&perm.r, &rows(&base.r, &pt)) <= 1e-8);
        prop_assert_eq!(perm.iterations, base.iterations);
    }

    /// Rotating and translating either cloud leaves its distances, hence the solve, unchanged
    /// (with `rescale_cost` off: POT's scale is read from the raw coordinates).
    #[test]
    fn rigid_motion_invariant(
        (xs, a) in points(4..24, 2).prop_flat_map(|x| { let n = x.nrows(); (Just(x), weights(n)) }),
        xt in points(4..20, 3),
        angle in 0.0f64..std::f64::consts::TAU,
        shift in prop::array::uniform3(-50.0f64..50.0),
        rank in 1usize..4,
        seed in any::<u64>(),
    ) {
        let (n, m) = (xs.nrows(), xt.nrows());
        let st = start(n, m, rank, seed);
        let opts = invariance_opts();
        let base = solve_from(&xs, &xt, &a, &st, &opts);
        let (c, s) = (angle.cos(), angle.sin());
        let rot2 = array![[c, -s], [s, c]];
        let rot3 = array![[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]];
        let xs_m = xs.dot(&rot2.t()) + &array![shift[0], shift[1]];
        let xt_m = xt.dot(&rot3.t()) + &array![shift[2], shift[0], -shift[1]];
        let moved = solve_from(&xs_m, &xt_m, &a, &st, &opts);
        let tol = 1e-8 * base.value.abs().max(1e-3);
        prop_assert!((moved.value - base.value).abs() <= tol, "{} vs {}", moved.value, base.value);
        prop_assert!(max_abs_diff(&moved.q, &base.q) <= 1e-8);
        prop_assert!(max_abs_diff(&moved.g, &base.g) <= 1e-8);
    }

    /// Any marginals, sizes and rank up to min(n, m) (the default): a low-rank coupling of
    /// `a` and `b` within the Dykstra threshold, and the value of its own plan.
    #[test]
    fn couplings_for_any_marginals(
        (xs, a) in points(2..20, 2).prop_flat_map(|x| { let n = x.nrows(); (Just(x), weights(n)) }),
        (xt, b) in points(2..20, 3).prop_flat_map(|x| { let n = x.nrows(); (Just(x), weights(n)) }),
        full in any::<bool>(),
        thr in prop::sample::select(vec![1e-3, 1e-8]),
        seed in any::<u64>(),
    ) {
        let (n, m) = (xs.nrows(), xt.nrows());
        let rank = if full { None } else { Some(1 + (seed as usize) % n.min(m)) };
        let opts = LowRankOptions { rank, stop_thr_dykstra: thr, seed, ..Default::default() };
        let r = lowrank_gromov_wasserstein_samples(xs.view(), xt.view(), Some(a.view()), Some(b.view()), &opts).unwrap();
        prop_assert_eq!(r.g.len(), rank.unwrap_or(n.min(m)));
        prop_assert_eq!((r.q.dim(), r.r.dim()), ((n, r.g.len()), (m, r.g.len())));
        if r.dykstra_unconverged == 0 {
            prop_assert!(marginal_l1(&r, &a, &b) <= thr);
        }
        check_structure(&r, &opts);
        let [sa, sb] = r.cost_scales;
        let v = gw_value((sqdist(xs.view()) * sa).view(), (sqdist(xt.view()) * sb).view(), r.plan().view(), Loss::Square).unwrap();
        prop_assert!((v - r.value).abs() <= 1e-10 * v.abs().max(1e-6));
    }
}

#[test]
fn same_seed_same_answer_and_theory_step() {
    let c = load("lowrank_40x30_r3_2d3d_nonuniform");
    let (r1, r2) = (c.solve(&c.opts), c.solve(&c.opts));
    assert_eq!(r1, r2);
    let other = c.solve(&LowRankOptions { seed: 1, ..c.opts });
    assert_ne!(r1.q, other.q);
    // The paper's fixed step 1/(2L) with alpha 1e-10 is about 1e-40: the iterate stays at the
    // projection of the start, a coupling all the same.
    let opts = LowRankOptions {
        gamma_init: "theory".parse().unwrap(),
        max_iter: 5,
        ..c.opts
    };
    let t = c.solve(&opts);
    assert_eq!(t.iterations, 5);
    assert!(marginal_l1(&t, &c.a, &c.b) <= opts.stop_thr_dykstra);
    check_structure(&t, &opts);
    assert!(matches!(
        "best".parse::<GammaInit>(),
        Err(OtError::InvalidOption {
            name: "gamma_init",
            ..
        })
    ));
}

#[test]
fn degenerate_clouds() {
    // One point per side, identical points, no coordinates: a rank-1 coupling of value 0.
    let one = Array2::<f64>::zeros((1, 2));
    let r =
        lowrank_gromov_wasserstein_samples(one.view(), one.view(), None, None, &Default::default())
            .unwrap();
    assert!((r.plan()[[0, 0]] - 1.0).abs() <= 1e-15);
    assert!(r.value.abs() <= 1e-15);
    let same = Array2::<f64>::from_elem((5, 3), 0.7);
    let flat = Array2::<f64>::zeros((4, 0));
    let r = lowrank_gromov_wasserstein_samples(
        same.view(),
        flat.view(),
        None,
        None,
        &Default::default(),
    )
    .unwrap();
    assert!(r.value.abs() <= 1e-15);
    assert!(marginal_l1(&r, &Array1::from_elem(5, 0.2), &Array1::from_elem(4, 0.25)) <= 1e-3);
}

#[test]
fn bad_input_is_a_typed_error() {
    let xs = array![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]];
    let xt = array![[0.0], [1.0], [3.0]];
    let run = |xs: &Array2<f64>,
               xt: &Array2<f64>,
               a: Option<&Array1<f64>>,
               opts: LowRankOptions| {
        lowrank_gromov_wasserstein_samples(xs.view(), xt.view(), a.map(|v| v.view()), None, &opts)
    };
    let ok = LowRankOptions {
        rank: Some(2),
        ..Default::default()
    };
    assert!(run(&xs, &xt, None, ok).is_ok());

    let mut nan = xs.clone();
    nan[[2, 1]] = f64::NAN;
    assert!(matches!(
        run(&nan, &xt, None, ok),
        Err(OtError::NonFinite {
            name: "xs",
            index: (2, 1),
            ..
        })
    ));
    let mut inf = xt.clone();
    inf[[1, 0]] = f64::INFINITY;
    assert!(matches!(
        run(&xs, &inf, None, ok),
        Err(OtError::NonFinite {
            name: "xt",
            index: (1, 0),
            ..
        })
    ));
    let empty = Array2::<f64>::zeros((0, 2));
    assert!(matches!(
        run(&empty, &xt, None, ok),
        Err(OtError::Empty { name: "xs" })
    ));

    let short = array![0.5, 0.5];
    assert!(matches!(
        run(&xs, &xt, Some(&short), ok),
        Err(OtError::ShapeMismatch {
            name: "a",
            got: 2,
            expected: 4,
            ..
        })
    ));
    let negative = array![0.5, 0.6, -0.2, 0.1];
    assert!(matches!(
        run(&xs, &xt, Some(&negative), ok),
        Err(OtError::NonPositiveMass {
            name: "a",
            index: 2,
            ..
        })
    ));
    let heavy = array![0.5, 0.5, 0.5, 0.5];
    assert!(matches!(
        run(&xs, &xt, Some(&heavy), ok),
        Err(OtError::NotNormalised { name: "a", .. })
    ));

    let option = |opts: LowRankOptions| match run(&xs, &xt, None, opts) {
        Err(OtError::InvalidOption { name, .. }) => name,
        other => panic!("expected an option error, got {other:?}"),
    };
    assert_eq!(
        option(LowRankOptions {
            rank: Some(0),
            ..ok
        }),
        "rank"
    );
    assert_eq!(
        option(LowRankOptions {
            rank: Some(4),
            ..ok
        }),
        "rank"
    ); // above min(4, 3)
    for alpha in [0.0, -1e-3, f64::NAN, 0.6] {
        assert_eq!(option(LowRankOptions { alpha, ..ok }), "alpha"); // 0.6 > 1/rank
    }
    assert!(run(&xs, &xt, None, LowRankOptions { alpha: 0.5, ..ok }).is_ok());
    for reg in [-0.1, f64::INFINITY] {
        assert_eq!(option(LowRankOptions { reg, ..ok }), "reg");
    }
    assert_eq!(
        option(LowRankOptions {
            stop_thr: -1.0,
            ..ok
        }),
        "stop_thr"
    );
    assert_eq!(
        option(LowRankOptions {
            stop_thr_dykstra: f64::NAN,
            ..ok
        }),
        "stop_thr_dykstra"
    );
    assert_eq!(option(LowRankOptions { max_iter: 0, ..ok }), "max_iter");
    assert_eq!(
        option(LowRankOptions {
            max_iter_dykstra: 0,
            ..ok
        }),
        "max_iter_dykstra"
    );

    // Starts: shape, positivity, finiteness, rank.
    let (q0, r0, g0) = start(4, 3, 2, 5);
    let from = |q: &Array2<f64>, r: &Array2<f64>, g: &Array1<f64>, opts: LowRankOptions| {
        let st = LowRankStart {
            q: q.view(),
            r: r.view(),
            g: g.view(),
        };
        lowrank_gromov_wasserstein_samples_from(xs.view(), xt.view(), None, None, st, &opts)
    };
    let free = LowRankOptions::default();
    assert!(from(&q0, &r0, &g0, free).is_ok());
    let q_bad = q0.slice(s![..3, ..]).to_owned();
    assert!(matches!(
        from(&q_bad, &r0, &g0, free),
        Err(OtError::MatrixShape {
            name: "start.q",
            rows: 3,
            cols: 2,
            ..
        })
    ));
    let r_bad = Array2::from_elem((3, 3), 0.1);
    assert!(matches!(
        from(&q0, &r_bad, &g0, free),
        Err(OtError::MatrixShape {
            name: "start.r",
            ..
        })
    ));
    let mut q_zero = q0.clone();
    q_zero[[1, 1]] = 0.0;
    assert!(matches!(
        from(&q_zero, &r0, &g0, free),
        Err(OtError::InvalidOption {
            name: "start.q",
            ..
        })
    ));
    let mut g_nan = g0.clone();
    g_nan[0] = f64::NAN;
    assert!(matches!(
        from(&q0, &r0, &g_nan, free),
        Err(OtError::NonFinite {
            name: "start.g",
            ..
        })
    ));
    assert_eq!(
        match from(
            &q0,
            &r0,
            &g0,
            LowRankOptions {
                rank: Some(3),
                ..free
            }
        ) {
            Err(OtError::InvalidOption { name, .. }) => name,
            other => panic!("{other:?}"),
        },
        "rank"
    );

    // Coordinates whose squared distances overflow f64.
    let huge = &xs * 1e160;
    assert!(matches!(
        run(&huge, &xt, None, ok),
        Err(OtError::Numerical { .. })
    ));
    // A cloud of diameter 1e-3: POT's step 10 / G² grows without bound as the costs shrink,
    // and the projection breaks down (POT returns NaN there).
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (small_s, small_t) = (
        cloud(&mut rng, 50, 2, false) * 1e-3,
        cloud(&mut rng, 40, 3, false) * 1e-3,
    );
    let small = LowRankOptions {
        rank: Some(5),
        ..Default::default()
    };
    assert!(matches!(
        run(&small_s, &small_t, None, small),
        Err(OtError::Numerical { .. })
    ));
    assert!(run(&(small_s * 1e3), &(small_t * 1e3), None, small).is_ok());
}
