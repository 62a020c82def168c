//! Pairwise (CMC, full graph): `sum over a < b of [CE(s z^a z^bᵀ) + CE(s z^b z^aᵀ)] / 2`.

use burn::tensor::Tensor;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{
    section, symmetric_cross_entropy, Objective, ObjectiveBatch, ObjectiveEntry, ObjectiveLoss,
};
use crate::error::Result;

/// How the pair losses are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reduction {
    /// Sum over pairs (the seed paper's "Pairwise", Symile's CLIP baseline).
    #[default]
    Sum,
    /// Mean over pairs (CoMM's CMC).
    Mean,
}

/// `[objective.pairwise]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PairwiseConfig {
    /// Sum or mean over the M(M-1)/2 pairs.
    pub reduction: Reduction,
}

/// The full-graph pairwise objective.
#[derive(Debug, Clone, Copy)]
pub struct Pairwise(pub PairwiseConfig);

impl Objective for Pairwise {
    fn loss(&self, batch: &ObjectiveBatch<'_>, _rng: &mut ChaCha8Rng) -> ObjectiveLoss {
        ObjectiveLoss::new(pairwise(batch.pairs(), batch.scale(), self.0.reduction))
    }
}

fn build(s: Option<&toml::Value>) -> Result<Box<dyn Objective>> {
    Ok(Box::new(Pairwise(section("pairwise", s)?)))
}

/// Registry entry (`cmc` is an alias).
pub const ENTRY: ObjectiveEntry = ObjectiveEntry {
    name: "pairwise",
    aliases: &["cmc"],
    build,
};

/// Symmetric CLIP loss of one pair: `[CE(s a bᵀ) + CE(s b aᵀ)] / 2`, `scale` as `[1, 1]`.
pub fn clip(a: Tensor<2>, b: Tensor<2>, scale: Tensor<2>) -> Tensor<1> {
    let logits = a.matmul(b.transpose()) * scale;
    symmetric_cross_entropy(logits, 0.0)
}

/// The full-graph loss over the pairs `pairs` of modality indices, each pair given as the
/// embeddings of its common rows.
pub fn pairwise(
    pairs: Vec<(Tensor<2>, Tensor<2>)>,
    scale: Tensor<2>,
    reduction: Reduction,
) -> Tensor<1> {
    let count = pairs.len().max(1) as f64;
    let total = pairs
        .into_iter()
        .map(|(a, b)| clip(a, b, scale.clone()))
        .reduce(|x, y| x + y)
        .expect("at least one pair");
    match reduction {
        Reduction::Sum => total,
        Reduction::Mean => total / count,
    }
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
        close(
            scalar(clip(a.clone(), b.clone(), s.clone())),
            2.51151e-4,
            1e-5,
        );
        close(
            scalar(clip(b.clone(), c.clone(), s.clone())),
            2.60774e-3,
            1e-5,
        );
        close(
            scalar(clip(a.clone(), c.clone(), s.clone())),
            9.56142e-3,
            1e-5,
        );
        let pairs = || {
            vec![
                (a.clone(), b.clone()),
                (a.clone(), c.clone()),
                (b.clone(), c.clone()),
            ]
        };
        close(
            scalar(pairwise(pairs(), s.clone(), Reduction::Sum)),
            0.0124203,
            1e-5,
        );
        close(
            scalar(pairwise(pairs(), s, Reduction::Mean)),
            0.00414010,
            1e-5,
        );
    }
}
