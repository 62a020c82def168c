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

/// `sum(values)` in eight lanes, as [`dot`].
pub(crate) fn sum(values: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let mut chunks = values.chunks_exact(8);
    for c in &mut chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    let tail: f64 = chunks.remainder().iter().sum();
    lanes_sum(&acc) + tail
}

/// `exp` of every value in place, in a branch-free form the compiler vectorises (libm's `exp`
/// is a call per value): `x = n ln 2 + r` with `|r| <= ln 2 / 2` (Cody–Waite, fdlibm's split of
/// `ln 2`), `e^r` by its degree-13 Taylor polynomial (truncation below 1e-17), `2^n` built as
/// two powers of two so that subnormal results round once. Within 1 ulp of `f64::exp`;
/// infinite above about 709.78, 0 below about -745.1, NaN kept. A value's result does not
/// depend on where it sits in the slice (the tail runs through the same lanes), so a symmetric
/// matrix stays exactly symmetric.
///
/// ```
/// let xs = [0.0, -1.0, 2.5, -700.0, 1.0, 709.5, -740.0];
/// let mut v = xs;
/// unioma_ot::exp_in_place(&mut v);
/// for (e, x) in v.iter().zip(xs) {
///     assert!((e - x.exp()).abs() <= 4.0 * f64::EPSILON * x.exp() + f64::MIN_POSITIVE * f64::EPSILON);
/// }
/// ```
pub fn exp_in_place(values: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function is compiled for.
        unsafe { exp_in_place_avx2(values) };
        return;
    }
    exp_chunks::<false>(values);
}

/// [`exp_chunks`] compiled for AVX2 with fused multiply-adds (four lanes per register).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn exp_in_place_avx2(values: &mut [f64]) {
    exp_chunks::<true>(values);
}

#[inline(always)]
fn exp_chunks<const FUSED: bool>(values: &mut [f64]) {
    // Eight values at a time: independent vector chains through the polynomial, whose steps
    // would otherwise wait on each other's latency.
    let mut chunks = values.chunks_exact_mut(8);
    for c in &mut chunks {
        let mut x = [0.0; 8];
        x.copy_from_slice(c);
        c.copy_from_slice(&exp_lanes::<FUSED>(x));
    }
    let rest = chunks.into_remainder();
    let mut x = [0.0; 8];
    x[..rest.len()].copy_from_slice(rest);
    let e = exp_lanes::<FUSED>(x);
    rest.copy_from_slice(&e[..rest.len()]);
}

#[inline(always)]
fn exp_lanes<const FUSED: bool>(x: [f64; 8]) -> [f64; 8] {
    let mut out = [0.0; 8];
    let mut r = [0.0; 8];
    let mut m = [0u64; 8];
    for l in 0..8 {
        (r[l], m[l]) = exp_reduce(x[l]);
    }
    let mut p = [1.0f64 / 6_227_020_800.0; 8];
    for c in EXP_TAYLOR {
        for l in 0..8 {
            // A fused step only where the CPU has it (else `mul_add` is a library call).
            p[l] = if FUSED {
                p[l].mul_add(r[l], c)
            } else {
                p[l] * r[l] + c
            };
        }
    }
    for l in 0..8 {
        out[l] = exp_scale(p[l], m[l]);
    }
    out
}

/// `1/k!` for k = 12 down to 0 (the degree-13 term starts the Horner scheme).
const EXP_TAYLOR: [f64; 13] = [
    1.0 / 479_001_600.0,
    1.0 / 39_916_800.0,
    1.0 / 3_628_800.0,
    1.0 / 362_880.0,
    1.0 / 40_320.0,
    1.0 / 5_040.0,
    1.0 / 720.0,
    1.0 / 120.0,
    1.0 / 24.0,
    1.0 / 6.0,
    0.5,
    1.0,
    1.0,
];

/// Adding 1.5 * 2^52 rounds to an integer (ties to even) and leaves it in the low bits.
const EXP_ROUND: f64 = 6_755_399_441_055_744.0;

/// `x = n ln 2 + r`: `r` and `m = n + 1077` (as the low bits of an integer).
#[inline(always)]
fn exp_reduce(x: f64) -> (f64, u64) {
    const LOG2_E: f64 = std::f64::consts::LOG2_E;
    // fdlibm's ln 2 = HI + LO, HI with 21 trailing zero bits: `n HI` is exact for |n| < 2^21.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // A NaN passes through `clamp` unchanged.
    let x = x.clamp(-746.0, 710.0);
    let t = x * LOG2_E + EXP_ROUND;
    let nf = t - EXP_ROUND;
    let r = (x - nf * LN2_HI) - nf * LN2_LO;
    let m = t
        .to_bits()
        .wrapping_sub(EXP_ROUND.to_bits())
        .wrapping_add(1077);
    (r, m)
}

/// `p 2^n` for `m = n + 1077` of [`exp_reduce`].
#[inline(always)]
fn exp_scale(p: f64, m: u64) -> f64 {
    // n = round(x log2 e) in [-1076, 1024], m = n + 1077 > 0, so halving is a logical shift:
    // n = (hi - 539) + (lo - 538) with both parts in [-539, 513], normal powers of two (biased
    // exponents hi + 484 and lo + 485), and p 2^(hi - 539) is exact.
    let hi = m >> 1;
    let lo = m - hi;
    p * f64::from_bits((hi + 484) << 52) * f64::from_bits((lo + 485) << 52)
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
    // Tiles of the upper triangle against their mirror, each tile's comparisons branch-free:
    // the mirror's strided reads stay within a few cache lines.
    const TILE: usize = 16;
    let apart = |i: usize, j: usize| {
        let d = (a[i * n + j] - a[j * n + i]).abs();
        d > atol || d.is_nan()
    };
    for bi in (0..n).step_by(TILE) {
        for bj in (bi..n).step_by(TILE) {
            let mut bad = false;
            for i in bi..(bi + TILE).min(n) {
                for j in bj.max(i + 1)..(bj + TILE).min(n) {
                    bad |= apart(i, j);
                }
            }
            if bad {
                return false;
            }
        }
    }
    true
}

/// Whether a square matrix is symmetric to `1e-10` relative to its largest entry (an absolute
/// tolerance would call any matrix of tiny entries symmetric).
pub(crate) fn is_symmetric_rel(a: &[f64], n: usize) -> bool {
    let scale = crate::validate::max_abs_slice(a);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Units in the last place between two positive finite values.
    fn ulps(a: f64, b: f64) -> u64 {
        a.to_bits().abs_diff(b.to_bits())
    }

    #[test]
    fn exp_in_place_is_within_one_ulp_of_exp() {
        // A dense sweep of the kernels' range and a coarse one of f64's, odd length (tail).
        let xs: Vec<f64> = (0..200_001)
            .map(|k| -64.0 + 64.0 * k as f64 / 200_000.0)
            .chain((0..14_551).map(|k| -745.0 + 0.1 * k as f64))
            .collect();
        // The dispatched path (AVX2 and FMA where the CPU has them) and the portable one.
        let mut dispatched = xs.clone();
        exp_in_place(&mut dispatched);
        let mut portable = xs.clone();
        exp_chunks::<false>(&mut portable);
        let mut worst = 0;
        for (x, v) in xs.iter().cycle().zip(dispatched.iter().chain(&portable)) {
            let r = x.exp();
            if r >= f64::MIN_POSITIVE && r.is_finite() {
                worst = worst.max(ulps(*v, r));
            } else {
                // Subnormal or overflowing results: the absolute error of a subnormal.
                assert!(
                    (v - r).abs() <= 1e-300 || (r.is_infinite() && v.is_infinite()),
                    "{x}: {v} vs {r}"
                );
            }
        }
        assert!(worst <= 1, "worst {worst} ulps");
        for fused in [false, true] {
            let mut special = [
                f64::NAN,
                f64::NEG_INFINITY,
                f64::INFINITY,
                0.0,
                800.0,
                -800.0,
            ];
            if fused {
                exp_in_place(&mut special);
            } else {
                exp_chunks::<false>(&mut special);
            }
            assert!(special[0].is_nan());
            assert_eq!(
                &special[1..],
                &[0.0, f64::INFINITY, 1.0, f64::INFINITY, 0.0]
            );
        }
    }

    #[test]
    fn lane_sums_and_scans_agree_with_plain_loops() {
        let v: Vec<f64> = (0..1027)
            .map(|k| ((k * 37) % 101) as f64 / 7.0 - 5.0)
            .collect();
        let plain: f64 = v.iter().sum();
        assert!((sum(&v) - plain).abs() <= 1e-12 * plain.abs().max(1.0));
        let n = 37;
        let mut a: Vec<f64> = (0..n * n).map(|k| ((k * 13) % 17) as f64).collect();
        for i in 0..n {
            for j in 0..i {
                a[i * n + j] = a[j * n + i];
            }
        }
        assert!(is_symmetric_rel(&a, n));
        a[5 * n + 30] += 1e-6;
        assert!(!is_symmetric_rel(&a, n));
        a[5 * n + 30] = f64::NAN;
        assert!(!is_symmetric(&a, n, 1.0));
    }
}
