//! GW value and its gradients with respect to both structure matrices with the coupling held
//! fixed (envelope theorem), so a trainer can put the GW term into its autograd graph.
//!
//! Square loss: `dGW/dC1 = 2 C1 ⊙ ppᵀ - 2 T C2 Tᵀ`, `dGW/dC2 = 2 C2 ⊙ qqᵀ - 2 Tᵀ C1 T`.
//! KL loss (POT's convention): `dGW/dC1 = log C1 ⊙ ppᵀ - T log(C2) Tᵀ`,
//! `dGW/dC2 = qqᵀ - (Tᵀ C1 T) ⊘ C2`. `p`, `q` are the plan's own marginals.
//! When the plan is a scaled permutation both are `O(n²)`: `T C2 Tᵀ` is a re-indexing of `C2`.

use ndarray::{Array2, ArrayView2};

use crate::error::{OtError, Result};
use crate::linalg::{dot, gemm, gemm_bt, matvec, matvec_t};
use crate::loss::Loss;
use crate::validate;

/// Value and gradients at a fixed coupling.
#[derive(Debug, Clone, PartialEq)]
pub struct FixedPlanGradients {
    /// `GW(T) = sum L(C1_ik, C2_jl) T_ij T_kl`.
    pub value: f64,
    /// `∂GW/∂C1`, `n1×n1`.
    pub grad_c1: Array2<f64>,
    /// `∂GW/∂C2`, `n2×n2`.
    pub grad_c2: Array2<f64>,
}

/// `sigma` when `t` (n×n) is `P_sigma / n` exactly (one equal non-zero per row and column).
pub fn plan_permutation(t: &[f64], n1: usize, n2: usize) -> Option<Vec<usize>> {
    if n1 != n2 || n1 == 0 {
        return None;
    }
    let m = 1.0 / n1 as f64;
    let mut sigma = vec![usize::MAX; n1];
    let mut seen = vec![false; n2];
    for i in 0..n1 {
        for (j, &v) in t[i * n2..(i + 1) * n2].iter().enumerate() {
            if v != 0.0 {
                if sigma[i] != usize::MAX || seen[j] || (v - m).abs() > 1e-15 {
                    return None;
                }
                sigma[i] = j;
                seen[j] = true;
            }
        }
        if sigma[i] == usize::MAX {
            return None;
        }
    }
    Some(sigma)
}

/// GW value of a fixed plan (no optimisation).
pub fn gw_value(
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    plan: ArrayView2<'_, f64>,
    loss: Loss,
) -> Result<f64> {
    Ok(fixed_plan_gradients(c1, c2, plan, loss)?.value)
}

/// Value and both gradients at `plan`.
///
/// ```
/// use ndarray::{array, Array2};
/// use unioma_ot::{fixed_plan_gradients, Loss};
/// let c = array![[0.0, 1.0], [1.0, 0.0]];
/// let t = Array2::eye(2) / 2.0;
/// let g = fixed_plan_gradients(c.view(), c.view(), t.view(), Loss::Square).unwrap();
/// assert_eq!(g.value, 0.0);
/// assert!(g.grad_c2.iter().all(|v| v.abs() < 1e-15));
/// ```
pub fn fixed_plan_gradients(
    c1: ArrayView2<'_, f64>,
    c2: ArrayView2<'_, f64>,
    plan: ArrayView2<'_, f64>,
    loss: Loss,
) -> Result<FixedPlanGradients> {
    let (c1, n1) = validate::square_matrix("C1", c1)?;
    let (c2, n2) = validate::square_matrix("C2", c2)?;
    if plan.dim() != (n1, n2) {
        return Err(OtError::InvalidOption {
            name: "plan",
            reason: format!(
                "plan has shape {:?}, expected ({n1}, {n2}) (C1 rows × C2 rows)",
                plan.dim()
            ),
        });
    }
    let t = validate::finite_matrix("plan", plan)?;
    loss.check_domain(&c1, n1, &c2, n2)?;
    let (value, g1, g2) = value_and_grads(&c1, n1, &c2, n2, &t, loss);
    Ok(FixedPlanGradients {
        value,
        grad_c1: Array2::from_shape_vec((n1, n1), g1).expect("n1×n1"),
        grad_c2: Array2::from_shape_vec((n2, n2), g2).expect("n2×n2"),
    })
}

/// Slice-level core of [`fixed_plan_gradients`].
pub(crate) fn value_and_grads(
    c1: &[f64],
    n1: usize,
    c2: &[f64],
    n2: usize,
    t: &[f64],
    loss: Loss,
) -> (f64, Vec<f64>, Vec<f64>) {
    let p = matvec(t, n1, n2, &vec![1.0; n2]);
    let q = matvec_t(t, n1, n2, &vec![1.0; n1]);
    // tc2t = T h(C2) Tᵀ and tc1t = Tᵀ C1 T, with h the identity (square) or log (KL).
    let h2: Vec<f64> = match loss {
        Loss::Square => c2.to_vec(),
        Loss::Kl => c2.iter().map(|&b| b.ln()).collect(),
    };
    let (tc2t, tc1t) = match plan_permutation(t, n1, n2) {
        Some(sigma) => {
            let n = n1;
            let w = 1.0 / (n * n) as f64;
            let mut inv = vec![0; n];
            sigma.iter().enumerate().for_each(|(i, &j)| inv[j] = i);
            let mut a = vec![0.0; n * n];
            let mut b = vec![0.0; n * n];
            for i in 0..n {
                for k in 0..n {
                    a[i * n + k] = w * h2[sigma[i] * n + sigma[k]];
                    b[i * n + k] = w * c1[inv[i] * n + inv[k]];
                }
            }
            (a, b)
        }
        None => {
            let mut tmp = vec![0.0; n1 * n2];
            let mut a = vec![0.0; n1 * n1];
            gemm(n1, n2, n2, 1.0, t, &h2, 0.0, &mut tmp); // T h2
            gemm_bt(n1, n2, n1, 1.0, &tmp, t, 0.0, &mut a); // T h2 Tᵀ
            let tt = crate::linalg::transpose(t, n1, n2);
            let mut tmp2 = vec![0.0; n2 * n1];
            let mut b = vec![0.0; n2 * n2];
            gemm(n2, n1, n1, 1.0, &tt, c1, 0.0, &mut tmp2); // Tᵀ C1
            gemm(n2, n1, n2, 1.0, &tmp2, t, 0.0, &mut b); // Tᵀ C1 T
            (a, b)
        }
    };
    let f1: Vec<f64> = c1.iter().map(|&a| loss.f1(a)).collect();
    let f2: Vec<f64> = c2.iter().map(|&b| loss.f2(b)).collect();
    let c0 = dot(&p, &matvec(&f1, n1, n1, &p)) + dot(&q, &matvec(&f2, n2, n2, &q));
    // sum h1(C1) ⊙ (T h2(C2) Tᵀ) is the cross term <T, H1 T H2ᵀ> (up to h2's factor 2 for square).
    let cross = dot(c1, &tc2t);
    let (value, g1, g2) = match loss {
        Loss::Square => {
            let value = c0 - 2.0 * cross;
            let g1 = (0..n1 * n1)
                .map(|k| 2.0 * c1[k] * p[k / n1] * p[k % n1] - 2.0 * tc2t[k])
                .collect();
            let g2 = (0..n2 * n2)
                .map(|k| 2.0 * c2[k] * q[k / n2] * q[k % n2] - 2.0 * tc1t[k])
                .collect();
            (value, g1, g2)
        }
        Loss::Kl => {
            let value = c0 - cross;
            let g1 = (0..n1 * n1)
                .map(|k| c1[k].max(f64::MIN_POSITIVE).ln() * p[k / n1] * p[k % n1] - tc2t[k])
                .collect();
            let g2 = (0..n2 * n2)
                .map(|k| q[k / n2] * q[k % n2] - tc1t[k] / c2[k])
                .collect();
            (value, g1, g2)
        }
    };
    (value, g1, g2)
}
