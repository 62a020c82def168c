//! The GW term's weights: alpha (absolute, or fixed relative to the contrastive loss on the
//! first step) and the modality weights lambda = softmax(w), stepped apart from AdamW.

use burn::optim::GradientsParams;
use burn::tensor::Tensor;

use super::Trainer;
use crate::config::{AlphaScale, LambdaOptimizer};
use crate::error::{Result, TrainError};
use crate::loss::LossParts;

impl Trainer {
    /// With `lambda_optimizer = sgd`, takes w's gradient out of `grads` so that AdamW leaves
    /// w alone ([`Trainer::step_lambda`] steps it).
    pub(super) fn take_lambda_gradient(
        &self,
        grads: &mut GradientsParams,
        alpha: f64,
    ) -> Option<Tensor<1>> {
        let o = &self.cfg.objective;
        (o.lambda_optimizer == LambdaOptimizer::Sgd && alpha > 0.0)
            .then(|| grads.remove::<1>(self.model.lambda_logits.id))
            .flatten()
    }

    /// A plain gradient step on w (Algorithm 1), per unit alpha: lambda moves at the same
    /// speed whatever alpha is.
    pub(super) fn step_lambda(&mut self, grad: Option<Tensor<1>>, alpha: f64) {
        let Some(g) = grad else { return };
        let id = self.model.lambda_logits.id;
        let lr = self.cfg.objective.lambda_lr / alpha;
        let w = self.model.lambda_logits.val().inner() - g.mul_scalar(lr);
        self.model.lambda_logits =
            burn::module::Param::initialized(id, Tensor::from_inner(w).require_grad());
    }

    /// The alpha of this step: the configured one, or (`relative`) the one fixed on the first
    /// step so that the GW term was `alpha` times the contrastive loss there.
    pub(super) fn alpha_for(&mut self, parts: &LossParts) -> Result<f64> {
        let o = &self.cfg.objective;
        if !self.gw || o.alpha_scale == AlphaScale::Absolute {
            return Ok(o.alpha);
        }
        if let Some(a) = self.state.alpha {
            return Ok(a);
        }
        let g = parts.weighted_gw();
        if !(g.is_finite() && g > 0.0 && parts.contrastive.is_finite()) {
            return Err(TrainError::invalid(
                "objective.alpha_scale",
                format!(
                    "`relative` needs a positive GW term on the first step to scale by, got {g} (contrastive {})",
                    parts.contrastive
                ),
            ));
        }
        let a = o.alpha * parts.contrastive / g;
        self.state.alpha = Some(a);
        Ok(a)
    }

    /// The alpha the GW term is weighed with (before the first `relative` step: the
    /// configured value).
    pub fn alpha(&self) -> f64 {
        self.state.alpha.unwrap_or(self.cfg.objective.alpha)
    }
}
