//! Finite but extreme inputs: the kernels and metrics either give the result of the same input
//! at an ordinary scale (they are computed in a scaled domain) or refuse with a message that
//! says what is wrong — never inf, NaN or a silently constant kernel, and never "non-finite
//! value" for a finite input.

use ndarray::{array, Array2, Array3};
use unioma_kernels::{
    cka, cosine_kernel, linear_kernel, rbf_kernel, trace_term, KernelError, Standardizer, Tck,
    TckOptions,
};

fn features() -> Array2<f64> {
    array![[0.0, 1.0], [1.0, 3.0], [2.5, -1.0], [4.0, 0.5], [-1.0, 2.0]]
}

fn close(a: &Array2<f64>, b: &Array2<f64>, tol: f64) {
    assert_eq!(a.dim(), b.dim());
    for (x, y) in a.iter().zip(b) {
        assert!(x.is_finite() && (x - y).abs() <= tol, "{x} vs {y}");
    }
}

#[test]
fn rbf_with_the_median_heuristic_is_scale_free_up_to_f64_max() {
    let x = features();
    let (k, g) = rbf_kernel(x.view(), None).unwrap();
    for s in [1e-150, 1e-130, 1e130, 1e150] {
        let (ks, gs) = rbf_kernel((&x * s).view(), None).unwrap();
        close(&ks, &k, 1e-12);
        assert!((gs * s * s / g - 1.0).abs() < 1e-9, "{s}: gamma {gs}");
    }
    // At 1e±200 the gamma in the input's units (1e∓400) is not representable: refused, saying
    // so (the unscaled computation gave a constant kernel or NaN).
    for s in [1e-200, 1e200, 1e300] {
        let e = rbf_kernel((&x * s).view(), None).unwrap_err();
        assert!(matches!(e, KernelError::Range { .. }), "{e}");
        assert!(
            e.to_string().contains("gamma") && !e.to_string().contains("non-finite"),
            "{e}"
        );
    }
    // An explicit gamma on huge inputs: far pairs are 0, the diagonal 1, nothing NaN.
    let (k, _) = rbf_kernel((&x * 1e250).view(), Some(1.0)).unwrap();
    for i in 0..5 {
        for j in 0..5 {
            assert_eq!(k[[i, j]], if i == j { 1.0 } else { 0.0 });
        }
    }
}

#[test]
fn standardising_extreme_columns_gives_the_ordinary_result() {
    let x = features();
    let z = Standardizer::fit(x.view())
        .unwrap()
        .transform(x.view())
        .unwrap();
    for s in [1e-300, 1e-200, 1e200, 1e300] {
        let xs = &x * s;
        let st = Standardizer::fit(xs.view()).unwrap();
        close(&st.transform(xs.view()).unwrap(), &z, 1e-9);
    }
    // Values at ±f64::MAX: the deviation itself overflows, and the refusal says so.
    let e = Standardizer::fit(array![[f64::MAX], [-f64::MAX]].view()).unwrap_err();
    assert!(e.to_string().contains("standard deviation exceeds"), "{e}");
    // Ordinary inputs are untouched bit for bit by the scaled path (it is not taken).
    let st = Standardizer::fit(x.view()).unwrap();
    assert_eq!(st.transform(x.view()).unwrap(), z);
}

#[test]
fn cosine_and_cka_are_scale_free_and_linear_refuses_overflow() {
    let x = features();
    let c = cosine_kernel(x.view()).unwrap();
    let mut rows = x.clone();
    rows.row_mut(0).mapv_inplace(|v| v * 1e300);
    rows.row_mut(1).mapv_inplace(|v| v * 1e-300);
    close(&cosine_kernel(rows.view()).unwrap(), &c, 1e-12);
    let k = linear_kernel(x.view()).unwrap();
    let e = linear_kernel((&x * 1e200).view()).unwrap_err();
    assert!(e.to_string().contains("exceed f64's range"), "{e}");
    let (kr, _) = rbf_kernel(x.view(), Some(0.3)).unwrap();
    let base = cka(k.view(), kr.view()).unwrap();
    for s in [1e-250, 1e250] {
        let v = cka((&k * s).view(), kr.view()).unwrap();
        assert!((v - base).abs() < 1e-12, "{s}: {v} vs {base}");
    }
    let t = Array2::from_elem((5, 5), 0.04);
    let e = trace_term((&k * 1e200).view(), (&k * 1e200).view(), t.view()).unwrap_err();
    assert!(e.to_string().contains("exceeds f64's range"), "{e}");
}

#[test]
fn tck_refuses_series_at_a_scale_where_it_degenerates() {
    // Two clusters of sine-like series.
    let (n, t) = (16, 12);
    let x = Array3::from_shape_fn((n, t, 1), |(i, tt, _)| {
        let phase = if i % 2 == 0 { 0.0 } else { 1.5 };
        (tt as f64 * 0.5 + phase).sin() + 0.01 * i as f64
    });
    let opts = TckOptions {
        randomisations: 3,
        components: Some(3),
        ..Default::default()
    };
    Tck::fit(x.view(), &opts).unwrap();
    for s in [1e100, 1e200, 1e300] {
        let e = Tck::fit((&x * s).view(), &opts).unwrap_err();
        assert!(matches!(e, KernelError::Range { .. }), "{s}: {e}");
        assert!(e.to_string().contains("z-score"), "{s}: {e}");
    }
}
