//! Barycenter termination and batch/sequential agreement on seeded random clouds.

use ndarray::Array2;
use unioma_ot::*;

fn cloud(n: usize, d: usize, seed: u64) -> Array2<f64> {
    let mut s = seed.wrapping_mul(0x9E3779B97F4A7C15) | 1;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let pts: Vec<f64> = (0..n * d).map(|_| next()).collect();
    let mut c = Array2::from_shape_fn((n, n), |(i, k)| {
        (0..d)
            .map(|t| (pts[i * d + t] - pts[k * d + t]).powi(2))
            .sum::<f64>()
            .sqrt()
    });
    let m = c.iter().fold(0.0f64, |a, &b| a.max(b));
    c /= m;
    c
}

/// The structures as barycenter inputs with uniform marginals.
fn uniform_inputs(cs: &[Array2<f64>]) -> Vec<BarycenterInput<'_>> {
    cs.iter()
        .map(|c| BarycenterInput {
            c: c.view(),
            p: None,
        })
        .collect()
}

/// Every start mode stops well before its cap at N = 96 (POT's default loop can run to its
/// 1000-iteration cap there), and the objective is consistent with the couplings.
#[test]
fn barycenter_terminates_in_every_mode() {
    let cs = [cloud(96, 2, 1), cloud(96, 3, 2), cloud(80, 2, 3)];
    let inputs = uniform_inputs(&cs);
    let w = [0.5, 0.3, 0.2];
    for start in [
        CouplingStart::Warm,
        CouplingStart::Cold,
        CouplingStart::Best,
    ] {
        let opts = BarycenterOptions {
            start,
            ..Default::default()
        };
        let r = gw_barycenter(&inputs, &w, 96, None, &opts).unwrap();
        assert!(r.converged, "{start:?} hit the cap");
        assert!(
            r.iterations < opts.max_iter,
            "{start:?}: {} iterations",
            r.iterations
        );
        let check: f64 = cs
            .iter()
            .zip(&r.couplings)
            .zip(&w)
            .map(|((c, t), w)| w * gw_value(r.c.view(), c.view(), t.view(), Loss::Square).unwrap())
            .sum();
        assert!((check - r.objective).abs() < 1e-10, "{start:?}");
    }
    // The weighted mean start with the identity coupling has objective sum_s w_s GW(mean, C_s):
    // the result never ends above the start.
    let warm = gw_barycenter(
        &inputs,
        &w,
        96,
        None,
        &BarycenterOptions {
            start: CouplingStart::Warm,
            max_iter: 1,
            ..Default::default()
        },
    )
    .unwrap();
    let more = gw_barycenter(
        &inputs,
        &w,
        96,
        None,
        &BarycenterOptions {
            start: CouplingStart::Warm,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(more.objective <= warm.objective + 1e-12);
}

/// The inputs' solves on rayon's threads or one after the other give the same barycenter, bit
/// for bit, in every mode and from the pairing start (each input's solver and state are its own).
#[test]
fn barycenter_is_the_same_in_parallel_and_serially() {
    let cs = [
        cloud(64, 2, 4),
        cloud(64, 3, 5),
        cloud(64, 2, 6),
        cloud(64, 3, 7),
    ];
    let inputs = uniform_inputs(&cs);
    let w = [0.4, 0.3, 0.2, 0.1];
    let pairing = Array2::<f64>::eye(64) / 64.0;
    let starts = vec![Some(pairing.view()); cs.len()];
    for start in [
        CouplingStart::Warm,
        CouplingStart::Cold,
        CouplingStart::Best,
    ] {
        let run = |parallel: bool, from: &[Option<ndarray::ArrayView2<'_, f64>>]| {
            let opts = BarycenterOptions {
                start,
                parallel,
                ..Default::default()
            };
            gw_barycenter_from(&inputs, &w, 64, None, from, &opts).unwrap()
        };
        for from in [&[][..], &starts[..]] {
            let (par, ser) = (run(true, from), run(false, from));
            assert_eq!(par.c, ser.c, "{start:?}");
            assert_eq!(par.couplings, ser.couplings, "{start:?}");
            assert_eq!(par.objective, ser.objective, "{start:?}");
        }
    }
}

#[test]
fn batch_equals_sequential_and_is_deterministic() {
    let cs: Vec<Array2<f64>> = (0..6)
        .map(|s| cloud(40 + 5 * s, 2 + s % 2, 10 + s as u64))
        .collect();
    let problems: Vec<GwProblem> = cs
        .windows(2)
        .map(|w| GwProblem::new(w[0].view(), w[1].view()))
        .collect();
    let opts = GwOptions::default();
    let batch = solve_batch(&problems, &opts);
    let again = solve_batch(&problems, &opts);
    for ((pb, b), a) in problems.iter().zip(&batch).zip(&again) {
        let seq = gromov_wasserstein(pb.c1, pb.c2, None, None, &opts).unwrap();
        let b = b.as_ref().unwrap();
        assert_eq!(b.value, seq.value);
        assert_eq!(b.plan, seq.plan);
        assert_eq!(b.value, a.as_ref().unwrap().value);
    }
}

/// Unequal sizes with uniform masses go through the network simplex; the plan is feasible and
/// the solver reuses its warm basis without error across repeated solves.
#[test]
fn network_simplex_path_and_solver_reuse() {
    let (a, b) = (cloud(30, 2, 5), cloud(45, 3, 6));
    let mut solver = GwSolver::new();
    let first = solver
        .solve(a.view(), b.view(), None, None, None, &GwOptions::default())
        .unwrap();
    let second = solver
        .solve(a.view(), b.view(), None, None, None, &GwOptions::default())
        .unwrap();
    assert_eq!(first.value, second.value);
    let rows = first.plan.sum_axis(ndarray::Axis(1));
    let cols = first.plan.sum_axis(ndarray::Axis(0));
    assert!(rows.iter().all(|r| (r - 1.0 / 30.0).abs() < 1e-12));
    assert!(cols.iter().all(|c| (c - 1.0 / 45.0).abs() < 1e-12));
    // Warm start from its own optimum: no further descent.
    let warm = solver
        .solve(
            a.view(),
            b.view(),
            None,
            None,
            Some(first.plan.view()),
            &GwOptions::default(),
        )
        .unwrap();
    assert!(warm.value <= first.value + 1e-12);
}

/// Fused and semi-relaxed batches give each problem's one-shot result, bit for bit, whatever
/// the order the threads take them in; a bad problem fails alone.
#[test]
fn fused_and_semirelaxed_batches_match_one_shot_solves() {
    let cs: Vec<Array2<f64>> = (0..6)
        .map(|s| cloud(10 + 3 * s, 2, 40 + s as u64))
        .collect();
    let ms: Vec<Array2<f64>> = cs
        .windows(2)
        .map(|w| {
            Array2::from_shape_fn((w[0].nrows(), w[1].nrows()), |(i, j)| {
                ((i * 13 + j * 7) % 11) as f64 / 10.0
            })
        })
        .collect();
    let opts = GwOptions::default();
    let mut fused: Vec<FusedGwProblem> = cs
        .windows(2)
        .zip(&ms)
        .enumerate()
        .map(|(k, (w, m))| FusedGwProblem::new(m.view(), w[0].view(), w[1].view(), 0.2 * k as f64))
        .collect();
    fused[2].alpha = 2.0;
    let out = solve_fused_batch(&fused, &opts);
    for (k, (pb, r)) in fused.iter().zip(&out).enumerate() {
        let seq = fused_gromov_wasserstein(pb.m, pb.c1, pb.c2, None, None, pb.alpha, &opts);
        assert_eq!(r, &seq, "problem {k}");
        assert_eq!(r.is_err(), k == 2, "problem {k}");
    }
    let relaxed: Vec<SemirelaxedProblem> = cs
        .windows(2)
        .zip(&ms)
        .enumerate()
        .map(|(k, (w, m))| SemirelaxedProblem {
            m: (k % 2 == 1).then(|| m.view()),
            alpha: 0.5,
            ..SemirelaxedProblem::new(w[0].view(), w[1].view())
        })
        .collect();
    let out = solve_semirelaxed_batch(&relaxed, &opts);
    for (pb, r) in relaxed.iter().zip(&out) {
        let seq = match pb.m {
            Some(m) => semirelaxed_fused_gromov_wasserstein(m, pb.c1, pb.c2, None, pb.alpha, &opts),
            None => semirelaxed_gromov_wasserstein(pb.c1, pb.c2, None, &opts),
        };
        assert_eq!(r.as_ref().unwrap(), &seq.unwrap());
    }
}
