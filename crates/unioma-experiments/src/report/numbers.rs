//! Summary statistics and the way the tables print numbers.

/// Mean and sample standard deviation (NaN for no values, 0 for one).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n;
    let s = if v.len() > 1 {
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    (m, s)
}

/// The mean of `v` (`None` for no values).
pub(crate) fn mean_of(v: impl Iterator<Item = f64>) -> Option<f64> {
    let v: Vec<f64> = v.collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// A number as the tables print it: 4 decimals below 1, 3 below 100, 1 above.
pub(crate) fn fmt(x: f64) -> String {
    // No "-0.0000" for differences that round to zero.
    let x = if x.abs() < 5e-5 { 0.0 } else { x };
    if !x.is_finite() {
        "–".into()
    } else if x.abs() >= 100.0 {
        format!("{x:.1}")
    } else if x.abs() >= 1.0 {
        format!("{x:.3}")
    } else {
        format!("{x:.4}")
    }
}
