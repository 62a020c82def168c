//! What a trainer measures without gradients: validation losses, embeddings of a split, and
//! the input and embedding kernels the evaluation's structure metrics compare.

use burn::module::Module;
use burn::tensor::Device;
use ndarray::Array2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use unioma_data::{ModalitySpec, Split};

use super::step::placed_stage1;
use super::{install, Trainer};
use crate::error::{Result, TrainError};
use crate::host::values;
use crate::loss::BatchLoss;
use crate::model::{InputScaler, Model};
use crate::objectives::l2_normalise;
use crate::structure::{detach_one, embedding_kernel, input_kernels, split_rows, InputFeatures};

/// Mean validation losses of one pass over a split.
#[derive(Debug, Clone, Default)]
pub struct SplitLosses {
    /// Mean contrastive loss.
    pub contrastive: f64,
    /// Mean `GW(C*, K_z^m)` per modality (computed whatever the objective).
    pub gw: Vec<f64>,
}

impl Trainer {
    /// Mean contrastive loss and `GW(C*, K_z^m)` over the batches of `split`, without
    /// gradients; `C*` uses the current lambda.
    pub fn split_losses(&self, split: &str) -> Result<SplitLosses> {
        let pool = self.pool.as_deref();
        let device = self.device.clone().inner();
        let model = self.model.valid();
        let batches = self.batches(split, 0)?;
        let lambda = model.lambda_values(self.cfg.objective.learn_lambda);
        let m = self.data.specs.len();
        let mut out = SplitLosses {
            contrastive: 0.0,
            gw: vec![0.0; m],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed ^ 0x5EED_0F0A_11DA_7A00);
        for batch in &batches {
            let bt = self.tensors(batch, &mut rng, &device);
            let loss_fn = BatchLoss {
                model: &model,
                objective: self.objective.as_ref(),
                specs: &self.data.specs,
                settings: &self.settings,
                pool,
            };
            // The GW term is measured whatever the objective.
            let s1 = || {
                let (features, specs) = (&self.features[split], &self.data.specs);
                placed_stage1(
                    pool,
                    features,
                    specs,
                    &self.settings.structure,
                    batch,
                    &lambda,
                )
            };
            let parts = loss_fn.forward(&bt, &mut rng, Some(s1))?.parts;
            out.contrastive += parts.contrastive;
            for (acc, g) in out.gw.iter_mut().zip(&parts.gw) {
                *acc += g;
            }
        }
        let b = batches.len().max(1) as f64;
        out.contrastive /= b;
        out.gw.iter_mut().for_each(|g| *g /= b);
        Ok(out)
    }

    /// Embeddings `(N, d)` of every modality over a split, in batches, without gradients.
    pub fn embed_split(&self, split: &str) -> Result<Vec<Array2<f64>>> {
        let data = self.data.splits.get(split).ok_or_else(|| {
            TrainError::invalid("split", format!("the dataset has no `{split}` split"))
        })?;
        embed_split(
            &self.model,
            &self.data.specs,
            &self.scalers,
            data,
            self.cfg.optim.batch_size,
            &self.device.clone().inner(),
        )
    }

    /// The input kernels `K_x^m` and the embedding kernels `K_z^m` of the frozen encoders on
    /// each batch of `split` (what the structure metrics of the evaluation compare).
    pub fn split_kernels(&self, split: &str) -> Result<Vec<BatchKernels>> {
        let device = self.device.clone().inner();
        let model = self.model.valid();
        let s = &self.settings.structure;
        let feats: Vec<&InputFeatures> = self.features[split].iter().collect();
        let mut out = Vec::new();
        for batch in &self.batches(split, 0)? {
            let rows = split_rows(&self.data.specs, batch);
            let input = install(self.pool.as_deref(), || input_kernels(&feats, &rows, true))?;
            let embedding = model
                .embed(&self.inputs(batch, &device), &self.data.specs)
                .into_iter()
                .map(|z| {
                    let zn = detach_one(&l2_normalise(z));
                    embedding_kernel(
                        zn.view(),
                        s.config.embedding_kernel,
                        s.config.embedding_gamma_max,
                    )
                })
                .collect();
            out.push(BatchKernels { input, embedding });
        }
        Ok(out)
    }
}

/// One batch's kernels per modality, in run order.
#[derive(Debug, Clone)]
pub struct BatchKernels {
    /// `K_x^m`.
    pub input: Vec<Array2<f64>>,
    /// `K_z^m` of the frozen encoders.
    pub embedding: Vec<Array2<f64>>,
}

/// Embeddings of every modality over `split` with a frozen model.
pub fn embed_split(
    model: &Model,
    specs: &[ModalitySpec],
    scalers: &[InputScaler],
    split: &Split,
    batch: usize,
    device: &Device,
) -> Result<Vec<Array2<f64>>> {
    let model = model.valid();
    let d = model.encoders.len();
    let mut out: Vec<Vec<f64>> = vec![Vec::new(); d];
    let mut width = vec![0usize; d];
    let mut start = 0;
    while start < split.n {
        let end = (start + batch).min(split.n);
        let idx: Vec<usize> = (start..end).collect();
        let x: Vec<_> = specs
            .iter()
            .zip(scalers)
            .map(|(s, sc)| {
                sc.tensor(
                    &split.modalities[&s.name].select(ndarray::Axis(0), &idx),
                    device,
                )
            })
            .collect();
        for (m, z) in model.embed(&x, specs).into_iter().enumerate() {
            width[m] = z.dims()[1];
            out[m].extend(values(z));
        }
        start = end;
    }
    Ok(out
        .into_iter()
        .zip(width)
        .map(|(v, w)| Array2::from_shape_vec((split.n, w), v).expect("rows of width w"))
        .collect())
}
