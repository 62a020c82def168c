//! Fused and semi-relaxed GW against POT 0.9.7 (cases made by
//! `tests/fixtures/make_fused_fixtures.py`, stored in `tests/fixtures/pot`).

use ndarray::{Array1, Array2, Axis};
use serde_json::Value;
use unioma_ot::*;

mod pot;

use pot::{expected, mat, vec1};

fn runs(case: &str) -> Vec<Value> {
    let e: Value = expected(case);
    e["runs"].as_array().expect("runs").clone()
}
fn loss_of(run: &Value) -> Loss {
    run["loss"].as_str().unwrap().parse().unwrap()
}
fn max_abs_diff(a: &Array1<f64>, b: &Array1<f64>) -> f64 {
    (a - b).iter().fold(0.0f64, |m, v| m.max(v.abs()))
}

const FUSED: [&str; 6] = [
    "fgw_sym_5",
    "fgw_sym_20",
    "fgw_sym_40",
    "fgw_sym_12x17_nonuniform",
    "fgw_asym_15",
    "fgw_asym_10x25_nonuniform",
];

const SEMIRELAXED: [&str; 5] = [
    "srgw_sym_5",
    "srgw_sym_20",
    "srgw_sym_40",
    "srgw_sym_30x8_nonuniform",
    "srgw_asym_15x12_nonuniform",
];

/// Every fused run: at most POT's value + 1e-9, exact marginals, and the reported value and
/// terms are those of the reported plan.
#[test]
fn fused_reaches_pot_value_with_feasible_plan() {
    let mut count = 0;
    for case in FUSED {
        let (c1, c2, p, q, m) = (
            mat(case, "C1.npy"),
            mat(case, "C2.npy"),
            vec1(case, "p.npy"),
            vec1(case, "q.npy"),
            mat(case, "M.npy"),
        );
        for run in runs(case) {
            let (loss, alpha) = (loss_of(&run), run["alpha"].as_f64().unwrap());
            let pot = run["value"].as_f64().unwrap();
            let opts = GwOptions {
                loss,
                ..Default::default()
            };
            let r = fused_gromov_wasserstein(
                m.view(),
                c1.view(),
                c2.view(),
                Some(p.view()),
                Some(q.view()),
                alpha,
                &opts,
            )
            .unwrap();
            let what = format!("{case} {loss:?} alpha={alpha}");
            println!(
                "{what}: ours {:.15e} POT {pot:.15e} gap {:+.3e}",
                r.value,
                r.value - pot
            );
            assert!(
                r.value <= pot + 1e-9,
                "{what}: ours {} vs POT {pot}",
                r.value
            );
            assert!(r.converged, "{what}: not converged");
            assert!(r.plan.iter().all(|&v| v >= 0.0), "{what}: negative entry");
            let err = max_abs_diff(&r.plan.sum_axis(Axis(1)), &p)
                .max(max_abs_diff(&r.plan.sum_axis(Axis(0)), &q));
            assert!(err <= 1e-9, "{what}: marginal error {err}");
            let gw = gw_value(c1.view(), c2.view(), r.plan.view(), loss).unwrap();
            let lin = (&r.plan * &m).sum();
            assert!((gw - r.gw_term).abs() <= 1e-12 * (1.0 + gw.abs()), "{what}");
            assert!(
                (lin - r.linear_term).abs() <= 1e-12 * (1.0 + lin.abs()),
                "{what}"
            );
            let v = (1.0 - alpha) * lin + alpha * gw;
            assert!(
                (v - r.value).abs() <= 1e-12 * (1.0 + v.abs()),
                "{what}: {v} vs {}",
                r.value
            );
            count += 1;
        }
    }
    assert_eq!(count, 44, "every fused run of the fixtures");
}

/// Every semi-relaxed run (plain, and fused at each alpha): at most POT's value + 1e-9, row
/// sums exactly `p`, the reported `q` the plan's column sums, the value that of the plan.
#[test]
fn semirelaxed_reaches_pot_value_with_feasible_plan() {
    let mut count = 0;
    for case in SEMIRELAXED {
        let (c1, c2, p, m) = (
            mat(case, "C1.npy"),
            mat(case, "C2.npy"),
            vec1(case, "p.npy"),
            mat(case, "M.npy"),
        );
        for run in runs(case) {
            let solver = run["solver"].as_str().unwrap();
            let loss = loss_of(&run);
            let opts = GwOptions {
                loss,
                ..Default::default()
            };
            let (r, alpha) = match solver {
                "semirelaxed_gromov_wasserstein2" => (
                    semirelaxed_gromov_wasserstein(c1.view(), c2.view(), Some(p.view()), &opts)
                        .unwrap(),
                    1.0,
                ),
                "semirelaxed_fused_gromov_wasserstein2" => {
                    let alpha = run["alpha"].as_f64().unwrap();
                    let r = semirelaxed_fused_gromov_wasserstein(
                        m.view(),
                        c1.view(),
                        c2.view(),
                        Some(p.view()),
                        alpha,
                        &opts,
                    )
                    .unwrap();
                    (r, alpha)
                }
                _ => continue,
            };
            let pot = run["value"].as_f64().unwrap();
            let what = format!("{case} {solver} {loss:?} alpha={alpha}");
            println!(
                "{what}: ours {:.15e} POT {pot:.15e} gap {:+.3e}",
                r.value,
                r.value - pot
            );
            assert!(
                r.value <= pot + 1e-9,
                "{what}: ours {} vs POT {pot}",
                r.value
            );
            assert!(r.converged, "{what}: not converged");
            assert!(r.plan.iter().all(|&v| v >= 0.0), "{what}: negative entry");
            let err = max_abs_diff(&r.plan.sum_axis(Axis(1)), &p);
            assert!(err <= 1e-9, "{what}: row marginal error {err}");
            assert!(
                max_abs_diff(&r.plan.sum_axis(Axis(0)), &r.q) <= 1e-15,
                "{what}: q"
            );
            // gw_value takes the plan's own marginals: srGW of the plan.
            let gw = gw_value(c1.view(), c2.view(), r.plan.view(), loss).unwrap();
            let lin = (&r.plan * &m).sum();
            let v = if solver.contains("fused") {
                (1.0 - alpha) * lin + alpha * gw
            } else {
                gw
            };
            assert!(
                (v - r.value).abs() <= 1e-12 * (1.0 + v.abs()),
                "{what}: {v} vs {}",
                r.value
            );
            count += 1;
        }
    }
    assert_eq!(count, 8 * 5, "every semi-relaxed run of the fixtures");
}

/// The mirror descent is POT's update: the same plans to 1e-7 and the same values to 1e-9.
#[test]
fn entropic_semirelaxed_matches_pot() {
    let mut count = 0;
    for case in SEMIRELAXED {
        let (c1, c2, p, m) = (
            mat(case, "C1.npy"),
            mat(case, "C2.npy"),
            vec1(case, "p.npy"),
            mat(case, "M.npy"),
        );
        for run in runs(case) {
            let solver = run["solver"].as_str().unwrap();
            if !solver.starts_with("entropic_semirelaxed") {
                continue;
            }
            let loss = loss_of(&run);
            let epsilon = run["epsilon"].as_f64().unwrap();
            let opts = SemirelaxedEntropicOptions {
                epsilon,
                loss,
                ..Default::default()
            };
            let (c1, c2, p) = (c1.view(), c2.view(), Some(p.view()));
            let r = match run["alpha"].as_f64() {
                Some(alpha) => entropic_semirelaxed_fused_gromov_wasserstein(
                    m.view(),
                    c1,
                    c2,
                    p,
                    alpha,
                    None,
                    &opts,
                ),
                None => entropic_semirelaxed_gromov_wasserstein(c1, c2, p, None, &opts),
            }
            .unwrap();
            let what = format!("{case} {solver} {loss:?} eps={epsilon}");
            let pot = run["value"].as_f64().unwrap();
            let plan_pot = mat(case, run["plan"].as_str().unwrap());
            let diff = (&r.plan - &plan_pot)
                .iter()
                .fold(0.0f64, |m, v| m.max(v.abs()));
            println!(
                "{what}: ours {:.15e} POT {pot:.15e} gap {:+.3e}, plans differ by {diff:.1e}",
                r.value,
                r.value - pot
            );
            assert!(r.converged, "{what}: not converged");
            assert!(diff <= 1e-7, "{what}: plans differ by {diff}");
            assert!(
                (r.value - pot).abs() <= 1e-9,
                "{what}: ours {} vs POT {pot}",
                r.value
            );
            let err = max_abs_diff(&r.plan.sum_axis(Axis(1)), &p.unwrap().to_owned());
            assert!(err <= 1e-12, "{what}: row marginal error {err}");
            count += 1;
        }
    }
    assert_eq!(count, 12, "every entropic run of the fixtures");
}

/// At an epsilon far below the costs' scale the logarithms are huge: the rows still carry
/// exactly `p` (normalised against each row's largest entry) and the value is a square-loss
/// GW value, not the rounding garbage a plain `l - logsumexp` gives.
#[test]
fn entropic_semirelaxed_keeps_the_rows_at_a_tiny_epsilon() {
    let pts = |n: usize, s: f64| -> Array2<f64> {
        let x: Vec<(f64, f64)> = (0..n)
            .map(|i| ((i as f64 * s).sin() * 3.0, (i as f64 * 0.7 * s).cos() * 2.0))
            .collect();
        Array2::from_shape_fn((n, n), |(i, j)| {
            (x[i].0 - x[j].0).powi(2) + (x[i].1 - x[j].1).powi(2)
        })
    };
    let (c1, c2) = (pts(5, 1.3), pts(6, 0.9));
    for epsilon in [1e-20, 1e-12, 1e-3] {
        let opts = SemirelaxedEntropicOptions {
            epsilon,
            ..Default::default()
        };
        let r = entropic_semirelaxed_gromov_wasserstein(c1.view(), c2.view(), None, None, &opts)
            .unwrap();
        for (i, row) in r.plan.rows().into_iter().enumerate() {
            let sum: f64 = row.sum();
            assert!(
                (sum - 0.2).abs() < 1e-12,
                "eps {epsilon}: row {i} sums to {sum}"
            );
        }
        assert!(
            r.value >= -1e-12 && r.value.is_finite(),
            "eps {epsilon}: {}",
            r.value
        );
    }
}
