//! Dense row-major kernels: GEMM through `matrixmultiply`, plus the small loops the solvers share.

/// `c = alpha * A · B + beta * c` with `c` row-major and contiguous, `A` (m×k) read from `a`
/// with strides `(ars, acs)` and `B` (k×n) from `b` with strides `(rs, cs)`.
#[allow(clippy::too_many_arguments)]
fn gemm_strided(
    m: usize,
    k: usize,
    n: usize,
    alpha: f64,
    a: &[f64],
    (ars, acs): (usize, usize),
    b: &[f64],
    (rs, cs): (usize, usize),
    beta: f64,
    c: &mut [f64],
) {
    // Checked in release too: the unsafe call below relies on these sizes.
    assert!(c.len() >= m * n, "GEMM operand sizes");
    assert!(
        m == 0 || k == 0 || a.len() > (m - 1) * ars + (k - 1) * acs,
        "GEMM operand sizes"
    );
    assert!(
        k == 0 || n == 0 || b.len() > (k - 1) * rs + (n - 1) * cs,
        "GEMM operand sizes"
    );
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: the asserts keep every address the strides reach inside the slices, and `c`
    // is a unique borrow, so it aliases neither `a` nor `b`.
    unsafe {
        matrixmultiply::dgemm(
            m,
            k,
            n,
            alpha,
            a.as_ptr(),
            ars as isize,
            acs as isize,
            b.as_ptr(),
            rs as isize,
            cs as isize,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// `c = alpha * a(m×k) · b(k×n) + beta * c`, all row-major and contiguous.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f64,
    a: &[f64],
    b: &[f64],
    beta: f64,
    c: &mut [f64],
) {
    gemm_strided(m, k, n, alpha, a, (k, 1), b, (n, 1), beta, c);
}

/// `c = alpha * aᵀ · b(k×n) + beta * c` where `a` is (k×m) row-major.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_at(
    m: usize,
    k: usize,
    n: usize,
    alpha: f64,
    a: &[f64],
    b: &[f64],
    beta: f64,
    c: &mut [f64],
) {
    gemm_strided(m, k, n, alpha, a, (1, m), b, (n, 1), beta, c);
}

/// `c = alpha * a(m×k) · bᵀ + beta * c` where `b` is (n×k) row-major.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_bt(
    m: usize,
    k: usize,
    n: usize,
    alpha: f64,
    a: &[f64],
    b: &[f64],
    beta: f64,
    c: &mut [f64],
) {
    gemm_strided(m, k, n, alpha, a, (k, 1), b, (1, k), beta, c);
}

/// `aᵀ` of a row-major (rows×cols) matrix.
pub(crate) fn transpose(a: &[f64], rows: usize, cols: usize) -> Vec<f64> {
    let mut t = vec![0.0; rows * cols];
    for i in 0..rows {
        for j in 0..cols {
            t[j * rows + i] = a[i * cols + j];
        }
    }
    t
}

/// Frobenius inner product, summed in eight lanes (a fixed order, so results do not depend
/// on the CPU): one running sum waited on each add, 4 cycles per element.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    dot_map(a, b, |x| x)
}

/// `sum f(m_k) w_k` in eight lanes, as [`dot`].
pub(crate) fn dot_map(m: &[f64], w: &[f64], f: impl Fn(f64) -> f64) -> f64 {
    let n = m.len().min(w.len());
    let (m, w) = (&m[..n], &w[..n]);
    let mut acc = [0.0f64; 8];
    let (cm, cw) = (m.chunks_exact(8), w.chunks_exact(8));
    let (rm, rw) = (cm.remainder(), cw.remainder());
    for (x, y) in cm.zip(cw) {
        for t in 0..8 {
            acc[t] += f(x[t]) * y[t];
        }
    }
    let tail: f64 = rm.iter().zip(rw).map(|(&x, y)| f(x) * y).sum();
    lanes_sum(&acc) + tail
}

/// Pairwise sum of eight lanes.
pub(crate) fn lanes_sum(acc: &[f64; 8]) -> f64 {
    ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]))
}

/// `y = m(rows×cols) · x`.
pub(crate) fn matvec(m: &[f64], rows: usize, cols: usize, x: &[f64]) -> Vec<f64> {
    (0..rows)
        .map(|i| dot(&m[i * cols..(i + 1) * cols], x))
        .collect()
}

/// `x = mᵀ · y` for row-major m (rows×cols).
pub(crate) fn matvec_t(m: &[f64], rows: usize, cols: usize, y: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; cols];
    for i in 0..rows {
        let yi = y[i];
        for (o, v) in out.iter_mut().zip(&m[i * cols..(i + 1) * cols]) {
            *o += yi * v;
        }
    }
    out
}

/// Whether a square row-major matrix equals its transpose within `atol`.
pub(crate) fn is_symmetric(a: &[f64], n: usize, atol: f64) -> bool {
    (0..n).all(|i| (i + 1..n).all(|j| (a[i * n + j] - a[j * n + i]).abs() <= atol))
}

/// Whether a square matrix is symmetric to `1e-10` relative to its largest entry (an absolute
/// tolerance would call any matrix of tiny entries symmetric).
pub(crate) fn is_symmetric_rel(a: &[f64], n: usize) -> bool {
    let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    is_symmetric(a, n, 1e-10 * scale)
}

/// Solves `A x = b` for a small symmetric positive definite `m x m` row-major `A` by Cholesky,
/// in place (`b` becomes `x`, `A` its factor); `false` where `A` is not positive definite.
pub(crate) fn solve_spd(a: &mut [f64], b: &mut [f64], m: usize) -> bool {
    for j in 0..m {
        let mut d = a[j * m + j];
        for k in 0..j {
            d -= a[j * m + k] * a[j * m + k];
        }
        if !(d.is_finite() && d > 0.0) {
            return false;
        }
        let d = d.sqrt();
        a[j * m + j] = d;
        for i in j + 1..m {
            let mut v = a[i * m + j];
            for k in 0..j {
                v -= a[i * m + k] * a[j * m + k];
            }
            a[i * m + j] = v / d;
        }
    }
    for i in 0..m {
        let mut v = b[i];
        for k in 0..i {
            v -= a[i * m + k] * b[k];
        }
        b[i] = v / a[i * m + i];
    }
    for i in (0..m).rev() {
        let mut v = b[i];
        for k in i + 1..m {
            v -= a[k * m + i] * b[k];
        }
        b[i] = v / a[i * m + i];
    }
    true
}
