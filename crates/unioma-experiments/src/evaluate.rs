//! Evaluation of one run with frozen encoders (the protocol: `docs/evaluation.md`).

use std::collections::BTreeMap;
use std::path::Path;

use ndarray::{Array2, Axis, Ix2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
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
    /// `GW(C*, K_z)`: the quantity the GW term minimises, against the lambda-weighted
    /// barycenter `C*` of the batch's input kernels (the run's lambda and structure settings;
    /// on `val` it is the trainer's logged `val_gw`). `None` in reports from before it was
    /// measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gw_barycenter: Option<f64>,
}

/// Per modality, the mean over the split's batches of `GW(K_x, K_z)`, CKA and the 10-NN
/// overlap between the input kernel and the embedding kernel of the frozen encoders, and of
/// `GW(C*, K_z)` (the trainer's own [`Trainer::split_losses`], so that evaluation measures
/// the term exactly as training does).
pub fn structure_metrics(t: &Trainer, split: &str) -> Result<Vec<StructureMetrics>> {
    let barycenter = t.split_losses(split)?.gw;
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
        .zip(barycenter)
        .map(|((s, a), g)| StructureMetrics {
            modality: s.name.clone(),
            gw: a[0] / b,
            cka: a[1] / b,
            knn_overlap: a[2] / b,
            gw_barycenter: Some(g),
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
    /// The same probes on each modality's embedding alone (modality -> scores): what each
    /// frozen encoder carries by itself, beside the concatenation above.
    #[serde(default)]
    pub per_modality: BTreeMap<String, ProbeScores>,
    /// The concatenation's probes fitted on a seeded fraction of the train labels
    /// ([`FEW_LABEL_FRACTIONS`]; `"1%"`, `"10%"` -> scores), penalty chosen on the whole val
    /// split, scored on the evaluated split.
    #[serde(default)]
    pub few_label: BTreeMap<String, ProbeScores>,
}

/// The probe scores of one representation (see [`EvalReport`] for each field's meaning).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ProbeScores {
    /// Ridge probe per regression target.
    #[serde(default)]
    pub regression: BTreeMap<String, RegressionScore>,
    /// Logistic probe top-1 accuracy (%) per class target.
    #[serde(default)]
    pub classification: BTreeMap<String, f64>,
    /// Pair discrimination accuracy (%) per group target.
    #[serde(default)]
    pub pair_discrimination: BTreeMap<String, f64>,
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

/// The run's [`ValidationScores`]: the evaluation protocol with `val` as the scored split
/// (without the per-modality and few-label probes, which selection does not read), and the
/// validation losses of the last epoch.
pub fn validation_scores(t: &Trainer) -> Result<ValidationScores> {
    let r = evaluate_with(t, "val", false)?;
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

/// The label fractions of the few-label probes: key in [`EvalReport::few_label`], fraction.
pub const FEW_LABEL_FRACTIONS: [(&str, f64); 2] = [("1%", 0.01), ("10%", 0.10)];

/// The fewest train rows (or pairs) a few-label probe is fitted on, whatever the fraction: a
/// handful, so that 1 % of a small split still gives the probe something to fit.
pub const FEW_LABEL_MIN_ROWS: usize = 8;

/// The seed of the few-label subsample at `fraction` for a run seeded `seed` (one subsample per
/// run and fraction, the same for every method of that seed, so "+gw − base" pairs compare
/// probes fitted on the same rows).
pub fn few_label_seed(seed: u64, fraction: f64) -> u64 {
    seed ^ 0xFE11_ABE1_0000_0000 ^ (fraction * 1e6).round() as u64
}

/// A seeded subsample of the rows `0..n` for a few-label probe: `ceil(fraction n)` rows, at
/// least [`FEW_LABEL_MIN_ROWS`] and one per class, at most `n`; sorted. With `classes` (one
/// label per row) it is stratified: each class keeps its share of the rows (rounded by largest
/// remainder) and at least one, so that no class present in train is lost to the subsample.
pub fn few_label_rows(n: usize, classes: Option<&[usize]>, fraction: f64, seed: u64) -> Vec<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let Some(classes) = classes else {
        let size = ((fraction * n as f64).ceil() as usize)
            .max(FEW_LABEL_MIN_ROWS)
            .min(n);
        let mut rows = rand::seq::index::sample(&mut rng, n, size).into_vec();
        rows.sort_unstable();
        return rows;
    };
    assert_eq!(classes.len(), n, "one class per row");
    let mut by_class: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (i, &c) in classes.iter().enumerate() {
        by_class.entry(c).or_default().push(i);
    }
    let size = ((fraction * n as f64).ceil() as usize)
        .max(FEW_LABEL_MIN_ROWS)
        .max(by_class.len())
        .min(n);
    // Proportional quotas, at least one per class, then moved by one row at a time to reach
    // `size` exactly: up where the quota is furthest below its share, down where furthest
    // above (ties to the lower class, for reproducibility).
    let ideal: Vec<f64> = by_class
        .values()
        .map(|r| size as f64 * r.len() as f64 / n as f64)
        .collect();
    let cap: Vec<usize> = by_class.values().map(Vec::len).collect();
    let mut quota: Vec<usize> = ideal
        .iter()
        .zip(&cap)
        .map(|(&x, &c)| (x.floor() as usize).clamp(1, c))
        .collect();
    let gap = |q: &[usize], k: usize| ideal[k] - q[k] as f64;
    while quota.iter().sum::<usize>() < size {
        let k = (0..quota.len())
            .filter(|&k| quota[k] < cap[k])
            .max_by(|&a, &b| gap(&quota, a).total_cmp(&gap(&quota, b)).then(b.cmp(&a)))
            .expect("size <= n leaves room");
        quota[k] += 1;
    }
    while quota.iter().sum::<usize>() > size {
        let k = (0..quota.len())
            .filter(|&k| quota[k] > 1)
            .min_by(|&a, &b| gap(&quota, a).total_cmp(&gap(&quota, b)).then(a.cmp(&b)))
            .expect("size >= classes leaves room");
        quota[k] -= 1;
    }
    let mut rows: Vec<usize> = by_class
        .values()
        .zip(&quota)
        .flat_map(|(r, &q)| {
            rand::seq::index::sample(&mut rng, r.len(), q)
                .into_iter()
                .map(|i| r[i])
                .collect::<Vec<_>>()
        })
        .collect();
    rows.sort_unstable();
    rows
}

/// A target's labels on train, val and the scored split, ready for the probes.
enum Prepared {
    /// Values `(N, d)`.
    Regression([Array2<f64>; 3]),
    /// Class indices over the classes of the three splits, and their number.
    Class([Vec<usize>; 3], usize),
    /// The balanced pairs of each split (seeds 1, 2, 3) and the scored split's groups.
    Group([Vec<(usize, usize, bool)>; 3], ndarray::Array1<i64>),
}

fn prepare(t: &Trainer, split: &str) -> Result<Vec<(String, Prepared)>> {
    let splits = ["train", "val", split];
    let target = |s: &str, name: &str| &t.data.splits[s].targets[name];
    let mut out = Vec::new();
    for spec in &t.data.targets {
        let name = spec.name.as_str();
        let p = match spec.kind {
            TargetKind::Regression => Prepared::Regression([
                values(target("train", name), name)?,
                values(target("val", name), name)?,
                values(target(split, name), name)?,
            ]),
            TargetKind::Class => {
                let all: Vec<Vec<i64>> = splits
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
                Prepared::Class([idx(&all[0]), idx(&all[1]), idx(&all[2])], classes.len())
            }
            TargetKind::Group => {
                let g = |s: &str| {
                    ndarray::Array1::from(
                        labels(target(s, name)).expect("group targets are labels"),
                    )
                };
                let (ga, gb, gc) = (g("train"), g("val"), g(split));
                Prepared::Group(
                    [
                        balanced_pairs(ga.view(), PAIRS, 1),
                        balanced_pairs(gb.view(), PAIRS, 2),
                        balanced_pairs(gc.view(), PAIRS, 3),
                    ],
                    gc,
                )
            }
        };
        out.push((name.to_string(), p));
    }
    Ok(out)
}

/// Fits every probe on the train rows of `x` (train, val, scored split) and scores it; with
/// `few = Some((fraction, seed))` on a [`few_label_rows`] subsample of the train rows (of the
/// train pairs for pair discrimination, stratified by same / different).
fn probe_scores(
    targets: &[(String, Prepared)],
    x: [&Array2<f64>; 3],
    few: Option<(f64, u64)>,
) -> Result<ProbeScores> {
    let few_rows = |n: usize, classes: Option<&[usize]>| {
        few.map(|(f, seed)| few_label_rows(n, classes, f, seed))
    };
    let pick = |a: &Array2<f64>, rows: &Option<Vec<usize>>| match rows {
        Some(r) => a.select(Axis(0), r),
        None => a.clone(),
    };
    let pick_labels = |y: &[usize], rows: &Option<Vec<usize>>| -> Vec<usize> {
        match rows {
            Some(r) => r.iter().map(|&i| y[i]).collect(),
            None => y.to_vec(),
        }
    };
    let mut out = ProbeScores::default();
    for (name, p) in targets {
        match p {
            Prepared::Regression([ya, yb, yc]) => {
                let rows = few_rows(ya.nrows(), None);
                let (xa, ya) = (pick(x[0], &rows), pick(ya, &rows));
                let r = ridge_probe(
                    (xa.view(), ya.view()),
                    (x[1].view(), yb.view()),
                    (x[2].view(), yc.view()),
                )?;
                out.regression.insert(
                    name.clone(),
                    RegressionScore {
                        mse: r.test_mse,
                        penalty: r.penalty,
                    },
                );
            }
            Prepared::Class([ya, yb, yc], classes) => {
                let rows = few_rows(ya.len(), Some(ya.as_slice()));
                let (xa, ya) = (pick(x[0], &rows), pick_labels(ya, &rows));
                let r = logistic_probe(
                    (xa.view(), &ya),
                    (x[1].view(), yb),
                    (x[2].view(), yc),
                    *classes,
                )?;
                out.classification
                    .insert(name.clone(), 100.0 * r.test_accuracy);
            }
            Prepared::Group([qa, qb, qc], _) => {
                let (pa, ya) = pair_features(x[0].view(), qa);
                let rows = few_rows(ya.len(), Some(ya.as_slice()));
                let (pa, ya) = (pick(&pa, &rows), pick_labels(&ya, &rows));
                let (pb, yb) = pair_features(x[1].view(), qb);
                let (pc, yc) = pair_features(x[2].view(), qc);
                let r = logistic_probe((pa.view(), &ya), (pb.view(), &yb), (pc.view(), &yc), 2)?;
                out.pair_discrimination
                    .insert(name.clone(), 100.0 * r.test_accuracy);
            }
        }
    }
    Ok(out)
}

/// Evaluates the run in `dir` on `split` (probes fitted on train, penalties chosen on val).
pub fn evaluate(dir: &Path, split: &str) -> Result<EvalReport> {
    let trainer = Trainer::open(dir)?;
    evaluate_trainer(&trainer, split)
}

/// [`evaluate`] on an opened run.
pub fn evaluate_trainer(t: &Trainer, split: &str) -> Result<EvalReport> {
    evaluate_with(t, split, true)
}

/// [`evaluate_trainer`] without the per-modality and few-label probes (their fields stay
/// empty): the short before/after summary of `unioma train`, about half the cost. Experiments
/// and `unioma eval` use the whole protocol.
pub fn evaluate_trainer_short(t: &Trainer, split: &str) -> Result<EvalReport> {
    evaluate_with(t, split, false)
}

/// The protocol on `split`; `extras` adds the per-modality and few-label probes (the
/// validation block of a cell goes without them: selection does not read them).
fn evaluate_with(t: &Trainer, split: &str, extras: bool) -> Result<EvalReport> {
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
    let targets = prepare(t, split)?;
    let joint = probe_scores(&targets, [&xa, &xb, &xc], None)?;
    let mut per_modality = BTreeMap::new();
    let mut few_label = BTreeMap::new();
    if extras {
        for (m, spec) in t.data.specs.iter().enumerate() {
            let x = [&emb["train"][m], &emb["val"][m], &emb[split][m]];
            per_modality.insert(spec.name.clone(), probe_scores(&targets, x, None)?);
        }
        for (key, f) in FEW_LABEL_FRACTIONS {
            let few = Some((f, few_label_seed(t.cfg.seed, f)));
            few_label.insert(
                key.to_string(),
                probe_scores(&targets, [&xa, &xb, &xc], few)?,
            );
        }
    }
    // Retrieval: relevance by the first group target.
    let mut retrieval = Vec::new();
    if let Some(gc) = targets.iter().find_map(|(_, p)| match p {
        Prepared::Group(_, gc) => Some(gc),
        _ => None,
    }) {
        let e = &emb[split];
        for (a, ma) in t.data.specs.iter().enumerate() {
            for (b, mb) in t.data.specs.iter().enumerate() {
                if a != b {
                    let map =
                        mean_average_precision(e[a].view(), gc.view(), e[b].view(), gc.view())?;
                    retrieval.push(RetrievalScore {
                        from: ma.name.clone(),
                        to: mb.name.clone(),
                        map,
                    });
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
        regression: joint.regression,
        classification: joint.classification,
        pair_discrimination: joint.pair_discrimination,
        retrieval,
        structure: structure_metrics(t, split)?,
        lambda: t.model.lambda_values(t.cfg.objective.learn_lambda),
        seconds_per_epoch: epochs.iter().map(|e| e.seconds).sum::<f64>()
            / epochs.len().max(1) as f64,
        sweep: BTreeMap::new(),
        validation: None,
        per_modality,
        few_label,
    })
}

/// The probe scores as short phrases ("contact_next accuracy 81.2 %", ...).
fn probe_phrases(
    regression: &BTreeMap<String, RegressionScore>,
    classification: &BTreeMap<String, f64>,
    pair_discrimination: &BTreeMap<String, f64>,
) -> Vec<String> {
    let mut parts = Vec::new();
    for (k, v) in regression {
        parts.push(format!("{k} MSE {:.4}", v.mse));
    }
    for (k, v) in classification {
        parts.push(format!("{k} accuracy {v:.1} %"));
    }
    for (k, v) in pair_discrimination {
        parts.push(format!("{k} pairs {v:.1} %"));
    }
    parts
}

impl ProbeScores {
    fn phrases(&self) -> Vec<String> {
        probe_phrases(
            &self.regression,
            &self.classification,
            &self.pair_discrimination,
        )
    }
}

/// A one-paragraph human summary of a report.
pub fn summary_text(r: &EvalReport) -> String {
    let mut out = format!("{} (seed {}) on {}: ", r.method, r.seed, r.split);
    let mut parts = probe_phrases(&r.regression, &r.classification, &r.pair_discrimination);
    if !r.retrieval.is_empty() {
        let m = r.retrieval.iter().map(|x| x.map).sum::<f64>() / r.retrieval.len() as f64;
        parts.push(format!("mean retrieval mAP {m:.3}"));
    }
    out += &parts.join(", ");
    for (k, p) in &r.few_label {
        out += &format!("\n{k} of train labels: {}", p.phrases().join(", "));
    }
    for m in &r.modalities {
        if let Some(p) = r.per_modality.get(m) {
            out += &format!("\n{m} alone: {}", p.phrases().join(", "));
        }
    }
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
        if let Some(g) = s.gw_barycenter {
            out += &format!("  GW(C*, Kz) {g:.4}");
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(rows: &[usize], labels: &[usize]) -> BTreeMap<usize, usize> {
        let mut c = BTreeMap::new();
        for &i in rows {
            *c.entry(labels[i]).or_insert(0) += 1;
        }
        c
    }

    #[test]
    fn few_label_rows_are_stratified_seeded_and_of_the_requested_size() {
        // 1000 rows in classes of 600, 300 and 100, interleaved.
        let labels: Vec<usize> = (0..1000)
            .map(|i| match i % 10 {
                0..=5 => 0,
                6..=8 => 1,
                _ => 2,
            })
            .collect();
        for (fraction, want) in [(0.10, [60, 30, 10]), (0.01, [6, 3, 1])] {
            let rows = few_label_rows(1000, Some(&labels), fraction, 7);
            assert_eq!(rows.len(), (fraction * 1000.0) as usize);
            assert!(rows.windows(2).all(|w| w[0] < w[1]), "sorted, no repeats");
            assert!(rows.iter().all(|&i| i < 1000));
            let c = counts(&rows, &labels);
            assert_eq!(c.values().copied().collect::<Vec<_>>(), want, "{fraction}");
            // Seeded: the same seed draws the same rows, another seed other rows of the same
            // class counts.
            assert_eq!(rows, few_label_rows(1000, Some(&labels), fraction, 7));
            let other = few_label_rows(1000, Some(&labels), fraction, 8);
            assert_ne!(rows, other);
            assert_eq!(counts(&other, &labels), c);
        }
        // A class of one row among 1000 keeps it at 1 %: 10 rows, every class present.
        let rare: Vec<usize> = (0..1000)
            .map(|i| match i {
                0 => 2,
                1..=4 => 1,
                _ => 0,
            })
            .collect();
        let rows = few_label_rows(1000, Some(&rare), 0.01, 3);
        assert_eq!(rows.len(), 10);
        assert_eq!(
            counts(&rows, &rare).into_iter().collect::<Vec<_>>(),
            [(0, 8), (1, 1), (2, 1)]
        );
        assert!(rows.contains(&0));
        // A small split keeps a handful of rows; a split smaller than that keeps all.
        assert_eq!(
            few_label_rows(50, Some(&labels[..50]), 0.01, 1).len(),
            FEW_LABEL_MIN_ROWS
        );
        assert_eq!(few_label_rows(5, None, 0.01, 1), (0..5).collect::<Vec<_>>());
        // Without classes: a plain seeded draw of ceil(fraction n) rows.
        let plain = few_label_rows(1000, None, 0.10, 7);
        assert_eq!(plain.len(), 100);
        assert_eq!(plain, few_label_rows(1000, None, 0.10, 7));
        assert_ne!(plain, few_label_rows(1000, None, 0.10, 8));
        // The run's seed gives each fraction its own draw, and each seed its own.
        assert_ne!(few_label_seed(0, 0.01), few_label_seed(0, 0.10));
        assert_ne!(few_label_seed(0, 0.01), few_label_seed(1, 0.01));
    }
}
