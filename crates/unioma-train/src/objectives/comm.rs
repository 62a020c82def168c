//! CoMM: a fusion transformer over modality tokens, run once per modality alone and once on
//! all of them, trained with NT-Xent between two augmented views.

use burn::tensor::Tensor;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{
    constant, cross_entropy, section, Objective, ObjectiveBatch, ObjectiveEntry, ObjectiveLoss,
    RunShape,
};
use crate::error::{Result, TrainError};

/// `[objective.comm]`: no options of its own yet (the temperature is `objective.temperature`,
/// the fusion width `model.comm_width`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommConfig {}

/// CoMM: NT-Xent between two augmented views through the fusion transformer.
#[derive(Debug, Clone, Copy)]
pub struct Comm;

impl Objective for Comm {
    fn bind(&mut self, run: &RunShape) -> Result<()> {
        if run.downsampled.is_some() {
            return Err(TrainError::invalid(
                "data.downsample",
                "CoMM fuses all modalities of a sample; it cannot take a downsampled modality",
            ));
        }
        Ok(())
    }

    fn fuses(&self) -> bool {
        true
    }

    fn loss(&self, batch: &ObjectiveBatch<'_>, _rng: &mut ChaCha8Rng) -> ObjectiveLoss {
        let fusion = batch
            .model
            .fusion
            .as_ref()
            .expect("a fusing objective's model has the fusion block");
        let [v1, v2] = batch
            .inputs
            .views
            .as_ref()
            .expect("a fusing objective's batches carry two views");
        let z1 = fusion.all_views(&batch.model.features(v1, batch.specs));
        let z2 = fusion.all_views(&batch.model.features(v2, batch.specs));
        ObjectiveLoss::new(comm_loss(&z1, &z2, batch.temperature))
    }
}

fn build(s: Option<&toml::Value>) -> Result<Box<dyn Objective>> {
    let _: CommConfig = section("comm", s)?;
    Ok(Box::new(Comm))
}

/// Registry entry.
pub const ENTRY: ObjectiveEntry = ObjectiveEntry {
    name: "comm",
    aliases: &[],
    build,
};

/// NT-Xent between the rows of `a` and `b` (positives `a_i`, `b_i`): the `2N x 2N` cosine
/// similarity over `tau` with self-similarities masked, so each row has `2N - 1` candidates.
pub fn nt_xent(a: Tensor<2>, b: Tensor<2>, tau: f64) -> Tensor<1> {
    let n = a.dims()[0];
    let x = super::l2_normalise(Tensor::cat(vec![a, b], 0));
    let sim = x.clone().matmul(x.transpose()) / tau;
    let mask = constant(super::symile::eye_values(2 * n), [2 * n, 2 * n], &sim);
    let sim = sim - mask * 1e9;
    let target: Vec<usize> = (0..2 * n).map(|i| (i + n) % (2 * n)).collect();
    cross_entropy(sim, &target, 0.0)
}

/// The CoMM loss `1/(M+1) sum_{i in 1..M, all} [NTXent(z'_i, z''_all) + NTXent(z''_i,
/// z'_all)] / 2`; the last entry of each view is `z_all`.
pub fn comm_loss(view1: &[Tensor<2>], view2: &[Tensor<2>], tau: f64) -> Tensor<1> {
    let k = view1.len();
    let (all1, all2) = (&view1[k - 1], &view2[k - 1]);
    let mut total: Option<Tensor<1>> = None;
    for i in 0..k {
        let l = (nt_xent(view1[i].clone(), all2.clone(), tau)
            + nt_xent(view2[i].clone(), all1.clone(), tau))
            / 2.0;
        total = Some(match total {
            None => l,
            Some(t) => t + l,
        });
    }
    total.expect("at least z_all") / k as f64
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;
    use crate::config::ModelConfig;
    use crate::host::values;
    use crate::model::{BatchTensors, Model};
    use crate::objectives::fixtures::{abc, close, device, scalar, vector};

    /// CoMM's NT-Xent uses the fixed temperature: its loss must not build the learned logit
    /// scale, whose nodes no backward pass would then consume (see `ObjectiveBatch::scale`).
    #[test]
    fn loss_leaves_the_logit_scale_unbuilt() {
        let device = device().autodiff();
        let specs = [vector("a", 4), vector("b", 3)];
        let model = Model::new(&specs, &ModelConfig::default(), 0.1, true, &device).unwrap();
        let x: Vec<Tensor<2>> = specs
            .iter()
            .map(|s| {
                Tensor::random(
                    [6, s.shape[0]],
                    burn::tensor::Distribution::Normal(0.0, 1.0),
                    &device,
                )
            })
            .collect();
        let inputs = BatchTensors {
            x: x.clone(),
            rows: vec![(0..6).collect(); 2],
            views: Some([x.clone(), x]),
        };
        let scale = (model.log_scale.val(), 100.0);
        let batch = ObjectiveBatch::new(&model, &inputs, &specs, scale, 0.1);
        let loss = Comm.loss(&batch, &mut ChaCha8Rng::seed_from_u64(0));
        assert!(scalar(loss.loss).is_finite());
        assert!(batch.scale.get().is_none());
        // Read on demand, in the graph: exp(min(ln 10, ln 100)).
        assert!(batch.scale().is_tracked());
        close(values(batch.scale())[0], 10.0, 1e-5);
    }

    #[test]
    fn reference_values() {
        let [a, b, c] = abc();
        close(scalar(nt_xent(a.clone(), b.clone(), 0.1)), 0.00913845, 1e-5);
        let cmc = (nt_xent(a.clone(), b.clone(), 0.1)
            + nt_xent(a.clone(), c.clone(), 0.1)
            + nt_xent(b.clone(), c.clone(), 0.1))
            / 3.0;
        close(scalar(cmc), 0.0622474, 1e-5);
        let v1 = [a.clone(), b.clone(), c.clone()];
        let v2 = [b, c, a];
        close(scalar(comm_loss(&v1, &v2, 0.1)), 0.0726524, 1e-5);
    }
}
