//! Cross-modal retrieval: queries of one modality rank the gallery of another by cosine
//! similarity; relevant = same label (object).

use ndarray::{ArrayView1, ArrayView2};

use crate::{EvalError, Result};

/// Mean average precision of `queries -> gallery`: for each query, the full ranking of the
/// gallery by cosine similarity (ties broken by gallery order), AP = sum over relevant ranks r
/// of (hits within r) / r divided by the number of relevant items; queries without a relevant
/// item are skipped.
///
/// ```
/// use ndarray::array;
/// let q = array![[1.0, 0.0], [0.9, 0.1], [0.0, 1.0], [0.1, 0.9]];
/// let g = array![[1.0, 0.05], [0.2, 1.0], [0.8, 0.3], [0.0, 1.0]];
/// let l = array![0, 0, 1, 1];
/// let m = unioma_eval::retrieval::mean_average_precision(q.view(), l.view(), g.view(), l.view()).unwrap();
/// assert!((m - 0.770833).abs() < 1e-6);
/// ```
pub fn mean_average_precision(
    queries: ArrayView2<'_, f64>,
    query_labels: ArrayView1<'_, i64>,
    gallery: ArrayView2<'_, f64>,
    gallery_labels: ArrayView1<'_, i64>,
) -> Result<f64> {
    if queries.nrows() != query_labels.len() || gallery.nrows() != gallery_labels.len() {
        return Err(EvalError::Shape {
            what: "retrieval",
            reason: "rows and labels differ in number".into(),
        });
    }
    if queries.ncols() != gallery.ncols() {
        return Err(EvalError::Shape {
            what: "retrieval",
            reason: format!(
                "queries have {} dims, gallery {}",
                queries.ncols(),
                gallery.ncols()
            ),
        });
    }
    let norm = |r: ArrayView1<'_, f64>| r.dot(&r).sqrt().max(1e-12);
    let gnorm: Vec<f64> = gallery.rows().into_iter().map(norm).collect();
    let (mut total, mut counted) = (0.0, 0usize);
    for (q, &lq) in queries.rows().into_iter().zip(query_labels) {
        let qn = norm(q);
        let mut order: Vec<(f64, usize)> = gallery
            .rows()
            .into_iter()
            .enumerate()
            .map(|(j, g)| (q.dot(&g) / (qn * gnorm[j]), j))
            .collect();
        order.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let relevant = gallery_labels.iter().filter(|&&l| l == lq).count();
        if relevant == 0 {
            continue;
        }
        let (mut hits, mut ap) = (0usize, 0.0);
        for (rank, &(_, j)) in order.iter().enumerate() {
            if gallery_labels[j] == lq {
                hits += 1;
                ap += hits as f64 / (rank + 1) as f64;
            }
        }
        total += ap / relevant as f64;
        counted += 1;
    }
    Ok(if counted == 0 {
        0.0
    } else {
        total / counted as f64
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn spec_example_both_directions() {
        let q = array![[1.0, 0.0], [0.9, 0.1], [0.0, 1.0], [0.1, 0.9]];
        let g = array![[1.0, 0.05], [0.2, 1.0], [0.8, 0.3], [0.0, 1.0]];
        let l = array![0, 0, 1, 1];
        let qg = mean_average_precision(q.view(), l.view(), g.view(), l.view()).unwrap();
        let gq = mean_average_precision(g.view(), l.view(), q.view(), l.view()).unwrap();
        assert!((qg - 0.770833).abs() < 1e-6, "{qg}");
        assert!((gq - 0.708333).abs() < 1e-6, "{gq}");
    }
}
