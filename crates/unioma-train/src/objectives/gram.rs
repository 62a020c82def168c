//! GRAM: contrastive loss on the volume of the parallelotope spanned by the anchor and the
//! other modalities, `vol = sqrt(|det G| + eps)` with `G` their Gram matrix.

use burn::tensor::Tensor;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{
    anchor_index, check_positive, check_smoothing, section, split_anchor, symmetric_cross_entropy,
    Objective, ObjectiveBatch, ObjectiveEntry, ObjectiveLoss, RunShape,
};
use crate::error::Result;

/// `[objective.gram]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GramConfig {
    /// Anchor modality (absent: the first of the run).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub anchor: Option<String>,
    /// Label smoothing of both cross-entropies.
    pub label_smoothing: f64,
    /// Epsilon inside the square root of the Gram determinant.
    pub eps: f64,
}

impl Default for GramConfig {
    fn default() -> Self {
        GramConfig {
            anchor: None,
            label_smoothing: 0.1,
            eps: 1e-6,
        }
    }
}

/// The GRAM objective (any M >= 2).
#[derive(Debug, Clone)]
pub struct Gram {
    config: GramConfig,
    anchor: usize,
}

impl Objective for Gram {
    fn bind(&mut self, run: &RunShape) -> Result<()> {
        self.anchor = anchor_index("gram", self.config.anchor.as_deref(), run)?;
        Ok(())
    }

    fn loss(&self, batch: &ObjectiveBatch<'_>, _rng: &mut ChaCha8Rng) -> ObjectiveLoss {
        let (anchor, others) = split_anchor(batch.joint(true), self.anchor);
        ObjectiveLoss::new(gram(
            &anchor,
            &others,
            batch.scale(),
            self.config.label_smoothing,
            self.config.eps,
        ))
    }
}

fn build(s: Option<&toml::Value>) -> Result<Box<dyn Objective>> {
    let config: GramConfig = section("gram", s)?;
    check_smoothing("gram", config.label_smoothing)?;
    check_positive("objective.gram.eps", config.eps)?;
    Ok(Box::new(Gram { config, anchor: 0 }))
}

/// Registry entry.
pub const ENTRY: ObjectiveEntry = ObjectiveEntry {
    name: "gram",
    aliases: &[],
    build,
};

/// Row-wise dot products `(1, N)` of two `(N, d)` matrices.
pub(crate) fn row_dots(a: &Tensor<2>, b: &Tensor<2>) -> Tensor<2> {
    (a.clone() * b.clone()).sum_dim(1).transpose()
}

/// `V_ij = sqrt(|det G_ij| + eps)`, `G_ij` the Gram matrix of `(anchor_i, z^b_j for b in
/// others)`; the non-anchor tuple at `j` stays intact. Pivots of the elimination are floored
/// at 1e-12 (a Gram matrix is positive semi-definite, so they are >= 0 in exact arithmetic).
pub fn volumes(anchor: &Tensor<2>, others: &[Tensor<2>], eps: f64) -> Tensor<2> {
    let k = others.len() + 1;
    // grid[r][c]: (N, N) for entries involving the anchor, (1, N) otherwise (broadcast).
    let mut grid: Vec<Vec<Tensor<2>>> = Vec::with_capacity(k);
    let anchor_norm = anchor.clone().square().sum_dim(1); // (N, 1)
    let mut row0 = vec![anchor_norm];
    for z in others {
        row0.push(anchor.clone().matmul(z.clone().transpose()));
    }
    grid.push(row0);
    for (r, zr) in others.iter().enumerate() {
        let mut row = vec![grid[0][r + 1].clone()];
        for zc in others {
            row.push(row_dots(zr, zc));
        }
        grid.push(row);
    }
    let mut det: Option<Tensor<2>> = None;
    for p in 0..k {
        let pivot = grid[p][p].clone().clamp_min(1e-12);
        let (upper, lower) = grid.split_at_mut(p + 1);
        let pivot_row = &upper[p];
        for row in lower.iter_mut() {
            let f = row[p].clone() / pivot.clone();
            for (c, entry) in row.iter_mut().enumerate().skip(p + 1) {
                *entry = entry.clone() - f.clone() * pivot_row[c].clone();
            }
        }
        det = Some(match det {
            None => pivot,
            Some(d) => d * pivot,
        });
    }
    (det.expect("k >= 1").abs() + eps).sqrt()
}

/// `[CE(-V s, smoothing) + CE(-Vᵀ s, smoothing)] / 2` with `s = 1 / tau` as `[1, 1]`.
pub fn gram(
    anchor: &Tensor<2>,
    others: &[Tensor<2>],
    scale: Tensor<2>,
    smoothing: f64,
    eps: f64,
) -> Tensor<1> {
    let v = volumes(anchor, others, eps);
    let logits = v.neg() * scale;
    symmetric_cross_entropy(logits, smoothing)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::host::constant;
    use crate::objectives::fixtures::{abc, close, scalar};

    #[test]
    fn reference_values() {
        let [a, b, c] = abc();
        let s = constant(vec![1.0 / 0.07], [1, 1], &a);
        let others = [b, c];
        // The reference values use the plain sqrt; eps = 1e-12 changes them below 1e-9.
        close(
            scalar(gram(&a, &others, s.clone(), 0.1, 1e-12)),
            0.698956,
            1e-5,
        );
        close(scalar(gram(&a, &others, s, 0.0, 1e-12)), 0.565930, 1e-5);
    }

    #[test]
    fn volume_of_orthonormal_and_parallel_vectors() {
        let e =
            crate::objectives::fixtures::mat([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        let v = volumes(&e, &[e.clone(), e.clone()], 0.0);
        let v = crate::host::values(v);
        // Diagonal: three copies of one vector span nothing; (0, 1): e0, e1, e1 likewise.
        assert!(v[0] < 1e-5 && v[1] < 1e-5);
        // Entry (0, 1) with different others: check on a 2-vector case.
        let v2 = volumes(&e, std::slice::from_ref(&e), 0.0);
        let v2 = crate::host::values(v2);
        close(v2[1], 1.0, 1e-9); // e0 ⟂ e1: unit square
    }
}
