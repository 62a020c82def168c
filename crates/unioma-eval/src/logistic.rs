//! Multinomial logistic regression probe (L2 penalty chosen on validation) and the
//! trajectory-pair discrimination task built on it.

use ndarray::{s, Array1, Array2, ArrayView1, ArrayView2, Axis};

use crate::{EvalError, Result};

/// Penalties tried by [`logistic_probe`].
pub const LOGISTIC_PENALTIES: [f64; 5] = [1e-4, 1e-3, 1e-2, 1e-1, 1.0];

/// Outcome of a classification probe.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassifierResult {
    /// Penalty chosen on validation.
    pub penalty: f64,
    /// Validation accuracy at that penalty, in [0, 1].
    pub val_accuracy: f64,
    /// Test accuracy, in [0, 1].
    pub test_accuracy: f64,
}

/// A fitted multinomial logistic model on standardised features.
#[derive(Debug, Clone)]
pub struct Logistic {
    mean: Array1<f64>,
    std: Array1<f64>,
    /// `(D + 1, K)`: weights and, in the last row, the biases.
    w: Array2<f64>,
}

fn softmax_rows(z: &mut Array2<f64>) {
    for mut row in z.rows_mut() {
        let m = row.fold(f64::NEG_INFINITY, |a, &b| a.max(b));
        row.mapv_inplace(|v| (v - m).exp());
        let s = row.sum();
        row /= s;
    }
}

fn with_bias(x: &Array2<f64>) -> Array2<f64> {
    let mut out = Array2::ones((x.nrows(), x.ncols() + 1));
    out.slice_mut(s![.., ..x.ncols()]).assign(x);
    out
}

impl Logistic {
    /// Fits by full-batch gradient descent with Nesterov momentum on the mean cross-entropy
    /// plus `penalty |W|²` (biases unpenalised). Labels must lie in `0..classes`.
    pub fn fit(
        x: ArrayView2<'_, f64>,
        y: &[usize],
        classes: usize,
        penalty: f64,
        iterations: usize,
    ) -> Result<Self> {
        if x.nrows() != y.len() || x.nrows() == 0 {
            return Err(EvalError::Shape {
                what: "logistic probe",
                reason: format!("{} feature rows, {} labels", x.nrows(), y.len()),
            });
        }
        if let Some(&bad) = y.iter().find(|&&c| c >= classes) {
            return Err(EvalError::Shape {
                what: "logistic probe",
                reason: format!("label {bad} >= {classes} classes"),
            });
        }
        let mean = x.mean_axis(Axis(0)).expect("rows");
        let std = x
            .std_axis(Axis(0), 0.0)
            .mapv(|s| if s > 1e-12 { s } else { 1.0 });
        let xb = with_bias(&((&x - &mean) / &std));
        let (n, d1) = xb.dim();
        let mut onehot = Array2::zeros((n, classes));
        for (i, &c) in y.iter().enumerate() {
            onehot[[i, c]] = 1.0;
        }
        // Step 1/L with L bounding the Hessian: |X|²/(2n) per class block plus the penalty.
        let lipschitz = xb.iter().map(|v| v * v).sum::<f64>() / (2.0 * n as f64) + 2.0 * penalty;
        let step = 1.0 / lipschitz.max(1e-12);
        let mut w = Array2::<f64>::zeros((d1, classes));
        let mut prev = w.clone();
        for t in 0..iterations {
            let beta = t as f64 / (t as f64 + 3.0);
            let look = &w + &((&w - &prev) * beta);
            let mut p = xb.dot(&look);
            softmax_rows(&mut p);
            let mut grad = xb.t().dot(&(p - &onehot)) / n as f64;
            let mut reg = look.clone() * (2.0 * penalty);
            reg.row_mut(d1 - 1).fill(0.0);
            grad += &reg;
            prev = w;
            w = look - grad * step;
        }
        Ok(Logistic { mean, std, w })
    }

    /// Predicted classes of `x`.
    pub fn predict(&self, x: ArrayView2<'_, f64>) -> Vec<usize> {
        let xb = with_bias(&((&x - &self.mean) / &self.std));
        xb.dot(&self.w)
            .rows()
            .into_iter()
            .map(|r| {
                r.iter()
                    .enumerate()
                    .fold(
                        (0, f64::NEG_INFINITY),
                        |a, (k, &v)| if v > a.1 { (k, v) } else { a },
                    )
                    .0
            })
            .collect()
    }

    /// Accuracy on `(x, y)` in [0, 1].
    pub fn accuracy(&self, x: ArrayView2<'_, f64>, y: &[usize]) -> f64 {
        let p = self.predict(x);
        p.iter().zip(y).filter(|(a, b)| a == b).count() as f64 / y.len().max(1) as f64
    }
}

/// Logistic probe: fit on train for each penalty, choose on validation accuracy, report test.
pub fn logistic_probe(
    train: (ArrayView2<'_, f64>, &[usize]),
    val: (ArrayView2<'_, f64>, &[usize]),
    test: (ArrayView2<'_, f64>, &[usize]),
    classes: usize,
) -> Result<ClassifierResult> {
    let mut best: Option<ClassifierResult> = None;
    for &penalty in &LOGISTIC_PENALTIES {
        let m = Logistic::fit(train.0, train.1, classes, penalty, 300)?;
        let v = m.accuracy(val.0, val.1);
        if best.as_ref().is_none_or(|b| v > b.val_accuracy) {
            best = Some(ClassifierResult {
                penalty,
                val_accuracy: v,
                test_accuracy: m.accuracy(test.0, test.1),
            });
        }
    }
    Ok(best.expect("at least one penalty"))
}

/// Balanced pairs of rows `(i, j, same)` drawn with a deterministic stream: half with the
/// same group, half with different groups (`count` pairs in all, fewer if a kind is absent).
pub fn balanced_pairs(
    groups: ArrayView1<'_, i64>,
    count: usize,
    seed: u64,
) -> Vec<(usize, usize, bool)> {
    let n = groups.len();
    let mut state = seed ^ 0x9E37_79B9_7F4A_7C15;
    let mut next = move || {
        // SplitMix64: enough for sampling indices reproducibly without a dependency.
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (z ^ (z >> 31)) as usize
    };
    let mut out = Vec::with_capacity(count);
    let (mut same, mut diff) = (0, 0);
    let half = count / 2;
    let mut tries = 0;
    while (same < half || diff < half) && tries < 100 * count.max(1) && n >= 2 {
        tries += 1;
        let (i, j) = (next() % n, next() % n);
        if i == j {
            continue;
        }
        let is_same = groups[i] == groups[j];
        if is_same && same < half {
            same += 1;
            out.push((i, j, true));
        } else if !is_same && diff < half {
            diff += 1;
            out.push((i, j, false));
        }
    }
    out
}

/// Pair features `[|e_i - e_j|, e_i * e_j]`.
pub fn pair_features(
    e: ArrayView2<'_, f64>,
    pairs: &[(usize, usize, bool)],
) -> (Array2<f64>, Vec<usize>) {
    let d = e.ncols();
    let mut x = Array2::zeros((pairs.len(), 2 * d));
    let mut y = Vec::with_capacity(pairs.len());
    for (k, &(i, j, same)) in pairs.iter().enumerate() {
        for c in 0..d {
            x[[k, c]] = (e[[i, c]] - e[[j, c]]).abs();
            x[[k, d + c]] = e[[i, c]] * e[[j, c]];
        }
        y.push(usize::from(same));
    }
    (x, y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn separable_classes_are_learned_and_noise_is_not() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut make = |n: usize| {
            let y: Vec<usize> = (0..n).map(|i| i % 3).collect();
            let x = Array2::from_shape_fn((n, 4), |(i, j)| {
                let c = y[i] as f64;
                (if j == 0 {
                    c
                } else if j == 1 {
                    -c
                } else {
                    0.0
                }) + 0.2 * (rng.random::<f64>() - 0.5)
            });
            (x, y)
        };
        let (a, b, c) = (make(150), make(60), make(60));
        let r = logistic_probe(
            (a.0.view(), &a.1),
            (b.0.view(), &b.1),
            (c.0.view(), &c.1),
            3,
        )
        .unwrap();
        assert!(r.test_accuracy > 0.95, "{r:?}");
        let noise = Array2::from_shape_fn((60, 4), |_| rng.random::<f64>());
        let r = logistic_probe(
            (a.0.view(), &a.1),
            (b.0.view(), &b.1),
            (noise.view(), &c.1),
            3,
        )
        .unwrap();
        assert!(r.test_accuracy < 0.6, "{r:?}");
    }

    #[test]
    fn pairs_are_balanced_and_reproducible() {
        let g = ndarray::Array1::from_iter((0..40).map(|i| (i / 10) as i64));
        let p = balanced_pairs(g.view(), 20, 3);
        assert_eq!(p.len(), 20);
        assert_eq!(p.iter().filter(|x| x.2).count(), 10);
        assert_eq!(p, balanced_pairs(g.view(), 20, 3));
        assert!(p.iter().all(|&(i, j, s)| (g[i] == g[j]) == s && i != j));
    }
}
