//! The loss of one batch (Algorithm 1, stage 2): the objective's contrastive loss and, for a
//! `+gw` method, `alpha * sum_m lambda_m * GW(C*, K_z^m)` with the couplings held fixed
//! (`docs/method.md`). The GW term wraps any [`Objective`]: it only reads the embeddings the
//! objective shares through [`ObjectiveBatch`].

use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::Tensor;
use ndarray::Array2;
use rand_chacha::ChaCha8Rng;
use unioma_data::ModalitySpec;

use crate::config::TrainConfig;
use crate::error::{Result, TrainError};
use crate::model::{BatchTensors, Model};
use crate::objectives::{clamped_scale, values, Objective, ObjectiveBatch, ObjectiveLoss};
use crate::structure::{gw_terms, StructureOptions};

/// The settings of the loss that are not the objective's own.
#[derive(Debug, Clone, Copy)]
pub struct LossSettings {
    /// Initial temperature (CoMM reads it as its fixed NT-Xent temperature).
    pub temperature: f64,
    /// Learn the logit scale (else it is detached).
    pub learn_temperature: bool,
    /// Largest logit scale.
    pub max_logit_scale: f64,
    /// lambda = softmax(w) learned (else uniform).
    pub learn_lambda: bool,
    /// Entropy weight on lambda in units of the GW distance (0: none).
    pub lambda_temperature: f64,
    /// Kernels and solver options of the GW term.
    pub structure: StructureOptions,
}

impl LossSettings {
    /// The settings of a config.
    pub fn of(cfg: &TrainConfig) -> Self {
        let o = &cfg.objective;
        LossSettings {
            temperature: o.temperature,
            learn_temperature: o.learn_temperature,
            max_logit_scale: o.max_logit_scale,
            learn_lambda: o.learn_lambda,
            lambda_temperature: o.lambda_temperature,
            structure: StructureOptions::of(&cfg.structure),
        }
    }
}

/// The loss of one batch and its parts; [`LossParts::total`] weighs them.
pub struct LossParts {
    /// The objective's loss (with its OT term), in the graph.
    pub objective: Tensor<1>,
    /// The GW term per unit alpha, `sum lambda_m d_m` (+ `tau sum lambda_m ln lambda_m`), in
    /// the graph; `None` without the GW term.
    pub structural: Option<Tensor<1>>,
    /// Contrastive part.
    pub contrastive: f64,
    /// Pairwise-OT term (0 unless pairwise-ot).
    pub ot: f64,
    /// `d_m` per modality (empty without the GW term).
    pub gw: Vec<f64>,
    /// lambda used.
    pub lambda: Vec<f64>,
    /// Seconds spent solving the couplings (without the transfers).
    pub coupling_seconds: f64,
    /// Seconds spent moving the `K_z^m` to the host and `Tᵀ C* T` back (after the device
    /// finished the encoders' work, which counts as forward time).
    pub transfer_seconds: f64,
}

impl LossParts {
    /// `L_c + alpha * structural`, in the graph.
    pub fn total(&self, alpha: f64) -> Tensor<1> {
        match &self.structural {
            Some(s) => self.objective.clone() + s.clone().mul_scalar(alpha),
            None => self.objective.clone(),
        }
    }

    /// `sum lambda_m d_m` from the values (what `alpha_scale = relative` compares with `L_c`).
    pub fn weighted_gw(&self) -> f64 {
        self.gw.iter().zip(&self.lambda).map(|(d, l)| d * l).sum()
    }
}

/// The objective's loss of a batch; returns the batch view (holding the embeddings, for the
/// GW term) with it.
pub fn contrastive<'a>(
    model: &'a Model,
    objective: &dyn Objective,
    inputs: &'a BatchTensors,
    specs: &'a [ModalitySpec],
    settings: &LossSettings,
    rng: &mut ChaCha8Rng,
) -> (ObjectiveBatch<'a>, ObjectiveLoss) {
    let log_scale = if settings.learn_temperature {
        model.log_scale.val()
    } else {
        model.log_scale.val().detach()
    };
    let scale = clamped_scale(log_scale, settings.max_logit_scale);
    let batch = ObjectiveBatch::new(model, inputs, specs, scale, settings.temperature);
    let loss = objective.loss(&batch, rng);
    (batch, loss)
}

/// The GW term `sum_m lambda_m d_m` against the consensus `cstar` (when given) beside the
/// objective's loss: the embedding kernels, couplings and the term's gradient computed on the
/// host from the detached embeddings ([`gw_terms`], on `pool`, else the caller's rayon pool).
pub fn add_gw_term(
    batch: &ObjectiveBatch<'_>,
    loss: ObjectiveLoss,
    cstar: Option<&Array2<f64>>,
    settings: &LossSettings,
    pool: Option<&rayon::ThreadPool>,
) -> Result<LossParts> {
    let ObjectiveLoss { loss, ot } = loss;
    let contrastive_value = values(loss.clone().detach())[0];
    let lambda_t = batch.model.lambda(settings.learn_lambda);
    let lambda = values(lambda_t.clone().detach());
    let mut gw = Vec::new();
    let (mut coupling_seconds, mut transfer_seconds) = (0.0, 0.0);
    let structural = match cstar {
        Some(cstar) => {
            let zn = batch.normalised();
            // Wait for the device here, so that the transfer time below is only the copies
            // (a CPU backend has nothing queued).
            if let Some(z) = zn.first() {
                z.device().sync().map_err(|e| TrainError::Device {
                    device: format!("{:?}", z.device()),
                    reason: format!("the encoders' work failed: {e:?}"),
                })?;
            }
            let t0 = std::time::Instant::now();
            let solved = gw_terms(cstar, zn, &batch.inputs.rows, &settings.structure, pool)?;
            transfer_seconds = solved.transfer_seconds;
            coupling_seconds = t0.elapsed().as_secs_f64() - transfer_seconds;
            gw = solved.values;
            let terms = solved.terms;
            let d = Tensor::cat(terms, 0);
            let term = (lambda_t * d).sum();
            Some(
                if settings.learn_lambda && settings.lambda_temperature > 0.0 {
                    let w = batch.model.lambda_logits.val();
                    let neg_entropy = (softmax(w.clone(), 0) * log_softmax(w, 0)).sum();
                    term + neg_entropy.mul_scalar(settings.lambda_temperature)
                } else {
                    term
                },
            )
        }
        None => None,
    };
    Ok(LossParts {
        objective: loss,
        structural,
        contrastive: contrastive_value,
        ot,
        gw,
        lambda,
        coupling_seconds,
        transfer_seconds,
    })
}
