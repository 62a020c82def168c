//! The probes of one representation: each target's labels prepared once per run (pairs drawn
//! for group targets), then a probe fitted on train and scored per target.

use std::collections::BTreeMap;

use ndarray::{Array1, Array2, ArrayView1, Axis, Ix2};
use unioma_data::{TargetData, TargetKind};
use unioma_eval::logistic::{balanced_pairs, logistic_probe, pair_features};
use unioma_eval::probe::ridge_probe;
use unioma_train::trainer::Trainer;

use super::{few_label_rows, ProbeScores, RegressionScore, PAIRS};
use crate::{ExperimentError, Result};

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

/// A target's labels on train, val and the scored split, ready for the probes.
pub(super) enum Prepared {
    /// Values `(N, d)`.
    Regression([Array2<f64>; 3]),
    /// Class indices over the classes of the three splits, and their number.
    Class([Vec<usize>; 3], usize),
    /// The balanced pairs of each split (seeds 1, 2, 3; `None` where pair discrimination is
    /// undefined, see [`pairs_undefined`]) and the scored split's groups.
    Group(Option<[Vec<Pair>; 3]>, Array1<i64>),
}

/// The targets of a run, prepared on train, val and `split`.
pub(super) struct Targets {
    /// Per target, in manifest order.
    pub(super) list: Vec<(String, Prepared)>,
    /// Group targets whose pair discrimination is undefined on these splits, and why.
    pub(super) undefined_pairs: BTreeMap<String, String>,
}

impl Targets {
    /// The scored split's groups of the first group target: retrieval's relevance (defined
    /// whatever the group sizes: a sample's own counterpart is relevant).
    pub(super) fn retrieval_groups(&self) -> Option<&Array1<i64>> {
        self.list.iter().find_map(|(_, p)| match p {
            Prepared::Group(_, gc) => Some(gc),
            _ => None,
        })
    }
}

/// A drawn pair: two rows and whether they share a group.
type Pair = (usize, usize, bool);

/// One split for [`pairs_undefined`]: its name, its groups and the pairs drawn from them.
pub(super) type SplitPairs<'a> = (&'a str, ArrayView1<'a, i64>, &'a [Pair]);

/// Why pair discrimination is undefined on `splits` (name, groups, drawn pairs), `None` when
/// it is defined. Every split needs same-group and different-group pairs: with one kind only,
/// the probe learns or is scored on a single label, and its accuracy is a constant (100 % for
/// every method when every group is a single sample), not a measure of the embedding.
pub(super) fn pairs_undefined(splits: &[SplitPairs<'_>]) -> Option<String> {
    for (name, groups, pairs) in splits {
        let same = pairs.iter().any(|p| p.2);
        let different = pairs.iter().any(|p| !p.2);
        if same && different {
            continue;
        }
        let mut sizes: BTreeMap<i64, usize> = BTreeMap::new();
        for &g in groups {
            *sizes.entry(g).or_default() += 1;
        }
        return Some(if !same && sizes.values().all(|&n| n < 2) {
            format!("no group of the {name} split has two samples, so there is no same-group pair")
        } else if !different && sizes.len() < 2 {
            format!(
                "the {name} split has fewer than two groups, so there is no different-group pair"
            )
        } else {
            let kind = if same {
                "different-group"
            } else {
                "same-group"
            };
            format!("no {kind} pair was drawn in the {name} split")
        });
    }
    None
}

pub(super) fn prepare(t: &Trainer, split: &str) -> Result<Targets> {
    let splits = ["train", "val", split];
    let target = |s: &str, name: &str| &t.data.splits[s].targets[name];
    let mut out = Vec::new();
    let mut undefined_pairs = BTreeMap::new();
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
                    Array1::from(labels(target(s, name)).expect("group targets are labels"))
                };
                let (ga, gb, gc) = (g("train"), g("val"), g(split));
                let pairs = [
                    balanced_pairs(ga.view(), PAIRS, 1),
                    balanced_pairs(gb.view(), PAIRS, 2),
                    balanced_pairs(gc.view(), PAIRS, 3),
                ];
                let why = pairs_undefined(&[
                    ("train", ga.view(), &pairs[0]),
                    ("val", gb.view(), &pairs[1]),
                    (split, gc.view(), &pairs[2]),
                ]);
                match why {
                    None => Prepared::Group(Some(pairs), gc),
                    Some(why) => {
                        undefined_pairs.insert(name.to_string(), why);
                        Prepared::Group(None, gc)
                    }
                }
            }
        };
        out.push((name.to_string(), p));
    }
    Ok(Targets {
        list: out,
        undefined_pairs,
    })
}

/// Fits every probe on the train rows of `x` (train, val, scored split) and scores it; with
/// `few = Some((fraction, seed))` on a [`few_label_rows`] subsample of the train rows (of the
/// train pairs for pair discrimination, stratified by same / different).
pub(super) fn probe_scores(
    targets: &Targets,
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
    for (name, p) in &targets.list {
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
            Prepared::Group(None, _) => {}
            Prepared::Group(Some([qa, qb, qc]), _) => {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_discrimination_is_undefined_without_both_kinds_of_pair() {
        let check = |groups: &[i64]| {
            let g = Array1::from(groups.to_vec());
            let pairs = balanced_pairs(g.view(), 200, 1);
            pairs_undefined(&[("train", g.view(), &pairs), ("test", g.view(), &pairs)])
        };
        // Groups of two or more: defined.
        assert_eq!(check(&[0, 0, 1, 1, 2, 2, 3]), None);
        // Every group a single sample: no same-group pair can exist.
        let singles: Vec<i64> = (0..50).collect();
        let why = check(&singles).unwrap();
        assert!(
            why.contains("no group of the train split has two samples"),
            "{why}"
        );
        // One group: no different-group pair.
        let why = check(&[7; 20]).unwrap();
        assert!(why.contains("fewer than two groups"), "{why}");
        // The scored split is named when it is the one without pairs.
        let (a, b) = (Array1::from(vec![0, 0, 1, 1]), Array1::from(vec![0, 1, 2]));
        let (pa, pb) = (
            balanced_pairs(a.view(), 20, 1),
            balanced_pairs(b.view(), 20, 3),
        );
        let why = pairs_undefined(&[("train", a.view(), &pa), ("test", b.view(), &pb)]).unwrap();
        assert!(why.contains("test split"), "{why}");
    }
}
