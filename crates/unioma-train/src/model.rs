//! The trained module: one encoder per modality, the logit scale, the modality weights
//! `w` (lambda = softmax(w)) and, for CoMM, the fusion transformer; and the loss of one batch.

use burn::module::{Module, Param};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};
use ndarray::Array2;
use unioma_data::ModalitySpec;

use crate::config::{ObjectiveKind, TrainConfig};
use crate::encoders::{EncoderSizes, ModalityEncoder};
use crate::error::Result;
use crate::objectives::comm::{comm_loss, Fusion};
use crate::objectives::gram::gram;
use crate::objectives::pairwise::{pairwise, Reduction};
use crate::objectives::pairwise_ot::pairwise_ot;
use crate::objectives::symile::{symile_n, symile_n_squared};
use crate::objectives::triangle::triangle;
use crate::objectives::{clamped_scale, l2_normalise, values};
use crate::structure::{embedding_kernel, gw_terms, StructureOptions};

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
    /// A freshly initialised model (burn's initialisers draw from the device's seeded stream).
    pub fn new(
        specs: &[ModalitySpec],
        cfg: &TrainConfig,
        kind: ObjectiveKind,
        device: &Device,
    ) -> Result<Self> {
        let sizes = EncoderSizes {
            width: cfg.model.width,
            head_hidden: cfg.model.head_hidden,
            embed_dim: cfg.model.embed_dim,
        };
        let encoders = specs
            .iter()
            .map(|s| ModalityEncoder::for_modality(s, sizes, device))
            .collect::<Result<Vec<_>>>()?;
        let fusion = (kind == ObjectiveKind::Comm).then(|| {
            let feats: Vec<usize> = encoders.iter().map(|e| e.feature_dim()).collect();
            Fusion::new(&feats, cfg.model.comm_width, cfg.model.embed_dim, device)
        });
        let m = specs.len();
        Ok(Model {
            encoders,
            log_scale: Param::from_tensor(Tensor::from_floats(
                [(1.0 / cfg.objective.temperature).ln() as f32],
                device,
            )),
            lambda_logits: Param::from_tensor(Tensor::zeros([m], device)),
            fusion,
        })
    }

    /// `lambda = softmax(w)` (in the graph), or uniform weights when not learned.
    pub fn lambda(&self, learn: bool) -> Tensor<1> {
        let w = self.lambda_logits.val();
        if learn {
            softmax(w, 0)
        } else {
            w.zeros_like() + 1.0 / self.encoders.len() as f64
        }
    }

    /// Current lambda as numbers, renormalised in f64 (f32 softmax sums are off by ~1e-7).
    pub fn lambda_values(&self, learn: bool) -> Vec<f64> {
        let v = values(self.lambda(learn).detach());
        let s: f64 = v.iter().sum();
        v.into_iter().map(|x| x / s).collect()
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

fn select_rows(z: &Tensor<2>, idx: &[usize], full: usize) -> Tensor<2> {
    if idx.len() == full && idx.iter().enumerate().all(|(i, &j)| i == j) {
        return z.clone();
    }
    let v: Vec<i64> = idx.iter().map(|&i| i as i64).collect();
    let t = Tensor::<1, Int>::from_data(TensorData::new(v, [idx.len()]), &z.device());
    z.clone().select(0, t)
}

/// The loss of one batch and its parts.
pub struct LossParts {
    /// `L_c + alpha sum lambda_m d_m` (+ OT term), in the graph.
    pub total: Tensor<1>,
    /// Contrastive part.
    pub contrastive: f64,
    /// Pairwise-OT term (0 unless pairwise-ot).
    pub ot: f64,
    /// `d_m` per modality (empty without the GW term).
    pub gw: Vec<f64>,
    /// lambda used.
    pub lambda: Vec<f64>,
    /// Seconds spent solving the couplings.
    pub coupling_seconds: f64,
}

/// Everything the loss needs besides the model and the batch.
pub struct LossContext<'a> {
    /// Config.
    pub cfg: &'a TrainConfig,
    /// Objective.
    pub kind: ObjectiveKind,
    /// GW term on.
    pub gw: bool,
    /// Anchor modality index (GRAM, TRIANGLE).
    pub anchor: usize,
    /// Modality specs in run order.
    pub specs: &'a [ModalitySpec],
    /// Structure solver options.
    pub structure: StructureOptions,
    /// Symile permutations per anchor and other modality (over the common rows).
    pub perms: Vec<Vec<Vec<usize>>>,
}

/// The forward pass of a batch: the contrastive loss in the graph and the embeddings the GW
/// term needs.
pub struct Forward {
    /// Contrastive loss (plus the pairwise-OT term).
    pub contrastive: Tensor<1>,
    /// Value of the pairwise-OT term.
    pub ot: f64,
    /// Embeddings of each modality's rows (empty when the GW term is off and CoMM runs).
    pub embeddings: Vec<Tensor<2>>,
}

/// Encoders and the contrastive objective of `batch`.
pub fn forward(model: &Model, batch: &BatchTensors, ctx: &LossContext<'_>) -> Forward {
    let cfg = ctx.cfg;
    let m = batch.x.len();
    let scale_param = if cfg.objective.learn_temperature {
        model.log_scale.val()
    } else {
        model.log_scale.val().detach()
    };
    let scale = clamped_scale(scale_param, cfg.objective.max_logit_scale);
    let embeddings: Vec<Tensor<2>>;
    let mut ot_value = 0.0;
    let contrastive = match ctx.kind {
        ObjectiveKind::Comm => {
            let fusion = model
                .fusion
                .as_ref()
                .expect("CoMM model has a fusion block");
            let [v1, v2] = batch.views.as_ref().expect("CoMM batches carry two views");
            let f1 = model.features(v1, ctx.specs);
            let f2 = model.features(v2, ctx.specs);
            let z1 = fusion.all_views(&f1);
            let z2 = fusion.all_views(&f2);
            embeddings = if ctx.gw {
                model.embed(&batch.x, ctx.specs)
            } else {
                Vec::new()
            };
            comm_loss(&z1, &z2, cfg.objective.temperature)
        }
        _ => {
            embeddings = model.embed(&batch.x, ctx.specs);
            let normed: Vec<Tensor<2>> = embeddings.iter().cloned().map(l2_normalise).collect();
            let pairs = || {
                let mut out = Vec::new();
                for a in 0..m {
                    for b in a + 1..m {
                        let idx = common_rows(&[&batch.rows[a], &batch.rows[b]]);
                        out.push((
                            select_rows(&normed[a], &idx[0], batch.rows[a].len()),
                            select_rows(&normed[b], &idx[1], batch.rows[b].len()),
                        ));
                    }
                }
                out
            };
            let joint = || {
                let refs: Vec<&Vec<usize>> = batch.rows.iter().collect();
                let idx = common_rows(&refs);
                (0..m)
                    .map(|k| select_rows(&normed[k], &idx[k], batch.rows[k].len()))
                    .collect::<Vec<_>>()
            };
            match ctx.kind {
                ObjectiveKind::Pairwise | ObjectiveKind::PairwiseOt => {
                    let red = if cfg.objective.reduction == "mean" {
                        Reduction::Mean
                    } else {
                        Reduction::Sum
                    };
                    let l = pairwise(pairs(), scale, red);
                    if ctx.kind == ObjectiveKind::PairwiseOt {
                        let ot = pairwise_ot(pairs(), cfg.objective.ot_epsilon);
                        ot_value = values(ot.clone().detach())[0];
                        l + ot.mul_scalar(cfg.objective.ot_weight)
                    } else {
                        l
                    }
                }
                ObjectiveKind::Symile => {
                    let zs: Vec<Tensor<2>> = if cfg.objective.normalise {
                        joint()
                    } else {
                        let refs: Vec<&Vec<usize>> = batch.rows.iter().collect();
                        let idx = common_rows(&refs);
                        (0..m)
                            .map(|k| select_rows(&embeddings[k], &idx[k], batch.rows[k].len()))
                            .collect()
                    };
                    if cfg.objective.symile_negatives == "n_squared" {
                        symile_n_squared(&zs, scale).expect("size checked before training")
                    } else {
                        symile_n(&zs, scale, &ctx.perms)
                    }
                }
                ObjectiveKind::Gram | ObjectiveKind::Triangle => {
                    let zs = joint();
                    let anchor = zs[ctx.anchor].clone();
                    let others: Vec<Tensor<2>> = zs
                        .iter()
                        .enumerate()
                        .filter(|(k, _)| *k != ctx.anchor)
                        .map(|(_, z)| z.clone())
                        .collect();
                    if ctx.kind == ObjectiveKind::Gram {
                        gram(
                            &anchor,
                            &others,
                            scale,
                            cfg.objective.label_smoothing,
                            cfg.objective.gram_eps,
                        )
                    } else {
                        triangle(
                            &anchor,
                            &others[0],
                            &others[1],
                            scale,
                            cfg.objective.label_smoothing,
                        )
                    }
                }
                ObjectiveKind::Comm => unreachable!("handled above"),
            }
        }
    };
    Forward {
        contrastive,
        ot: ot_value,
        embeddings,
    }
}

/// Adds `alpha sum_m lambda_m d_m` (when the GW term is on) to a forward pass.
pub fn finish_loss(
    model: &Model,
    fwd: Forward,
    batch_rows: &[Vec<usize>],
    cstar: Option<&Array2<f64>>,
    ctx: &LossContext<'_>,
) -> Result<LossParts> {
    let cfg = ctx.cfg;
    let Forward {
        contrastive,
        ot: ot_value,
        embeddings,
    } = fwd;
    let contrastive_value = values(contrastive.clone().detach())[0];
    let lambda_t = model.lambda(cfg.objective.learn_lambda);
    let lambda = values(lambda_t.clone().detach());
    let mut gw = Vec::new();
    let mut coupling_seconds = 0.0;
    let total = match (ctx.gw, cstar) {
        (true, Some(cstar)) => {
            let kz: Vec<Tensor<2>> = embeddings
                .iter()
                .map(|z| {
                    embedding_kernel(
                        z.clone(),
                        ctx.structure.embedding_rbf,
                        ctx.structure.embedding_gamma_max,
                    )
                })
                .collect();
            let t0 = std::time::Instant::now();
            let (terms, _) = gw_terms(cstar, &kz, batch_rows, &ctx.structure)?;
            coupling_seconds = t0.elapsed().as_secs_f64();
            gw = terms
                .iter()
                .map(|t| values(t.clone().detach())[0])
                .collect();
            let d = Tensor::cat(terms, 0);
            contrastive + (lambda_t * d).sum().mul_scalar(cfg.objective.alpha)
        }
        _ => contrastive,
    };
    Ok(LossParts {
        total,
        contrastive: contrastive_value,
        ot: ot_value,
        gw,
        lambda,
        coupling_seconds,
    })
}
