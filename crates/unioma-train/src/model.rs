//! The trained module: one encoder per modality, the logit scale, the modality weights
//! `w` (lambda = softmax(w)) and, for fusing objectives (CoMM), the fusion transformer; the
//! standardisation of inputs and the batch tensors the encoders read.

use burn::module::{Module, Param};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};
use unioma_data::ModalitySpec;

use crate::config::ModelConfig;
use crate::encoders::{EncoderSizes, ModalityEncoder};
use crate::error::Result;
use crate::fusion::Fusion;
use crate::host::values;

/// All learnable parameters of a run.
#[derive(Module, Debug)]
pub struct Model {
    /// One encoder per modality, in the run's modality order.
    pub encoders: Vec<ModalityEncoder>,
    /// `ln(1 / temperature)`.
    pub log_scale: Param<Tensor<1>>,
    /// `w`, with `lambda = softmax(w)`.
    pub lambda_logits: Param<Tensor<1>>,
    /// CoMM's fusion transformer (CoMM only).
    pub fusion: Option<Fusion>,
}

impl Model {
    /// A freshly initialised model (burn's initialisers draw from the device's seeded stream),
    /// with the fusion transformer when `fusion` is set; the logit scale starts at
    /// `1 / temperature`.
    pub fn new(
        specs: &[ModalitySpec],
        sizes: &ModelConfig,
        temperature: f64,
        fusion: bool,
        device: &Device,
    ) -> Result<Self> {
        let enc = EncoderSizes {
            width: sizes.width,
            head_hidden: sizes.head_hidden,
            embed_dim: sizes.embed_dim,
        };
        let encoders = specs
            .iter()
            .map(|s| ModalityEncoder::for_modality(s, enc, device))
            .collect::<Result<Vec<_>>>()?;
        let fusion = fusion.then(|| {
            let feats: Vec<usize> = encoders.iter().map(|e| e.feature_dim()).collect();
            Fusion::new(&feats, sizes.comm_width, sizes.embed_dim, device)
        });
        let m = specs.len();
        Ok(Model {
            encoders,
            log_scale: Param::from_tensor(Tensor::from_floats(
                [(1.0 / temperature).ln() as f32],
                device,
            )),
            lambda_logits: Param::from_tensor(Tensor::zeros([m], device)),
            fusion,
        })
    }

    /// `lambda = softmax(w)` (in the graph), or uniform weights when not learned.
    pub fn lambda(&self, learn: bool) -> Tensor<1> {
        self.weights(self.lambda_logits.val(), learn)
    }

    /// [`Model::lambda`] of an untracked copy of `w`, for reading its values.
    ///
    /// A softmax of the tracked parameter would register nodes in its autodiff graph that no
    /// backward pass consumes; burn's sweep after each backward pass walks all of them, so the
    /// step grew with every step taken (BENCHMARKS.md, "Training step"). `detach` would not do (it
    /// keeps a parameter's `require_grad`, so the softmax would still be recorded), nor the
    /// inner backend's tensor (its fused softmax rounds differently, and these values weigh
    /// the barycenter): the same autodiff ops on a tensor without a node.
    pub fn lambda_detached(&self, learn: bool) -> Tensor<1> {
        self.weights(Tensor::from_inner(self.lambda_logits.val().inner()), learn)
    }

    fn weights(&self, w: Tensor<1>, learn: bool) -> Tensor<1> {
        if learn {
            softmax(w, 0)
        } else {
            // Not tracked: `zeros_like` starts a new tensor.
            w.zeros_like() + 1.0 / self.encoders.len() as f64
        }
    }

    /// Current lambda as numbers, renormalised in f64 (f32 softmax sums are off by ~1e-7).
    pub fn lambda_values(&self, learn: bool) -> Vec<f64> {
        let v = values(self.lambda_detached(learn));
        let s: f64 = v.iter().sum();
        v.into_iter().map(|x| x / s).collect()
    }

    /// Whether every float parameter is finite (a step that overflowed the weights leaves NaN
    /// or inf in them, which a checkpoint must not keep).
    pub fn weights_finite(&self) -> bool {
        struct Finite(bool);
        impl burn::module::ModuleVisitor for Finite {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                if self.0 {
                    // The sum of magnitudes is NaN or inf exactly when some entry is (or
                    // when they are so large that f32 overflows: no usable weights either).
                    let s = param.val().abs().sum().into_scalar::<f32>();
                    self.0 = s.is_finite();
                }
            }
        }
        let mut v = Finite(true);
        self.visit(&mut v);
        v.0
    }

    /// Body features of each modality's rows.
    pub fn features(&self, inputs: &[Tensor<2>], specs: &[ModalitySpec]) -> Vec<Tensor<2>> {
        self.encoders
            .iter()
            .zip(inputs)
            .zip(specs)
            .map(|((e, x), s)| e.features(x.clone(), &s.shape))
            .collect()
    }

    /// [`Model::embed`], handing each modality's embeddings to `ready` as soon as they exist:
    /// without a fusion head right after that modality's encoder (so that work on them can start
    /// while the next encoder runs), with one after all of them.
    pub fn embed_each(
        &self,
        inputs: &[Tensor<2>],
        specs: &[ModalitySpec],
        mut ready: impl FnMut(usize, &Tensor<2>),
    ) -> Vec<Tensor<2>> {
        if self.fusion.is_some() {
            let z = self.embed(inputs, specs);
            z.iter().enumerate().for_each(|(m, z)| ready(m, z));
            return z;
        }
        self.encoders
            .iter()
            .zip(inputs)
            .zip(specs)
            .enumerate()
            .map(|(m, ((e, x), s))| {
                let z = e.project(e.features(x.clone(), &s.shape));
                ready(m, &z);
                z
            })
            .collect()
    }

    /// Embeddings of each modality's rows (CoMM: the fusion of that modality alone).
    pub fn embed(&self, inputs: &[Tensor<2>], specs: &[ModalitySpec]) -> Vec<Tensor<2>> {
        let feats = self.features(inputs, specs);
        match &self.fusion {
            Some(f) => (0..feats.len())
                .map(|m| fusion_single(f, &feats, m))
                .collect(),
            None => self
                .encoders
                .iter()
                .zip(feats)
                .map(|(e, f)| e.project(f))
                .collect(),
        }
    }
}

fn fusion_single(f: &Fusion, feats: &[Tensor<2>], m: usize) -> Tensor<2> {
    f.forward(feats, &[m])
}

/// One batch on the device: each modality's rows and their positions in the batch.
pub struct BatchTensors {
    /// `(N_m, prod(shape))` per modality.
    pub x: Vec<Tensor<2>>,
    /// Batch positions of each modality's rows.
    pub rows: Vec<Vec<usize>>,
    /// CoMM: two augmented views of the rows common to all modalities.
    pub views: Option<[Vec<Tensor<2>>; 2]>,
}

/// Standardisation of a modality's inputs with train statistics: per channel for images, per
/// variable for series, per feature for vectors (encoders train poorly on raw sensor scales).
#[derive(Debug, Clone, PartialEq)]
pub struct InputScaler {
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    /// Elements per sample sharing one statistic consecutively (H*W for images, 1 otherwise).
    block: usize,
}

impl InputScaler {
    /// Statistics of the train tensor `(N, shape...)` of a modality.
    pub fn fit(spec: &ModalitySpec, x: &ndarray::ArrayD<f32>) -> Self {
        let per = x.len() / x.shape()[0].max(1);
        let (groups, block) = match (spec.kind, spec.shape.as_slice()) {
            (unioma_data::ModalityKind::Image, [c, h, w]) => (*c, h * w),
            (unioma_data::ModalityKind::Image, _) => (1, per),
            (unioma_data::ModalityKind::Series, [_, v]) => (*v, 1),
            _ => (per, 1),
        };
        let mut sum = vec![0.0f64; groups];
        let mut sq = vec![0.0f64; groups];
        let mut count = vec![0usize; groups];
        for row in x.as_slice().expect("contiguous split").chunks(per) {
            for (k, v) in row.iter().enumerate() {
                let g = (k / block) % groups;
                sum[g] += *v as f64;
                sq[g] += (*v as f64) * (*v as f64);
                count[g] += 1;
            }
        }
        let mean: Vec<f64> = sum
            .iter()
            .zip(&count)
            .map(|(s, c)| s / (*c).max(1) as f64)
            .collect();
        let inv_std = sq
            .iter()
            .zip(&count)
            .zip(&mean)
            .map(|((q, c), m)| {
                let var = (q / (*c).max(1) as f64 - m * m).max(0.0);
                if var > 1e-12 {
                    (1.0 / var.sqrt()) as f32
                } else {
                    1.0
                }
            })
            .collect();
        InputScaler {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            inv_std,
            block,
        }
    }

    /// Flat `(n, f)` standardised tensor of a batch array.
    pub fn tensor(&self, x: &ndarray::ArrayD<f32>, device: &Device) -> Tensor<2> {
        let n = x.shape()[0];
        let f = x.len() / n.max(1);
        let groups = self.mean.len();
        let v: Vec<f32> = x
            .iter()
            .enumerate()
            .map(|(k, v)| {
                let g = ((k % f) / self.block) % groups;
                (v - self.mean[g]) * self.inv_std[g]
            })
            .collect();
        Tensor::from_data(TensorData::new(v, [n, f]), device)
    }
}

/// Positions (in each modality's own rows) of the batch positions shared by all `rows`.
pub fn common_rows(rows: &[&Vec<usize>]) -> Vec<Vec<usize>> {
    let mut common: Vec<usize> = rows[0].clone();
    for r in &rows[1..] {
        common.retain(|p| r.binary_search(p).is_ok());
    }
    rows.iter()
        .map(|r| {
            common
                .iter()
                .map(|p| r.binary_search(p).expect("common"))
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::test_device;
    use crate::objectives::fixtures::vector;

    /// The values the trainer reads every step (the log's lambda, stage 1's weights) come from
    /// an untracked copy of `w`: a tracked softmax there was never consumed by a backward
    /// pass, and burn's sweep of such nodes after each one made every step slower than the
    /// last (BENCHMARKS.md).
    #[test]
    fn lambda_values_are_read_off_the_graph() {
        let device = test_device().autodiff();
        let specs = [vector("a", 5), vector("b", 3), vector("c", 4)];
        let model = Model::new(&specs, &ModelConfig::default(), 0.07, false, &device).unwrap();
        for learn in [true, false] {
            assert!(!model.lambda_detached(learn).is_tracked());
            assert_eq!(
                values(model.lambda_detached(learn)),
                values(model.lambda(learn))
            );
        }
        // The loss's lambda stays in the graph.
        assert!(model.lambda(true).is_tracked());
        let v = model.lambda_values(true);
        assert!((v.iter().sum::<f64>() - 1.0).abs() < 1e-12 && v.len() == 3);
    }
}
