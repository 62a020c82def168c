//! Bad input gets a typed error, never a panic.

use ndarray::{array, Array1, Array2};
use unioma_ot::*;

fn c3() -> Array2<f64> {
    array![[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]]
}

fn gw(
    c1: &Array2<f64>,
    c2: &Array2<f64>,
    p: Option<&Array1<f64>>,
    q: Option<&Array1<f64>>,
    loss: Loss,
) -> Result<GwResult> {
    let opts = GwOptions {
        loss,
        ..Default::default()
    };
    gromov_wasserstein(
        c1.view(),
        c2.view(),
        p.map(|v| v.view()),
        q.map(|v| v.view()),
        &opts,
    )
}

#[test]
fn shape_errors() {
    let rect = Array2::<f64>::zeros((2, 3));
    assert!(matches!(
        gw(&rect, &c3(), None, None, Loss::Square),
        Err(OtError::NotSquare {
            name: "C1",
            rows: 2,
            cols: 3
        })
    ));
    let empty = Array2::<f64>::zeros((0, 0));
    assert!(matches!(
        gw(&c3(), &empty, None, None, Loss::Square),
        Err(OtError::Empty { name: "C2" })
    ));
    let p = array![0.5, 0.5];
    assert!(matches!(
        gw(&c3(), &c3(), Some(&p), None, Loss::Square),
        Err(OtError::ShapeMismatch {
            name: "p",
            got: 2,
            expected: 3,
            ..
        })
    ));
}

#[test]
fn value_errors() {
    let mut bad = c3();
    bad[[1, 2]] = f64::NAN;
    let e = gw(&bad, &c3(), None, None, Loss::Square).unwrap_err();
    assert!(
        matches!(
            e,
            OtError::NonFinite {
                name: "C1",
                index: (1, 2),
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("C1"));
    bad[[1, 2]] = f64::INFINITY;
    assert!(matches!(
        gw(&c3(), &bad, None, None, Loss::Square),
        Err(OtError::NonFinite { name: "C2", .. })
    ));
}

#[test]
fn marginal_errors() {
    let neg = array![0.6, 0.6, -0.2];
    assert!(matches!(
        gw(&c3(), &c3(), Some(&neg), None, Loss::Square),
        Err(OtError::NonPositiveMass {
            name: "p",
            index: 2,
            ..
        })
    ));
    let unnorm = array![0.3, 0.3, 0.3];
    let e = gw(&c3(), &c3(), None, Some(&unnorm), Loss::Square).unwrap_err();
    assert!(matches!(e, OtError::NotNormalised { name: "q", .. }), "{e}");
    let nan = array![0.5, f64::NAN, 0.5];
    assert!(matches!(
        gw(&c3(), &c3(), Some(&nan), None, Loss::Square),
        Err(OtError::NonFinite { name: "p", .. })
    ));
}

#[test]
fn kl_domain_errors() {
    // c3 has zeros on the diagonal: fine as C1, not as C2 (log).
    let e = gw(&(c3() + 0.1), &c3(), None, None, Loss::Kl).unwrap_err();
    assert!(matches!(e, OtError::KlDomain { name: "C2", .. }), "{e}");
    let e = gw(&(c3() - 0.5), &(c3() + 0.1), None, None, Loss::Kl).unwrap_err();
    assert!(matches!(e, OtError::KlDomain { name: "C1", .. }), "{e}");
    assert!(gw(&c3(), &(c3() + 0.1), None, None, Loss::Kl).is_ok());
}

#[test]
fn init_and_option_errors() {
    let mut solver = GwSolver::new();
    let bad_init = Array2::from_elem((3, 3), 0.2);
    let e = solver
        .solve(
            c3().view(),
            c3().view(),
            None,
            None,
            Some(bad_init.view()),
            &GwOptions::default(),
        )
        .unwrap_err();
    assert!(matches!(e, OtError::InfeasibleInit { .. }), "{e}");
    let wrong = Array2::from_elem((3, 2), 1.0 / 6.0);
    assert!(matches!(
        solver.solve(
            c3().view(),
            c3().view(),
            None,
            None,
            Some(wrong.view()),
            &GwOptions::default()
        ),
        Err(OtError::InvalidOption { name: "init", .. })
    ));
    let opts = GwOptions {
        max_iter: 0,
        ..Default::default()
    };
    assert!(matches!(
        gromov_wasserstein(c3().view(), c3().view(), None, None, &opts),
        Err(OtError::InvalidOption { .. })
    ));
    let eopts = EntropicOptions {
        epsilon: 0.0,
        ..Default::default()
    };
    assert!(matches!(
        entropic_gromov_wasserstein(c3().view(), c3().view(), None, None, None, &eopts),
        Err(OtError::InvalidOption {
            name: "epsilon",
            ..
        })
    ));
    assert!("cubic".parse::<Loss>().is_err());
    assert!("maybe".parse::<Symmetry>().is_err());
}

#[test]
fn barycenter_errors() {
    let c = c3();
    let inputs = [
        BarycenterInput {
            c: c.view(),
            p: None,
        },
        BarycenterInput {
            c: c.view(),
            p: None,
        },
    ];
    let o = BarycenterOptions::default();
    assert!(matches!(
        gw_barycenter(&inputs, &[0.5], 3, None, &o),
        Err(OtError::ShapeMismatch {
            name: "weights",
            ..
        })
    ));
    assert!(matches!(
        gw_barycenter(&inputs, &[0.7, 0.7], 3, None, &o),
        Err(OtError::NotNormalised {
            name: "weights",
            ..
        })
    ));
    assert!(matches!(
        gw_barycenter(&inputs, &[1.5, -0.5], 3, None, &o),
        Err(OtError::InvalidOption {
            name: "weights",
            ..
        })
    ));
    assert!(matches!(
        gw_barycenter(&[], &[], 3, None, &o),
        Err(OtError::Empty { .. })
    ));
    let init = Array2::<f64>::zeros((2, 2));
    assert!(matches!(
        gw_barycenter(&inputs, &[0.5, 0.5], 3, Some(init.view()), &o),
        Err(OtError::ShapeMismatch { name: "init", .. })
    ));
    // Identical inputs: the barycenter is the input, at zero cost.
    let r = gw_barycenter(&inputs, &[0.5, 0.5], 3, None, &o).unwrap();
    assert!(r.objective.abs() < 1e-12);
    // Start couplings: one per input at most, each `size x n_s` with both marginals.
    let eye = Array2::<f64>::eye(3) / 3.0;
    let w = [0.5, 0.5];
    let three = [Some(eye.view()); 3];
    assert!(matches!(
        gw_barycenter_from(&inputs, &w, 3, None, &three, &o),
        Err(OtError::ShapeMismatch { name: "starts", .. })
    ));
    let wide = Array2::<f64>::from_elem((3, 4), 1.0 / 12.0);
    assert!(matches!(
        gw_barycenter_from(&inputs, &w, 3, None, &[None, Some(wide.view())], &o),
        Err(OtError::BarycenterInput { index: 1, .. })
    ));
    let heavy = Array2::<f64>::eye(3);
    assert!(matches!(
        gw_barycenter_from(&inputs, &w, 3, None, &[Some(heavy.view())], &o),
        Err(OtError::BarycenterInput { index: 0, .. })
    ));
    let mut nan = eye.clone();
    nan[[0, 1]] = f64::NAN;
    assert!(matches!(
        gw_barycenter_from(&inputs, &w, 3, None, &[Some(nan.view())], &o),
        Err(OtError::BarycenterInput { index: 0, .. })
    ));
    let r = gw_barycenter_from(&inputs, &w, 3, None, &[Some(eye.view())], &o).unwrap();
    assert!(r.objective.abs() < 1e-12);
}

#[test]
fn gradient_errors() {
    let t = Array2::from_elem((3, 2), 1.0 / 6.0);
    assert!(matches!(
        fixed_plan_gradients(c3().view(), c3().view(), t.view(), Loss::Square),
        Err(OtError::InvalidOption { name: "plan", .. })
    ));
}

#[test]
fn batch_reports_each_problem() {
    let good = c3();
    let rect = Array2::<f64>::zeros((2, 3));
    let out = solve_batch(
        &[
            GwProblem::new(good.view(), good.view()),
            GwProblem::new(rect.view(), good.view()),
        ],
        &GwOptions::default(),
    );
    assert!(out[0].is_ok());
    assert!(matches!(out[1], Err(OtError::NotSquare { .. })));
}

#[test]
fn review_cases_symmetry_scale_overflow_and_barycenter_inputs() {
    // Asserting symmetry of asymmetric data is refused, not silently mis-solved.
    let a = array![[0.0, 1.0, 5.0], [2.0, 0.0, 1.0], [0.5, 3.0, 0.0]];
    let opts = GwOptions {
        symmetry: Symmetry::Symmetric,
        ..Default::default()
    };
    assert!(matches!(
        gromov_wasserstein(a.view(), a.view(), None, None, &opts),
        Err(OtError::InvalidOption {
            name: "symmetric",
            ..
        })
    ));
    // Tiny asymmetric entries are still detected as asymmetric (relative tolerance).
    let tiny = &a * 1e-11;
    let auto =
        gromov_wasserstein(tiny.view(), c3().view(), None, None, &GwOptions::default()).unwrap();
    let asym = gromov_wasserstein(
        tiny.view(),
        c3().view(),
        None,
        None,
        &GwOptions {
            symmetry: Symmetry::Asymmetric,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(auto.value, asym.value);
    // Entries whose squares overflow give an error, not a null value.
    let huge = c3() * 1.2e154;
    assert!(matches!(
        gromov_wasserstein(huge.view(), huge.view(), None, None, &GwOptions::default()),
        Err(OtError::Numerical { .. })
    ));
    // Barycenter input errors say which input.
    let zero_diag = c3();
    let positive = c3() + 0.5;
    let inputs = [
        BarycenterInput {
            c: positive.view(),
            p: None,
        },
        BarycenterInput {
            c: zero_diag.view(),
            p: None,
        },
    ];
    let o = BarycenterOptions {
        loss: Loss::Kl,
        ..Default::default()
    };
    let e = gw_barycenter(&inputs, &[0.5, 0.5], 3, None, &o).unwrap_err();
    assert!(
        matches!(e, OtError::BarycenterInput { index: 1, .. }),
        "{e}"
    );
    let neg = c3() - 1.0;
    let ok_inputs = [
        BarycenterInput {
            c: positive.view(),
            p: None,
        },
        BarycenterInput {
            c: positive.view(),
            p: None,
        },
    ];
    assert!(matches!(
        gw_barycenter(&ok_inputs, &[0.5, 0.5], 3, Some(neg.view()), &o),
        Err(OtError::KlDomain { name: "init", .. })
    ));
    let bad_tol = BarycenterOptions {
        tol_rel: f64::NAN,
        ..Default::default()
    };
    assert!(matches!(
        gw_barycenter(&ok_inputs, &[0.5, 0.5], 3, None, &bad_tol),
        Err(OtError::InvalidOption {
            name: "tol_rel",
            ..
        })
    ));
    let eopts = EntropicOptions {
        sinkhorn_max_iter: 0,
        ..Default::default()
    };
    assert!(matches!(
        entropic_gromov_wasserstein(c3().view(), c3().view(), None, None, None, &eopts),
        Err(OtError::InvalidOption {
            name: "sinkhorn_max_iter",
            ..
        })
    ));
}

/// Entries of extreme but representable magnitude are solved in a scaled domain: the plan is
/// that of the ordinary-scale problem and the value scales by s² (square) or s (KL); below
/// 1e-120 the unscaled solver would see all-zero gradients and stop at p qᵀ.
#[test]
fn extreme_scales_are_solved_in_a_scaled_domain() {
    let a = ndarray::array![
        [0.0, 1.0, 2.0, 4.0],
        [1.0, 0.0, 1.5, 3.0],
        [2.0, 1.5, 0.0, 1.0],
        [4.0, 3.0, 1.0, 0.0]
    ];
    let b = ndarray::array![
        [0.0, 3.0, 1.0, 2.0],
        [3.0, 0.0, 2.5, 1.0],
        [1.0, 2.5, 0.0, 2.0],
        [2.0, 1.0, 2.0, 0.0]
    ];
    let base = gromov_wasserstein(a.view(), b.view(), None, None, &GwOptions::default()).unwrap();
    assert!(base.value > 0.0);
    for s in [1e-150, 1e-130, 1e130, 1e150] {
        let r = gromov_wasserstein(
            (&a * s).view(),
            (&b * s).view(),
            None,
            None,
            &GwOptions::default(),
        )
        .unwrap();
        assert_eq!(r.plan, base.plan, "scale {s}");
        assert!(
            (r.value / (s * s) / base.value - 1.0).abs() < 1e-9,
            "scale {s}: {}",
            r.value
        );
    }
    // 1e-200: the value (about 1e-400) underflows to 0, but the plan is still the optimum.
    let r = gromov_wasserstein(
        (&a * 1e-200).view(),
        (&b * 1e-200).view(),
        None,
        None,
        &GwOptions::default(),
    )
    .unwrap();
    assert_eq!(r.plan, base.plan);
    let inputs = [
        BarycenterInput {
            c: a.view(),
            p: None,
        },
        BarycenterInput {
            c: b.view(),
            p: None,
        },
    ];
    let bary = gw_barycenter(&inputs, &[0.5, 0.5], 4, None, &BarycenterOptions::default()).unwrap();
    // A power of two (2^470, about 3e141), so the scaled problem is the ordinary one exactly.
    let big_s = 2f64.powi(470);
    let (sa, sb) = (&a * big_s, &b * big_s);
    let big = [
        BarycenterInput {
            c: sa.view(),
            p: None,
        },
        BarycenterInput {
            c: sb.view(),
            p: None,
        },
    ];
    let r = gw_barycenter(&big, &[0.5, 0.5], 4, None, &BarycenterOptions::default()).unwrap();
    for (x, y) in r.c.iter().zip(&bary.c) {
        assert!(
            (x / big_s - y).abs() < 1e-9 * y.abs().max(1.0),
            "{x} vs {y}"
        );
    }
    assert!((r.objective / big_s / big_s / bary.objective - 1.0).abs() < 1e-9);
    // Absurd sizes are refused before any allocation.
    let e = gw_barycenter(
        &inputs,
        &[0.5, 0.5],
        usize::MAX / 2,
        None,
        &BarycenterOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(e, OtError::InvalidOption { name: "size", .. }),
        "{e}"
    );
}

fn m23() -> Array2<f64> {
    ndarray::array![[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.5]]
}

fn fgw(m: &Array2<f64>, c1: &Array2<f64>, c2: &Array2<f64>, alpha: f64) -> Result<FusedGwResult> {
    fused_gromov_wasserstein(
        m.view(),
        c1.view(),
        c2.view(),
        None,
        None,
        alpha,
        &GwOptions::default(),
    )
}

fn srgw(
    m: &Array2<f64>,
    c1: &Array2<f64>,
    c2: &Array2<f64>,
    alpha: f64,
) -> Result<SemirelaxedGwResult> {
    semirelaxed_fused_gromov_wasserstein(
        m.view(),
        c1.view(),
        c2.view(),
        None,
        alpha,
        &GwOptions::default(),
    )
}

/// The fused and semi-relaxed solvers name the bad argument: M's values and shape, the
/// structures, alpha, the marginals, the start plan, epsilon.
#[test]
fn fused_and_semirelaxed_errors() {
    let (c, m) = (c3(), m23());
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut mb = m.clone();
        mb[[2, 1]] = bad;
        for e in [
            fgw(&mb, &c, &c, 0.5).unwrap_err(),
            srgw(&mb, &c, &c, 0.5).unwrap_err(),
        ] {
            assert!(
                matches!(
                    e,
                    OtError::NonFinite {
                        name: "M",
                        index: (2, 1),
                        ..
                    }
                ),
                "{e}"
            );
        }
        let mut cb = c.clone();
        cb[[0, 2]] = bad;
        for (e, name) in [
            (fgw(&m, &cb, &c, 0.5).unwrap_err(), "C1"),
            (fgw(&m, &c, &cb, 0.5).unwrap_err(), "C2"),
            (srgw(&m, &cb, &c, 0.5).unwrap_err(), "C1"),
            (srgw(&m, &c, &cb, 0.5).unwrap_err(), "C2"),
        ] {
            assert!(
                matches!(e, OtError::NonFinite { name: n, index: (0, 2), .. } if n == name),
                "{e}"
            );
        }
        let e = semirelaxed_gromov_wasserstein(cb.view(), c.view(), None, &GwOptions::default())
            .unwrap_err();
        assert!(matches!(e, OtError::NonFinite { name: "C1", .. }), "{e}");
    }
    // M must be rows of C1 by rows of C2.
    let wide = Array2::<f64>::zeros((3, 4));
    for e in [
        fgw(&wide, &c, &c, 0.5).unwrap_err(),
        srgw(&wide, &c, &c, 0.5).unwrap_err(),
    ] {
        assert_eq!(
            e,
            OtError::MatrixShape {
                name: "M",
                rows: 3,
                cols: 4,
                expected_rows: 3,
                expected_cols: 3,
                expected_from: "rows of C1 by rows of C2",
            }
        );
        assert!(
            e.to_string()
                .contains("M has shape (3, 4), expected (3, 3)"),
            "{e}"
        );
    }
    let tall = Array2::<f64>::zeros((9, 1));
    assert!(matches!(
        fgw(&tall, &c, &c, 0.5),
        Err(OtError::MatrixShape {
            rows: 9,
            cols: 1,
            ..
        })
    ));
    // A view in another memory order is read by index, as its owned copy.
    let (mt, mt_owned) = (m.t(), m.t().to_owned());
    let opts = GwOptions::default();
    let by_view = fused_gromov_wasserstein(mt, c.view(), c.view(), None, None, 0.5, &opts).unwrap();
    let by_copy =
        fused_gromov_wasserstein(mt_owned.view(), c.view(), c.view(), None, None, 0.5, &opts)
            .unwrap();
    assert_eq!(by_view, by_copy);
    let rect = Array2::<f64>::zeros((3, 2));
    assert!(matches!(
        fgw(&m, &c, &rect, 0.5),
        Err(OtError::NotSquare { name: "C2", .. })
    ));
    // alpha in [0, 1]; both ends are accepted.
    for alpha in [-0.1, 1.5, f64::NAN, f64::INFINITY] {
        for e in [
            fgw(&m, &c, &c, alpha).unwrap_err(),
            srgw(&m, &c, &c, alpha).unwrap_err(),
        ] {
            assert!(
                matches!(e, OtError::InvalidOption { name: "alpha", .. }),
                "{e}"
            );
            assert!(e.to_string().contains("[0, 1]"), "{e}");
        }
    }
    for alpha in [0.0, 1.0] {
        assert!(fgw(&m, &c, &c, alpha).is_ok() && srgw(&m, &c, &c, alpha).is_ok());
    }
    // Marginals: negative, zero, unnormalised, wrong length.
    let opts = GwOptions::default();
    let neg = ndarray::array![0.6, -0.1, 0.5];
    let e = fused_gromov_wasserstein(
        m.view(),
        c.view(),
        c.view(),
        Some(neg.view()),
        None,
        0.5,
        &opts,
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            OtError::NonPositiveMass {
                name: "p",
                index: 1,
                ..
            }
        ),
        "{e}"
    );
    let half = ndarray::array![0.2, 0.2, 0.1];
    let e = fused_gromov_wasserstein(
        m.view(),
        c.view(),
        c.view(),
        None,
        Some(half.view()),
        0.5,
        &opts,
    )
    .unwrap_err();
    assert!(matches!(e, OtError::NotNormalised { name: "q", .. }), "{e}");
    let e =
        semirelaxed_gromov_wasserstein(c.view(), c.view(), Some(neg.view()), &opts).unwrap_err();
    assert!(
        matches!(e, OtError::NonPositiveMass { name: "p", .. }),
        "{e}"
    );
    let e =
        semirelaxed_gromov_wasserstein(c.view(), c.view(), Some(half.view()), &opts).unwrap_err();
    assert!(matches!(e, OtError::NotNormalised { name: "p", .. }), "{e}");
    let short = ndarray::array![0.5, 0.5];
    let e =
        semirelaxed_gromov_wasserstein(c.view(), c.view(), Some(short.view()), &opts).unwrap_err();
    assert!(
        matches!(
            e,
            OtError::ShapeMismatch {
                name: "p",
                got: 2,
                expected: 3,
                ..
            }
        ),
        "{e}"
    );
    // Start plans: the semi-relaxed one needs only its rows to sum to p.
    let free_cols = ndarray::array![
        [1.0 / 3.0, 0.0, 0.0],
        [1.0 / 3.0, 0.0, 0.0],
        [0.0, 0.0, 1.0 / 3.0]
    ];
    let mut solver = GwSolver::new();
    assert!(solver
        .solve_semirelaxed(c.view(), c.view(), None, Some(free_cols.view()), &opts)
        .is_ok());
    let e = solver
        .solve_fused(
            m.view(),
            c.view(),
            c.view(),
            None,
            None,
            0.5,
            Some(free_cols.view()),
            &opts,
        )
        .unwrap_err();
    assert!(
        matches!(e, OtError::InfeasibleInit { axis: "column", .. }),
        "{e}"
    );
    let off_rows = &free_cols * 1.5;
    let e = solver
        .solve_semirelaxed(c.view(), c.view(), None, Some(off_rows.view()), &opts)
        .unwrap_err();
    assert!(
        matches!(e, OtError::InfeasibleInit { axis: "row", .. }),
        "{e}"
    );
    let mut negative = free_cols.clone();
    negative[[0, 1]] = -0.1;
    negative[[0, 0]] += 0.1;
    let e = solver
        .solve_semirelaxed(c.view(), c.view(), None, Some(negative.view()), &opts)
        .unwrap_err();
    assert!(
        matches!(e, OtError::InvalidOption { name: "init", .. }),
        "{e}"
    );
    let e = solver
        .solve_semirelaxed(c.view(), c.view(), None, Some(wide.view()), &opts)
        .unwrap_err();
    assert!(
        matches!(e, OtError::InvalidOption { name: "init", .. }),
        "{e}"
    );
    // The KL loss's domain and the options.
    let kl = GwOptions {
        loss: Loss::Kl,
        ..Default::default()
    };
    let e = semirelaxed_gromov_wasserstein(c.view(), c.view(), None, &kl).unwrap_err();
    assert!(matches!(e, OtError::KlDomain { name: "C2", .. }), "{e}");
    let e =
        fused_gromov_wasserstein(m.view(), c.view(), c.view(), None, None, 0.5, &kl).unwrap_err();
    assert!(matches!(e, OtError::KlDomain { name: "C2", .. }), "{e}");
    let zero_iter = GwOptions {
        max_iter: 0,
        ..Default::default()
    };
    assert!(matches!(
        fused_gromov_wasserstein(m.view(), c.view(), c.view(), None, None, 0.5, &zero_iter),
        Err(OtError::InvalidOption {
            name: "max_iter",
            ..
        })
    ));
    for (epsilon, tol, name) in [
        (0.0, 1e-9, "epsilon"),
        (f64::NAN, 1e-9, "epsilon"),
        (0.1, -1.0, "tol"),
    ] {
        let eo = SemirelaxedEntropicOptions {
            epsilon,
            tol,
            ..Default::default()
        };
        let e = entropic_semirelaxed_gromov_wasserstein(c.view(), c.view(), None, None, &eo)
            .unwrap_err();
        assert!(
            matches!(e, OtError::InvalidOption { name: n, .. } if n == name),
            "{e}"
        );
    }
    let e = entropic_semirelaxed_fused_gromov_wasserstein(
        wide.view(),
        c.view(),
        c.view(),
        None,
        0.5,
        None,
        &SemirelaxedEntropicOptions::default(),
    )
    .unwrap_err();
    assert!(matches!(e, OtError::MatrixShape { name: "M", .. }), "{e}");
}

/// Structures of extreme magnitude: the fused and semi-relaxed solves of `(s² M, s C1, s C2)`
/// for a power of two `s` are those of `(M, C1, C2)` with the value times `s²`; square
/// entries whose squares overflow get a typed error.
#[test]
fn fused_and_semirelaxed_extreme_scales() {
    let a = ndarray::array![
        [0.0, 1.0, 2.0, 4.0],
        [1.0, 0.0, 1.5, 3.0],
        [2.0, 1.5, 0.0, 1.0],
        [4.0, 3.0, 1.0, 0.0]
    ];
    let b = ndarray::array![
        [0.0, 3.0, 1.0, 2.0],
        [3.0, 0.0, 2.5, 1.0],
        [1.0, 2.5, 0.0, 2.0],
        [2.0, 1.0, 2.0, 0.0]
    ];
    let m = Array2::from_shape_fn((4, 4), |(i, j)| ((i * 7 + j * 3) % 5) as f64 / 4.0);
    let opts = GwOptions::default();
    let base =
        fused_gromov_wasserstein(m.view(), a.view(), b.view(), None, None, 0.5, &opts).unwrap();
    let sbase =
        semirelaxed_fused_gromov_wasserstein(m.view(), a.view(), b.view(), None, 0.5, &opts)
            .unwrap();
    for e in [-450, 450] {
        let s = 2f64.powi(e);
        let (sa, sb, sm) = (&a * s, &b * s, &m * (s * s));
        let r = fused_gromov_wasserstein(sm.view(), sa.view(), sb.view(), None, None, 0.5, &opts)
            .unwrap();
        assert_eq!(r.plan, base.plan, "2^{e}");
        assert!(
            (r.value / (s * s) / base.value - 1.0).abs() < 1e-12,
            "2^{e}: {}",
            r.value
        );
        let r =
            semirelaxed_fused_gromov_wasserstein(sm.view(), sa.view(), sb.view(), None, 0.5, &opts)
                .unwrap();
        assert_eq!(r.plan, sbase.plan, "2^{e}");
        assert!(
            (r.value / (s * s) / sbase.value - 1.0).abs() < 1e-12,
            "2^{e}: {}",
            r.value
        );
    }
    let huge = &a * 1e200;
    for e in [
        fgw(&m, &huge, &b, 0.5).unwrap_err(),
        srgw(&m, &huge, &b, 0.5).unwrap_err(),
    ] {
        assert!(matches!(e, OtError::Numerical { .. }), "{e}");
    }
}

#[test]
fn float32_marginals_normalised_in_float32_are_accepted_and_renormalised() {
    // 97 entries of 1/97 summed in float32: off 1 by float32 rounding, far above 1e-8.
    let n = 97;
    let p32: Vec<f32> = vec![1.0 / n as f32; n];
    let p: ndarray::Array1<f64> = p32.iter().map(|&v| v as f64).collect();
    assert!((p.sum() - 1.0).abs() > unioma_ot::MARGINAL_SUM_TOL);
    let c = ndarray::Array2::from_shape_fn((n, n), |(i, j)| (i as f64 - j as f64).abs());
    let r = unioma_ot::gromov_wasserstein(
        c.view(),
        c.view(),
        Some(p.view()),
        None,
        &unioma_ot::GwOptions::default(),
    )
    .unwrap();
    let rows = r.plan.sum_axis(ndarray::Axis(1));
    assert!(rows.iter().all(|&v| (v - 1.0 / n as f64).abs() < 1e-12));
    // A marginal that is really off is still refused.
    let off = ndarray::Array1::from_elem(n, 1.001 / n as f64);
    assert!(unioma_ot::gromov_wasserstein(
        c.view(),
        c.view(),
        Some(off.view()),
        None,
        &unioma_ot::GwOptions::default()
    )
    .is_err());
}
