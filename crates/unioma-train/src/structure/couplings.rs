//! The couplings the GW term holds: the pairing of samples, solved plans, and the products
//! `Tᵀ C T` and `T K Tᵀ` (gathers where a plan has one non-zero per row).

use ndarray::Array2;

/// The pairing coupling of `n` batch positions with a modality's rows at positions `rows`
/// (sorted): each position sends its mass `1/n` to the row at or before it (the first row
/// takes the positions before it). `None` unless every row then receives exactly
/// `1/rows.len()` (all rows, or every k-th row of a batch of k * rows.len()).
pub fn pairing_coupling(n: usize, rows: &[usize]) -> Option<Array2<f64>> {
    let col = pairing_columns(n, rows)?;
    let mut t = Array2::zeros((n, rows.len()));
    for (p, &c) in col.iter().enumerate() {
        t[[p, c]] = 1.0 / n as f64;
    }
    Some(t)
}

/// The row each batch position is paired with ([`pairing_coupling`]'s single non-zero per row).
pub(super) fn pairing_columns(n: usize, rows: &[usize]) -> Option<Vec<usize>> {
    let nm = rows.len();
    if nm == 0 || !n.is_multiple_of(nm) {
        return None;
    }
    let mut col = Vec::with_capacity(n);
    let mut c = 0;
    for p in 0..n {
        while c + 1 < nm && rows[c + 1] <= p {
            c += 1;
        }
        col.push(c);
    }
    let mut count = vec![0usize; nm];
    col.iter().for_each(|&c| count[c] += 1);
    count.iter().all(|&k| k == n / nm).then_some(col)
}

/// A coupling held for the GW term: dense, or with one non-zero per row (the pairing, a
/// permutation plan), where `Tᵀ C T` is a gather.
pub(super) enum Plan {
    Dense(Array2<f64>),
    Assigned {
        col: Vec<usize>,
        mass: Vec<f64>,
        cols: usize,
    },
}

impl Plan {
    pub(super) fn of(t: Array2<f64>) -> Self {
        match row_assignment(&t) {
            Some((col, mass)) => Plan::Assigned {
                col,
                mass,
                cols: t.ncols(),
            },
            None => Plan::Dense(t),
        }
    }

    /// `Tᵀ C T` (`nm x nm`).
    pub(super) fn pull_back(&self, c: &Array2<f64>) -> Array2<f64> {
        match self {
            Plan::Dense(t) => t.t().dot(c).dot(t),
            Plan::Assigned { col, mass, cols } => {
                let mut g = Array2::zeros((*cols, *cols));
                for (i, c_row) in c.rows().into_iter().enumerate() {
                    for (k, &v) in c_row.iter().enumerate() {
                        g[[col[i], col[k]]] += mass[i] * mass[k] * v;
                    }
                }
                g
            }
        }
    }
}

/// `(col, mass)` of each row when every row of `t` has exactly one non-zero (the shape of the
/// pairing coupling, and of a permutation plan), so products with `t` are gathers, O(N²)
/// instead of dense O(N³) products.
pub(super) fn row_assignment(t: &Array2<f64>) -> Option<(Vec<usize>, Vec<f64>)> {
    let mut col = Vec::with_capacity(t.nrows());
    let mut mass = Vec::with_capacity(t.nrows());
    for row in t.rows() {
        let mut nz = row.iter().enumerate().filter(|(_, v)| **v != 0.0);
        let (j, &w) = nz.next()?;
        if nz.next().is_some() {
            return None;
        }
        col.push(j);
        mass.push(w);
    }
    Some((col, mass))
}

/// `Tᵀ C T` (`nm x nm`) for a coupling `t` (`n x nm`) and `C` (`n x n`).
#[cfg(test)]
pub(super) fn pull_back(t: &Array2<f64>, c: &Array2<f64>) -> Array2<f64> {
    Plan::of(t.clone()).pull_back(c)
}

/// `T K Tᵀ` (`n x n`) for a coupling `t` (`n x nm`) and `K` (`nm x nm`).
pub(super) fn push_forward(t: &Array2<f64>, k: &Array2<f64>) -> Array2<f64> {
    let Some((col, mass)) = row_assignment(t) else {
        return t.dot(k).dot(&t.t());
    };
    let n = t.nrows();
    Array2::from_shape_fn((n, n), |(i, l)| mass[i] * mass[l] * k[[col[i], col[l]]])
}

/// [`pairing_coupling`] for a config key that holds couplings at the pairing (`key`): its
/// absence is that key's error.
pub(super) fn held_pairing(
    n: usize,
    rows: &[usize],
    key: &'static str,
) -> std::result::Result<Array2<f64>, unioma_ot::OtError> {
    pairing_coupling(n, rows).ok_or_else(|| uneven_rows(n, rows.len(), key))
}

pub(super) fn uneven_rows(n: usize, rows: usize, key: &'static str) -> unioma_ot::OtError {
    unioma_ot::OtError::InvalidOption {
        name: key,
        reason: format!(
            "`pairing` needs each modality's rows spread evenly over the batch ({rows} of {n})"
        ),
    }
}
