//! Evaluation of one run with frozen encoders (the protocol: `docs/evaluation.md`).

use std::collections::BTreeMap;
use std::path::Path;

use ndarray::{Array2, Ix2};
use serde::{Deserialize, Serialize};
use unioma_data::{TargetData, TargetKind};
use unioma_eval::logistic::{balanced_pairs, logistic_probe, pair_features};
use unioma_eval::probe::{concat, ridge_probe};
use unioma_eval::retrieval::mean_average_precision;
use unioma_train::trainer::Trainer;

use crate::{ExperimentError, Result};

/// Structure of one modality's embeddings against its inputs, averaged over a split's batches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StructureMetrics {
    /// Modality.
    pub modality: String,
    /// Exact square-loss `GW(K_x, K_z)`.
    pub gw: f64,
    /// Linear CKA of `K_x` and `K_z`.
    pub cka: f64,
    /// Shared fraction of the 10 nearest neighbours.
    pub knn_overlap: f64,
}

/// Per modality, the mean over the split's batches of `GW(K_x, K_z)`, CKA and the 10-NN
/// overlap between the input kernel and the embedding kernel of the frozen encoders.
pub fn structure_metrics(t: &Trainer, split: &str) -> Result<Vec<StructureMetrics>> {
    let batches = t.split_kernels(split)?;
    let mut acc = vec![[0.0f64; 3]; t.data.specs.len()];
    for b in &batches {
        for (k, (kx, kz)) in b.input.iter().zip(&b.embedding).enumerate() {
            let n = kz.nrows();
            acc[k][0] += unioma_kernels::gw_structure(kx.view(), kz.view())?;
            acc[k][1] += unioma_kernels::cka(kx.view(), kz.view())?;
            acc[k][2] += unioma_kernels::knn_overlap(
                kx.view(),
                kz.view(),
                unioma_kernels::metrics::DEFAULT_KNN.min(n - 1),
            )?;
        }
    }
    let b = batches.len().max(1) as f64;
    Ok(t.data
        .specs
        .iter()
        .zip(acc)
        .map(|(s, a)| StructureMetrics {
            modality: s.name.clone(),
            gw: a[0] / b,
            cka: a[1] / b,
            knn_overlap: a[2] / b,
        })
        .collect())
}

/// Pairs drawn per split for trajectory-pair discrimination.
pub const PAIRS: usize = 2000;

/// Scores of one regression target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegressionScore {
    /// Test MSE, targets standardised with train statistics.
    pub mse: f64,
    /// Penalty chosen on validation.
    pub penalty: f64,
}

/// Retrieval in one direction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RetrievalScore {
    /// Query modality.
    pub from: String,
    /// Gallery modality.
    pub to: String,
    /// Mean average precision, relevance = same group.
    pub map: f64,
}

/// Everything measured on a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Run folder.
    pub run: String,
    /// Method (objective name).
    pub method: String,
    /// Seed.
    pub seed: u64,
    /// Modalities in run order.
    pub modalities: Vec<String>,
    /// Split scored.
    pub split: String,
    /// Ridge probe per regression target.
    pub regression: BTreeMap<String, RegressionScore>,
    /// Logistic probe top-1 accuracy (%) per class target.
    pub classification: BTreeMap<String, f64>,
    /// Pair discrimination accuracy (%) per group target.
    pub pair_discrimination: BTreeMap<String, f64>,
    /// Retrieval mAP per direction (relevance: the first group target).
    pub retrieval: Vec<RetrievalScore>,
    /// Structure metrics per modality on the split's batches.
    pub structure: Vec<StructureMetrics>,
    /// Learned lambda (the sensor importance score), in modality order.
    pub lambda: Vec<f64>,
    /// Mean wall time of a training epoch (seconds).
    pub seconds_per_epoch: f64,
    /// The sweep point of the cell (config key -> value as written in the folder name);
    /// empty outside a sweep.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub sweep: BTreeMap<String, String>,
    /// The same scores on the `val` split, for selection (experiment cells write them);
    /// selection reads only this block ([`crate::sweep::select`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<ValidationScores>,
}

/// A run's scores on the `val` split: what a sweep selects on (never the test split).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidationScores {
    /// Validation contrastive loss of the epoch whose weights the run ends with (the best one
    /// under early stopping, else the last; comparable across `alpha`: the GW term is not in
    /// it).
    pub loss: f64,
    /// Validation `GW(C*, K_z^m)` per modality of that epoch (the training's own measure of
    /// the term).
    pub gw_barycenter: Vec<f64>,
    /// Ridge probe per regression target, scored on val (penalty chosen on val too).
    pub regression: BTreeMap<String, RegressionScore>,
    /// Logistic probe top-1 accuracy (%) per class target, on val.
    pub classification: BTreeMap<String, f64>,
    /// Pair discrimination accuracy (%) per group target, on val.
    pub pair_discrimination: BTreeMap<String, f64>,
    /// Retrieval mAP per direction on val.
    pub retrieval: Vec<RetrievalScore>,
    /// Structure metrics per modality on val batches.
    pub structure: Vec<StructureMetrics>,
}

/// The run's [`ValidationScores`]: the evaluation protocol with `val` as the scored split,
/// and the validation losses of the last epoch.
pub fn validation_scores(t: &Trainer) -> Result<ValidationScores> {
    let r = evaluate_trainer(t, "val")?;
    // With early stopping the run ends with the best epoch's weights: take that epoch's
    // losses, else the last epoch's.
    let best = t
        .state
        .best
        .and_then(|(e, _)| t.state.epochs.iter().find(|r| r.epoch == e));
    let last = best.or(t.state.epochs.last()).ok_or_else(|| {
        ExperimentError::spec(
            t.out.display().to_string(),
            "the run has no finished epoch, so no validation loss",
        )
    })?;
    Ok(ValidationScores {
        loss: last.val_contrastive,
        gw_barycenter: last.val_gw.clone(),
        regression: r.regression,
        classification: r.classification,
        pair_discrimination: r.pair_discrimination,
        retrieval: r.retrieval,
        structure: r.structure,
    })
}

fn labels(t: &TargetData) -> Option<Vec<i64>> {
    match t {
        TargetData::Labels(l) => Some(l.to_vec()),
        TargetData::Values(_) => None,
    }
}

fn values(t: &TargetData, name: &str) -> Result<Array2<f64>> {
    match t {
        TargetData::Values(v) => {
            let n = v.shape()[0];
            let d = v.len() / n.max(1);
            Ok(v.to_shape((n, d))
                .map_err(|e| ExperimentError::spec(name, e.to_string()))?
                .into_dimensionality::<Ix2>()
                .map_err(|e| ExperimentError::spec(name, e.to_string()))?
                .mapv(f64::from))
        }
        TargetData::Labels(_) => Err(ExperimentError::spec(name, "not a regression target")),
    }
}

/// Evaluates the run in `dir` on `split` (probes fitted on train, penalties chosen on val).
pub fn evaluate(dir: &Path, split: &str) -> Result<EvalReport> {
    let trainer = Trainer::open(dir)?;
    evaluate_trainer(&trainer, split)
}

/// [`evaluate`] on an opened run.
pub fn evaluate_trainer(t: &Trainer, split: &str) -> Result<EvalReport> {
    for s in ["train", "val", split] {
        if !t.data.splits.contains_key(s) {
            return Err(ExperimentError::spec(
                "--split",
                format!("the dataset has no `{s}` split"),
            ));
        }
    }
    let emb: BTreeMap<&str, Vec<Array2<f64>>> = ["train", "val", split]
        .into_iter()
        .map(|s| t.embed_split(s).map(|e| (s, e)))
        .collect::<std::result::Result<_, _>>()?;
    let rep = |s: &str| concat(&emb[s]);
    let (xa, xb, xc) = (rep("train"), rep("val"), rep(split));
    let target = |s: &str, name: &str| &t.data.splits[s].targets[name];
    let mut regression = BTreeMap::new();
    let mut classification = BTreeMap::new();
    let mut pair_discrimination = BTreeMap::new();
    let mut retrieval = Vec::new();
    let mut first_group = true;
    for spec in &t.data.targets {
        let name = spec.name.as_str();
        match spec.kind {
            TargetKind::Regression => {
                let (ya, yb, yc) = (
                    values(target("train", name), name)?,
                    values(target("val", name), name)?,
                    values(target(split, name), name)?,
                );
                let r = ridge_probe(
                    (xa.view(), ya.view()),
                    (xb.view(), yb.view()),
                    (xc.view(), yc.view()),
                )?;
                regression.insert(
                    name.to_string(),
                    RegressionScore {
                        mse: r.test_mse,
                        penalty: r.penalty,
                    },
                );
            }
            TargetKind::Class => {
                let all: Vec<Vec<i64>> = ["train", "val", split]
                    .iter()
                    .map(|s| labels(target(s, name)).expect("class targets are labels"))
                    .collect();
                let mut classes: Vec<i64> = all.iter().flatten().copied().collect();
                classes.sort_unstable();
                classes.dedup();
                let idx = |v: &Vec<i64>| -> Vec<usize> {
                    v.iter()
                        .map(|l| classes.binary_search(l).expect("known"))
                        .collect()
                };
                let (ya, yb, yc) = (idx(&all[0]), idx(&all[1]), idx(&all[2]));
                let r = logistic_probe(
                    (xa.view(), &ya),
                    (xb.view(), &yb),
                    (xc.view(), &yc),
                    classes.len(),
                )?;
                classification.insert(name.to_string(), 100.0 * r.test_accuracy);
            }
            TargetKind::Group => {
                let g = |s: &str| {
                    ndarray::Array1::from(
                        labels(target(s, name)).expect("group targets are labels"),
                    )
                };
                let (ga, gb, gc) = (g("train"), g("val"), g(split));
                let (pa, ya) = pair_features(xa.view(), &balanced_pairs(ga.view(), PAIRS, 1));
                let (pb, yb) = pair_features(xb.view(), &balanced_pairs(gb.view(), PAIRS, 2));
                let (pc, yc) = pair_features(xc.view(), &balanced_pairs(gc.view(), PAIRS, 3));
                let r = logistic_probe((pa.view(), &ya), (pb.view(), &yb), (pc.view(), &yc), 2)?;
                pair_discrimination.insert(name.to_string(), 100.0 * r.test_accuracy);
                if first_group {
                    first_group = false;
                    let e = &emb[split];
                    for (a, ma) in t.data.specs.iter().enumerate() {
                        for (b, mb) in t.data.specs.iter().enumerate() {
                            if a != b {
                                let map = mean_average_precision(
                                    e[a].view(),
                                    gc.view(),
                                    e[b].view(),
                                    gc.view(),
                                )?;
                                retrieval.push(RetrievalScore {
                                    from: ma.name.clone(),
                                    to: mb.name.clone(),
                                    map,
                                });
                            }
                        }
                    }
                }
            }
        }
    }
    let epochs = &t.state.epochs;
    Ok(EvalReport {
        run: t.out.display().to_string(),
        method: t.cfg.objective.name.clone(),
        seed: t.cfg.seed,
        modalities: t.data.specs.iter().map(|s| s.name.clone()).collect(),
        split: split.to_string(),
        regression,
        classification,
        pair_discrimination,
        retrieval,
        structure: structure_metrics(t, split)?,
        lambda: t.model.lambda_values(t.cfg.objective.learn_lambda),
        seconds_per_epoch: epochs.iter().map(|e| e.seconds).sum::<f64>()
            / epochs.len().max(1) as f64,
        sweep: BTreeMap::new(),
        validation: None,
    })
}

/// A one-paragraph human summary of a report.
pub fn summary_text(r: &EvalReport) -> String {
    let mut out = format!("{} (seed {}) on {}: ", r.method, r.seed, r.split);
    let mut parts = Vec::new();
    for (k, v) in &r.regression {
        parts.push(format!("{k} MSE {:.4}", v.mse));
    }
    for (k, v) in &r.classification {
        parts.push(format!("{k} accuracy {v:.1} %"));
    }
    for (k, v) in &r.pair_discrimination {
        parts.push(format!("{k} pairs {v:.1} %"));
    }
    if !r.retrieval.is_empty() {
        let m = r.retrieval.iter().map(|x| x.map).sum::<f64>() / r.retrieval.len() as f64;
        parts.push(format!("mean retrieval mAP {m:.3}"));
    }
    out += &parts.join(", ");
    let lam: Vec<String> = r
        .modalities
        .iter()
        .zip(&r.lambda)
        .map(|(m, l)| format!("{m} {l:.3}"))
        .collect();
    out += &format!("\nlambda: {}", lam.join(", "));
    for s in &r.structure {
        out += &format!(
            "\n  {:<10} GW(Kx, Kz) {:.4}  CKA {:.3}  10-NN overlap {:.3}",
            s.modality, s.gw, s.cka, s.knn_overlap
        );
    }
    out
}
