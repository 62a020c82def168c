//! The fused GW barycenter against POT 0.9.7's `fgw_barycenters` from the same start (cases
//! made by `tests/fixtures/make_fgw_barycenter_fixtures.py`), and its refusals.

use ndarray::{array, Array1, Array2};
use serde_json::Value;
use unioma_ot::*;

mod pot;

use pot::{expected, mat, vec1};

const CASES: [&str; 4] = [
    "fgw_bary_3x_12",
    "fgw_bary_2x_9_nonuniform",
    "fgw_bary_3x_8_kl",
    "fgw_bary_2x_10_fixed_structure",
];

struct Case {
    cs: Vec<Array2<f64>>,
    ys: Vec<Array2<f64>>,
    ps: Vec<Array1<f64>>,
    e: Value,
}

fn load(case: &str) -> Case {
    let e: Value = expected(case);
    let s = e["inputs"].as_u64().unwrap() as usize;
    Case {
        cs: (0..s).map(|i| mat(case, &format!("Cs_{i}.npy"))).collect(),
        ys: (0..s).map(|i| mat(case, &format!("Ys_{i}.npy"))).collect(),
        ps: (0..s).map(|i| vec1(case, &format!("ps_{i}.npy"))).collect(),
        e,
    }
}

fn options(e: &Value) -> FusedBarycenterOptions {
    FusedBarycenterOptions {
        alpha: e["alpha"].as_f64().unwrap(),
        max_iter: e["max_iter"].as_u64().unwrap() as usize,
        tol: e["tol"].as_f64().unwrap(),
        fixed_structure: e["fixed_structure"].as_bool().unwrap(),
        gw: GwOptions {
            loss: if e["loss"] == "kl_loss" {
                Loss::Kl
            } else {
                Loss::Square
            },
            symmetry: Symmetry::Symmetric,
            ..GwOptions::default()
        },
        ..FusedBarycenterOptions::default()
    }
}

fn inputs(c: &Case) -> Vec<FusedInput<'_>> {
    c.cs.iter()
        .zip(&c.ys)
        .zip(&c.ps)
        .map(|((c, y), p)| FusedInput {
            c: c.view(),
            y: y.view(),
            p: Some(p.view()),
        })
        .collect()
}

fn weights(e: &Value) -> Vec<f64> {
    e["weights"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_f64().unwrap())
        .collect()
}

fn max_diff(a: &Array2<f64>, b: &Array2<f64>) -> f64 {
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
}

/// `sum_s w_s FGW((X, C), input s)`, each solved from `p p_sᵀ` (as the fixtures' objective).
fn objective(c: &Case, x: &Array2<f64>, cb: &Array2<f64>, opts: &FusedBarycenterOptions) -> f64 {
    weights(&c.e)
        .iter()
        .zip(inputs(c))
        .map(|(w, input)| {
            let m = Array2::from_shape_fn((x.nrows(), input.y.nrows()), |(i, j)| {
                (&x.row(i) - &input.y.row(j)).mapv(|v| v * v).sum()
            });
            let r = fused_gromov_wasserstein(
                m.view(),
                cb.view(),
                input.c,
                None,
                input.p,
                opts.alpha,
                &opts.gw,
            )
            .unwrap();
            w * r.value
        })
        .sum()
}

#[test]
fn follows_pots_rounds_from_its_start() {
    for case in CASES {
        let c = load(case);
        let opts = options(&c.e);
        let r = fgw_barycenter(
            &inputs(&c),
            &weights(&c.e),
            None,
            mat(case, "init_C.npy").view(),
            mat(case, "init_X.npy").view(),
            &opts,
        )
        .unwrap();
        let (dx, dc) = (
            max_diff(&r.x, &mat(case, "X_pot.npy")),
            max_diff(&r.c, &mat(case, "C_pot.npy")),
        );
        assert!(dx < 1e-9 && dc < 1e-9, "{case}: X off by {dx}, C by {dc}");
        assert_eq!(
            r.iterations as u64,
            c.e["rounds"].as_u64().unwrap(),
            "{case}: rounds"
        );
        let ours = objective(&c, &r.x, &r.c, &opts);
        let pot = c.e["objective"].as_f64().unwrap();
        assert!(ours <= pot + 1e-9, "{case}: {ours} against POT's {pot}");
        // Each coupling is feasible.
        for (t, p) in r.couplings.iter().zip(&c.ps) {
            let n = t.nrows() as f64;
            let rows = t.sum_axis(ndarray::Axis(1));
            let cols = t.sum_axis(ndarray::Axis(0));
            assert!(rows.iter().all(|v| (v - 1.0 / n).abs() < 1e-9), "{case}");
            assert!((&cols - p).iter().all(|v| v.abs() < 1e-9), "{case}");
        }
    }
}

#[test]
fn warm_rounds_and_the_loss_rule_end_no_worse_than_the_start() {
    let c = load("fgw_bary_3x_12");
    let (c0, x0) = (
        mat("fgw_bary_3x_12", "init_C.npy"),
        mat("fgw_bary_3x_12", "init_X.npy"),
    );
    for (warm, stop) in [
        (true, FusedStop::Barycenter),
        (false, FusedStop::Loss),
        (true, FusedStop::Loss),
    ] {
        let opts = FusedBarycenterOptions {
            warm,
            stop,
            ..options(&c.e)
        };
        let r = fgw_barycenter(
            &inputs(&c),
            &weights(&c.e),
            None,
            c0.view(),
            x0.view(),
            &opts,
        )
        .unwrap();
        let start = objective(&c, &x0, &c0, &opts);
        let end = objective(&c, &r.x, &r.c, &opts);
        assert!(
            end < start,
            "warm {warm}, {stop:?}: {end} against the start's {start}"
        );
        assert!(r
            .c
            .iter()
            .zip(r.c.t().iter())
            .all(|(a, b)| (a - b).abs() < 1e-12));
    }
}

#[test]
fn bad_input_is_refused_by_name() {
    let c = array![[0.0, 1.0], [1.0, 0.0]];
    let y = array![[0.0], [1.0]];
    let y2 = array![[0.0, 1.0], [1.0, 0.0]];
    let nan = array![[f64::NAN], [1.0]];
    let good = FusedInput {
        c: c.view(),
        y: y.view(),
        p: None,
    };
    let (c0, x0) = (Array2::from_elem((2, 2), 0.5), Array2::<f64>::zeros((2, 1)));
    let run =
        |inputs: &[FusedInput<'_>], w: &[f64], opts: FusedBarycenterOptions, x0: &Array2<f64>| {
            fgw_barycenter(inputs, w, None, c0.view(), x0.view(), &opts)
                .unwrap_err()
                .to_string()
        };
    let d = FusedBarycenterOptions::default;
    let cases: Vec<(String, &str)> = vec![
        (run(&[], &[], d(), &x0), "inputs"),
        (run(&[good], &[0.5, 0.5], d(), &x0), "weights"),
        (run(&[good], &[-1.0], d(), &x0), "weights"),
        (
            run(
                &[good],
                &[1.0],
                FusedBarycenterOptions { alpha: 1.5, ..d() },
                &x0,
            ),
            "alpha",
        ),
        (
            run(
                &[good],
                &[1.0],
                FusedBarycenterOptions { max_iter: 0, ..d() },
                &x0,
            ),
            "max_iter",
        ),
        (
            run(
                &[
                    good,
                    FusedInput {
                        y: y2.view(),
                        ..good
                    },
                ],
                &[0.5, 0.5],
                d(),
                &x0,
            ),
            "Ys",
        ),
        (
            run(
                &[FusedInput {
                    y: nan.view(),
                    ..good
                }],
                &[1.0],
                d(),
                &x0,
            ),
            "NaN",
        ),
        (run(&[good], &[1.0], d(), &Array2::zeros((2, 3))), "init_X"),
    ];
    for (message, want) in cases {
        assert!(message.contains(want), "{message} (wanted {want})");
    }
}
