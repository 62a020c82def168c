//! The POT 0.9.7 reference cases (computed with POT 0.9.7, stored in `tests/fixtures/pot`).

use ndarray::{Array1, Array2};
use unioma_ot::*;

mod pot;

use pot::{expected, mat, vec1};

fn max_marginal_error(plan: &Array2<f64>, p: &Array1<f64>, q: &Array1<f64>) -> f64 {
    let rows = plan.sum_axis(ndarray::Axis(1));
    let cols = plan.sum_axis(ndarray::Axis(0));
    let e1 = (&rows - p).iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let e2 = (&cols - q).iter().fold(0.0f64, |m, v| m.max(v.abs()));
    e1.max(e2)
}

const EXACT: [&str; 8] = [
    "euclid_16",
    "euclid_32",
    "euclid_64",
    "euclid_128",
    "asymmetric_perm_20",
    "reversed_gauss_20",
    "unequal_30x45_nonuniform",
    "kl_loss_24",
];

#[test]
fn exact_gw_reaches_pot_value_with_feasible_plan() {
    for case in EXACT {
        let e = expected(case);
        let loss = if e["loss"] == "kl_loss" {
            Loss::Kl
        } else {
            Loss::Square
        };
        let (c1, c2, p, q) = (
            mat(case, "C1.npy"),
            mat(case, "C2.npy"),
            vec1(case, "p.npy"),
            vec1(case, "q.npy"),
        );
        let opts = GwOptions {
            loss,
            ..Default::default()
        };
        let r = gromov_wasserstein(c1.view(), c2.view(), Some(p.view()), Some(q.view()), &opts)
            .unwrap();
        let pot = e["gw"].as_f64().unwrap();
        assert!(
            r.value <= pot + 1e-9,
            "{case}: ours {} vs POT {pot}",
            r.value
        );
        assert!(r.converged, "{case}: not converged");
        let err = max_marginal_error(&r.plan, &p, &q);
        assert!(err <= 1e-9, "{case}: marginal error {err}");
        assert!(
            r.plan.iter().all(|&v| v >= 0.0),
            "{case}: negative plan entry"
        );
        // The reported value is the value of the reported plan.
        let v = gw_value(c1.view(), c2.view(), r.plan.view(), loss).unwrap();
        assert!(
            (v - r.value).abs() <= 1e-12 * (1.0 + v.abs()),
            "{case}: {v} vs {}",
            r.value
        );
        if let Some(max) = e["gw_expected_max"].as_f64() {
            assert!(r.value.abs() <= max, "{case}: {} should be ~0", r.value);
        }
    }
}

#[test]
fn gradients_match_pot_at_pot_plan() {
    for case in [
        "euclid_16",
        "euclid_32",
        "euclid_64",
        "euclid_128",
        "asymmetric_perm_20",
        "unequal_30x45_nonuniform",
    ] {
        let (c1, c2, t) = (
            mat(case, "C1.npy"),
            mat(case, "C2.npy"),
            mat(case, "plan_pot.npy"),
        );
        let g = fixed_plan_gradients(c1.view(), c2.view(), t.view(), Loss::Square).unwrap();
        for (name, ours, theirs) in [
            ("C1", &g.grad_c1, mat(case, "grad_C1_at_pot_plan.npy")),
            ("C2", &g.grad_c2, mat(case, "grad_C2_at_pot_plan.npy")),
        ] {
            let scale = theirs.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let err = (ours - &theirs).iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(
                err <= 1e-12 * (1.0 + scale),
                "{case} d/d{name}: max error {err}"
            );
        }
    }
}

/// Central differences of the fixed-plan value at our own optimal plan.
#[test]
fn gradients_agree_with_finite_differences_at_our_plan() {
    for (case, loss) in [
        ("euclid_16", Loss::Square),
        ("asymmetric_perm_20", Loss::Square),
        ("unequal_30x45_nonuniform", Loss::Square),
        ("kl_loss_24", Loss::Kl),
    ] {
        let (c1, c2, p, q) = (
            mat(case, "C1.npy"),
            mat(case, "C2.npy"),
            vec1(case, "p.npy"),
            vec1(case, "q.npy"),
        );
        let opts = GwOptions {
            loss,
            ..Default::default()
        };
        let r = gromov_wasserstein(c1.view(), c2.view(), Some(p.view()), Some(q.view()), &opts)
            .unwrap();
        let g = fixed_plan_gradients(c1.view(), c2.view(), r.plan.view(), loss).unwrap();
        let h = 1e-6;
        for &(i, k) in &[(0usize, 1usize), (2, 3), (5, 5), (7, 1)] {
            for which in 0..2 {
                let (mut a, mut b) = (c1.clone(), c2.clone());
                let target = if which == 0 { &mut a } else { &mut b };
                let orig = target[[i, k]];
                target[[i, k]] = orig + h;
                let up = gw_value(a.view(), b.view(), r.plan.view(), loss).unwrap();
                let target = if which == 0 { &mut a } else { &mut b };
                target[[i, k]] = orig - h;
                let down = gw_value(a.view(), b.view(), r.plan.view(), loss).unwrap();
                let fd = (up - down) / (2.0 * h);
                let an = if which == 0 {
                    g.grad_c1[[i, k]]
                } else {
                    g.grad_c2[[i, k]]
                };
                assert!(
                    (fd - an).abs() <= 1e-7 * (1.0 + an.abs()),
                    "{case} C{} ({i},{k}): fd {fd} vs {an}",
                    which + 1
                );
            }
        }
    }
}

#[test]
fn entropic_matches_pot_at_eps_0_1() {
    let case = "entropic_20_eps0.1";
    let (c1, c2, p, q) = (
        mat(case, "C1.npy"),
        mat(case, "C2.npy"),
        vec1(case, "p.npy"),
        vec1(case, "q.npy"),
    );
    let pot = expected(case)["gw_of_plan"].as_f64().unwrap();
    let opts = EntropicOptions {
        epsilon: 0.1,
        ..Default::default()
    };
    let r = entropic_gromov_wasserstein(
        c1.view(),
        c2.view(),
        Some(p.view()),
        Some(q.view()),
        None,
        &opts,
    )
    .unwrap();
    assert!(r.converged);
    assert!(
        (r.value - pot).abs() <= 1e-6,
        "ours {} vs POT {pot}",
        r.value
    );
    let plan_pot = mat(case, "plan_pot.npy");
    let diff = (&r.plan - &plan_pot)
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(diff < 1e-6, "plans differ by {diff}");
}

#[test]
fn entropic_beats_pot_at_eps_0_01_with_feasible_plan() {
    let case = "entropic_20_eps0.01";
    let (c1, c2, p, q) = (
        mat(case, "C1.npy"),
        mat(case, "C2.npy"),
        vec1(case, "p.npy"),
        vec1(case, "q.npy"),
    );
    let pot = expected(case)["gw_of_plan"].as_f64().unwrap();
    for scheme in [
        EntropicScheme::ProjectedGradient,
        EntropicScheme::ProximalPoint,
    ] {
        let opts = EntropicOptions {
            epsilon: 0.01,
            scheme,
            ..Default::default()
        };
        let r = entropic_gromov_wasserstein(
            c1.view(),
            c2.view(),
            Some(p.view()),
            Some(q.view()),
            None,
            &opts,
        )
        .unwrap();
        assert!(r.plan.iter().all(|v| v.is_finite() && *v >= 0.0));
        let err = max_marginal_error(&r.plan, &p, &q);
        assert!(err <= 1e-9, "{scheme:?}: marginal error {err}");
        assert!(r.value < pot, "{scheme:?}: ours {} vs POT {pot}", r.value);
    }
}

#[test]
fn barycenter_objective_at_most_pot() {
    let case = "barycenter_3x_16";
    let e = expected(case);
    let cs: Vec<Array2<f64>> = (0..3).map(|s| mat(case, &format!("Cs_{s}.npy"))).collect();
    let ps: Vec<Array1<f64>> = (0..3).map(|s| vec1(case, &format!("ps_{s}.npy"))).collect();
    let init = mat(case, "init.npy");
    let weights: Vec<f64> = e["weights"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_f64().unwrap())
        .collect();
    let size = e["size"].as_u64().unwrap() as usize;
    let inputs: Vec<BarycenterInput> = cs
        .iter()
        .zip(&ps)
        .map(|(c, p)| BarycenterInput {
            c: c.view(),
            p: Some(p.view()),
        })
        .collect();
    let pot = e["objective_weighted_gw"].as_f64().unwrap();
    for (label, init) in [("POT's init", Some(init.view())), ("default init", None)] {
        let init: Option<ndarray::ArrayView2<f64>> = init;
        let r =
            gw_barycenter(&inputs, &weights, size, init, &BarycenterOptions::default()).unwrap();
        // POT's figure is for POT's start; from our default start the bar is only sanity.
        let bar = if init.is_some() {
            pot + 1e-6
        } else {
            1.5 * pot
        };
        assert!(
            r.objective <= bar,
            "{label}: ours {} vs POT {pot}",
            r.objective
        );
        // The objective is consistent with the returned barycenter and couplings.
        let mut check = 0.0;
        for ((c, t), w) in cs.iter().zip(&r.couplings).zip(&weights) {
            check += w * gw_value(r.c.view(), c.view(), t.view(), Loss::Square).unwrap();
        }
        assert!(
            (check - r.objective).abs() < 1e-12,
            "{label}: {check} vs {}",
            r.objective
        );
        let sym = (&r.c - &r.c.t()).iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(sym < 1e-12);
    }
}
