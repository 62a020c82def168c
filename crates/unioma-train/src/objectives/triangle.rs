//! TRIANGLE (three modalities): contrastive loss on the area of the triangle of the anchor and
//! the two other embeddings, without the square root (as the reference training code).

use burn::tensor::Tensor;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::gram::row_dots;
use super::{
    anchor_index, check_smoothing, section, split_anchor, symmetric_cross_entropy, Objective,
    ObjectiveBatch, ObjectiveEntry, ObjectiveLoss, RunShape,
};
use crate::error::{Result, TrainError};

/// `[objective.triangle]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TriangleConfig {
    /// Anchor modality (absent: the first of the run).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub anchor: Option<String>,
    /// Label smoothing of both cross-entropies.
    pub label_smoothing: f64,
}

impl Default for TriangleConfig {
    fn default() -> Self {
        TriangleConfig {
            anchor: None,
            label_smoothing: 0.1,
        }
    }
}

/// The TRIANGLE objective (exactly three modalities).
#[derive(Debug, Clone)]
pub struct Triangle {
    config: TriangleConfig,
    anchor: usize,
}

impl Objective for Triangle {
    fn bind(&mut self, run: &RunShape) -> Result<()> {
        let m = run.modalities.len();
        if m != 3 {
            return Err(TrainError::invalid(
                "objective.name",
                format!(
                    "TRIANGLE takes exactly 3 modalities, this run has {m} ({}); set data.modalities to three of them or choose gram (any M)",
                    run.modalities.join(", ")
                ),
            ));
        }
        self.anchor = anchor_index("triangle", self.config.anchor.as_deref(), run)?;
        Ok(())
    }

    fn loss(&self, batch: &ObjectiveBatch<'_>, _rng: &mut ChaCha8Rng) -> ObjectiveLoss {
        let (anchor, others) = split_anchor(batch.joint(true), self.anchor);
        ObjectiveLoss::new(triangle(
            &anchor,
            &others[0],
            &others[1],
            batch.scale(),
            self.config.label_smoothing,
        ))
    }
}

fn build(s: Option<&toml::Value>) -> Result<Box<dyn Objective>> {
    let config: TriangleConfig = section("triangle", s)?;
    check_smoothing("triangle", config.label_smoothing)?;
    Ok(Box::new(Triangle { config, anchor: 0 }))
}

/// Registry entry.
pub const ENTRY: ObjectiveEntry = ObjectiveEntry {
    name: "triangle",
    aliases: &[],
    build,
};

/// `area_ij = (|u|² |w|² - (u·w)²) / 2` with `u = t_i - v_j`, `w = t_i - a_j`, for unit rows,
/// in the O(N² d) form.
pub fn areas(t: &Tensor<2>, v: &Tensor<2>, a: &Tensor<2>) -> Tensor<2> {
    let tv = t.clone().matmul(v.clone().transpose());
    let ta = t.clone().matmul(a.clone().transpose());
    let va = row_dots(v, a);
    let uu = tv.clone().mul_scalar(-2.0) + 2.0;
    let ww = ta.clone().mul_scalar(-2.0) + 2.0;
    let uw = (tv + ta).neg() + va + 1.0;
    (uu * ww - uw.square()) / 2.0
}

/// `[CE(-area s, smoothing) + CE(-areaᵀ s, smoothing)] / 2`, `s = 1 / tau` as `[1, 1]`.
pub fn triangle(
    t: &Tensor<2>,
    v: &Tensor<2>,
    a: &Tensor<2>,
    scale: Tensor<2>,
    smoothing: f64,
) -> Tensor<1> {
    let logits = areas(t, v, a).neg() * scale;
    symmetric_cross_entropy(logits, smoothing)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::host::constant;
    use crate::objectives::fixtures::{abc, close, scalar};

    #[test]
    fn reference_value() {
        let [a, b, c] = abc();
        let s = constant(vec![1.0 / 0.07], [1, 1], &a);
        close(scalar(triangle(&a, &b, &c, s, 0.1)), 0.674751, 1e-5);
    }
}
