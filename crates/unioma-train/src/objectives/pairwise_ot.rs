//! The pairwise-OT baseline: OTLC's pairwise reading (the paper, PRCV 2024, has no public code;
//! this is our reading, not the authors' code). For every modality pair an entropic OT plan
//! (log-domain Sinkhorn, cost `1 - cos(z^a_i, z^b_j)`, epsilon 0.05 by default) is solved on
//! detached embeddings and `R = sum over pairs of <T, C>` enters the loss with `T` held fixed.
//! Cost O(M²) plans per batch.

use burn::tensor::Tensor;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use unioma_ot::LogSinkhorn;

use super::pairwise::{pairwise, Reduction};
use super::{
    check_positive, constant, l2_normalise, section, values, Objective, ObjectiveBatch,
    ObjectiveEntry, ObjectiveLoss,
};
use crate::error::{Result, TrainError};

/// `[objective.pairwise-ot]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PairwiseOtConfig {
    /// Sum or mean of the pairwise contrastive part.
    pub reduction: Reduction,
    /// Entropic epsilon of each pair's plan.
    pub epsilon: f64,
    /// Weight of `sum <T, C>`.
    pub weight: f64,
}

impl Default for PairwiseOtConfig {
    fn default() -> Self {
        PairwiseOtConfig {
            reduction: Reduction::Sum,
            epsilon: 0.05,
            weight: 1.0,
        }
    }
}

/// Pairwise contrastive loss plus one entropic OT plan per pair.
#[derive(Debug, Clone, Copy)]
pub struct PairwiseOt(pub PairwiseOtConfig);

impl Objective for PairwiseOt {
    fn loss(&self, batch: &ObjectiveBatch<'_>, _rng: &mut ChaCha8Rng) -> ObjectiveLoss {
        let c = self.0;
        let l = pairwise(batch.pairs(), batch.scale(), c.reduction);
        let ot = pairwise_ot(batch.pairs(), c.epsilon);
        let ot_value = values(ot.clone().detach())[0];
        ObjectiveLoss {
            loss: l + ot.mul_scalar(c.weight),
            ot: ot_value,
        }
    }
}

fn build(s: Option<&toml::Value>) -> Result<Box<dyn Objective>> {
    let c: PairwiseOtConfig = section("pairwise-ot", s)?;
    check_positive("objective.pairwise-ot.epsilon", c.epsilon)?;
    if !(c.weight.is_finite() && c.weight >= 0.0) {
        return Err(TrainError::invalid(
            "objective.pairwise-ot.weight",
            format!("must be finite and >= 0, got {}", c.weight),
        ));
    }
    Ok(Box::new(PairwiseOt(c)))
}

/// Registry entry (`otlc` is an alias).
pub const ENTRY: ObjectiveEntry = ObjectiveEntry {
    name: "pairwise-ot",
    aliases: &["otlc"],
    build,
};

/// `1 - cos` between the rows of `a` and `b`, in the graph.
pub fn cosine_cost(a: &Tensor<2>, b: &Tensor<2>) -> Tensor<2> {
    l2_normalise(a.clone())
        .matmul(l2_normalise(b.clone()).transpose())
        .neg()
        + 1.0
}

/// The entropic plan of a detached cost matrix `(n1, n2)` with uniform marginals.
pub fn entropic_plan(cost: &[f64], n1: usize, n2: usize, eps: f64) -> Vec<f64> {
    let a = vec![1.0 / n1 as f64; n1];
    let b = vec![1.0 / n2 as f64; n2];
    let mut log_plan = vec![0.0; n1 * n2];
    // At eps = 0.05 on a [0, 2] cost Sinkhorn contracts slowly; 1000 sweeps leave the
    // columns within ~1e-5 of their marginal (rows are exact), plenty for a regulariser.
    LogSinkhorn::new().solve(&a, &b, cost, eps, 1000, 1e-9, &mut log_plan);
    log_plan.iter().map(|l| l.exp()).collect()
}

/// `sum over pairs of <T_ab, C_ab>` with the plans held fixed.
pub fn pairwise_ot(pairs: Vec<(Tensor<2>, Tensor<2>)>, eps: f64) -> Tensor<1> {
    let mut total: Option<Tensor<1>> = None;
    for (a, b) in pairs {
        let cost = cosine_cost(&a, &b);
        let [n1, n2] = cost.dims();
        let values = values(cost.clone().detach());
        let plan = constant(entropic_plan(&values, n1, n2, eps), [n1, n2], &cost);
        let r = (plan * cost).sum();
        total = Some(match total {
            None => r,
            Some(t) => t + r,
        });
    }
    total.expect("at least one pair")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objectives::fixtures::{abc, scalar};

    #[test]
    fn plan_is_feasible_and_prefers_matching_rows() {
        let [a, b, _] = abc();
        let cost = crate::host::values(cosine_cost(&a, &b));
        let t = entropic_plan(&cost, 3, 3, 0.05);
        for i in 0..3 {
            let row: f64 = (0..3).map(|j| t[i * 3 + j]).sum();
            let col: f64 = (0..3).map(|j| t[j * 3 + i]).sum();
            assert!(
                (row - 1.0 / 3.0).abs() < 1e-8 && (col - 1.0 / 3.0).abs() < 1e-4,
                "{row} {col}"
            );
            assert!(t[i * 3 + i] > 0.3, "paired rows carry the mass: {t:?}");
        }
        // The regulariser is the plan-weighted cost: small for aligned pairs.
        let r = scalar(pairwise_ot(vec![(a.clone(), b)], 0.05));
        assert!(r > 0.0 && r < 0.05, "{r}");
        assert!(scalar(pairwise_ot(vec![(a.clone(), a)], 0.05)) < 1e-3);
    }
}
