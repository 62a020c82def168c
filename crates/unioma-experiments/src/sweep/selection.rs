//! Selection on validation: per (dataset, method), the sweep point with the best validation
//! mean over seeds, and whether that point sits at the edge of what was swept.

use std::collections::BTreeMap;

use super::Metric;
use crate::evaluate::ValidationScores;
use crate::{ExperimentError, Result};

/// What selection sees of one finished cell: its identity and its validation scores, nothing
/// of the test split.
#[derive(Debug, Clone, Copy)]
pub struct ValCell<'a> {
    /// Dataset.
    pub dataset: &'a str,
    /// Method.
    pub method: &'a str,
    /// Sweep point (key -> label).
    pub point: &'a BTreeMap<String, String>,
    /// Seed.
    pub seed: u64,
    /// Validation scores.
    pub val: &'a ValidationScores,
}

/// The choice for one (dataset, method).
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    /// Dataset.
    pub dataset: String,
    /// Method.
    pub method: String,
    /// The selected point (key -> label).
    pub point: BTreeMap<String, String>,
    /// Whether lower values of the metric are better.
    pub lower_better: bool,
    /// Every point in sweep order with its validation mean over seeds and the seed count.
    pub candidates: Vec<(BTreeMap<String, String>, f64, usize)>,
}

/// A sweep point and the validation values of its seeds.
type Candidate = (BTreeMap<String, String>, Vec<f64>);

/// Picks, per (dataset, method), the sweep point with the best validation mean over seeds
/// (the first in sweep order on ties). `order` gives the sweep order of points (points not in
/// it come after, sorted). Only validation scores reach this function.
pub fn select(
    cells: &[ValCell<'_>],
    metric: &Metric,
    order: &[BTreeMap<String, String>],
) -> Result<Vec<Selection>> {
    let mut groups: BTreeMap<(&str, &str), BTreeMap<usize, Candidate>> = BTreeMap::new();
    let mut lower = None;
    for c in cells {
        let (v, lb) = metric.read_val(c.val).ok_or_else(|| {
            let why = match metric {
                Metric::Probe(t) => c.val.undefined_pairs.get(t),
                _ => None,
            };
            ExperimentError::spec(
                format!("{}/{}/seed {}", c.dataset, c.method, c.seed),
                match why {
                    Some(why) => format!("`{}` is undefined on val: {why}", metric.name()),
                    None => format!("the validation scores have no `{}`", metric.name()),
                },
            )
        })?;
        lower = Some(lb);
        let rank = order
            .iter()
            .position(|p| p == c.point)
            .unwrap_or(order.len());
        let g = groups.entry((c.dataset, c.method)).or_default();
        // Points outside `order` are keyed after it, distinct per point.
        let key = if rank < order.len() {
            rank
        } else {
            order.len() + g.keys().filter(|&&k| k >= order.len()).count()
        };
        let slot = g
            .iter_mut()
            .find(|(_, (p, _))| p == c.point)
            .map(|(_, s)| s);
        match slot {
            Some((_, vals)) => vals.push(v),
            None => {
                g.insert(key, (c.point.clone(), vec![v]));
            }
        }
    }
    let lower_better = lower.unwrap_or(true);
    let mut out = Vec::new();
    for ((dataset, method), pts) in groups {
        let candidates: Vec<(BTreeMap<String, String>, f64, usize)> = pts
            .into_values()
            .map(|(p, v)| (p, v.iter().sum::<f64>() / v.len() as f64, v.len()))
            .collect();
        let best = candidates
            .iter()
            .filter(|c| c.1.is_finite())
            .fold(
                None::<&(BTreeMap<String, String>, f64, usize)>,
                |b, c| match b {
                    Some(b) if (lower_better && c.1 >= b.1) || (!lower_better && c.1 <= b.1) => {
                        Some(b)
                    }
                    _ => Some(c),
                },
            )
            .ok_or_else(|| {
                ExperimentError::spec(
                    format!("{dataset}/{method}"),
                    format!(
                        "no finite validation `{}` at any sweep point",
                        metric.name()
                    ),
                )
            })?;
        out.push(Selection {
            dataset: dataset.to_string(),
            method: method.to_string(),
            point: best.0.clone(),
            lower_better,
            candidates: candidates.clone(),
        });
    }
    Ok(out)
}

/// A numeric swept key whose selected value is the smallest or the largest value compared:
/// the optimum on validation may lie outside the swept range.
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    /// The swept key.
    pub key: String,
    /// The selected value (its label).
    pub value: String,
    /// The largest value swept (else the smallest).
    pub largest: bool,
}

impl Selection {
    /// The keys of the selected point that sit at the edge of the candidates' values. Only
    /// numeric keys with at least two distinct values have a range; a string or boolean key
    /// has no "outside". A sweep whose points all score the same (a key the method ignores,
    /// like alpha without the GW term) selected by the tie rule, not by the metric: no edge.
    pub fn edges(&self) -> Vec<Edge> {
        let mut out = Vec::new();
        let means: Vec<f64> = self.candidates.iter().map(|c| c.1).collect();
        if means.windows(2).all(|w| w[0] == w[1]) {
            return out;
        }
        for (key, value) in &self.point {
            let Ok(x) = value.parse::<f64>() else {
                continue;
            };
            let xs: Option<Vec<f64>> = self
                .candidates
                .iter()
                .map(|(p, _, _)| p.get(key)?.parse::<f64>().ok())
                .collect();
            let Some(xs) = xs else {
                continue;
            };
            let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            if lo < hi && (x == lo || x == hi) {
                out.push(Edge {
                    key: key.clone(),
                    value: value.clone(),
                    largest: x == hi,
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn val(loss: f64, acc: f64) -> ValidationScores {
        ValidationScores {
            loss,
            gw_barycenter: vec![],
            regression: BTreeMap::new(),
            classification: [("cluster".to_string(), acc)].into_iter().collect(),
            pair_discrimination: BTreeMap::new(),
            retrieval: vec![],
            structure: vec![],
            undefined_pairs: BTreeMap::new(),
        }
    }

    #[test]
    fn selection_takes_the_best_validation_mean_first_on_ties() {
        let pts: Vec<BTreeMap<String, String>> = ["1", "10", "100"]
            .iter()
            .map(|v| [("objective.alpha".to_string(), v.to_string())].into())
            .collect();
        // Seeds 0 and 1 at each point: means 0.5, 0.7, 0.7 (accuracy, higher better).
        let vals = [
            val(3.0, 0.4),
            val(3.0, 0.6),
            val(2.0, 0.6),
            val(2.0, 0.8),
            val(1.0, 0.7),
            val(1.0, 0.7),
        ];
        let cells: Vec<ValCell> = vals
            .iter()
            .enumerate()
            .map(|(k, v)| ValCell {
                dataset: "d",
                method: "m",
                point: &pts[k / 2],
                seed: (k % 2) as u64,
                val: v,
            })
            .collect();
        let acc = select(&cells, &Metric::Probe("cluster".into()), &pts).unwrap();
        assert_eq!(acc.len(), 1);
        assert_eq!(acc[0].point, pts[1], "ties go to the first in sweep order");
        assert!(!acc[0].lower_better);
        assert_eq!(acc[0].candidates[0].2, 2);
        let loss = select(&cells, &Metric::ValLoss, &pts).unwrap();
        assert_eq!(loss[0].point, pts[2]);
        let e = select(&cells, &Metric::Probe("shape".into()), &pts)
            .unwrap_err()
            .to_string();
        assert!(e.contains("probe:shape"), "{e}");
        assert!(Metric::parse("probe:", "f").is_err());
        assert!(Metric::parse("test_map", "f")
            .unwrap_err()
            .to_string()
            .contains("test_map"));
    }

    #[test]
    fn a_selection_at_the_first_or_last_numeric_value_is_at_the_edge() {
        let point = |a: &str, k: &str| -> BTreeMap<String, String> {
            [
                ("objective.alpha".to_string(), a.to_string()),
                ("structure.kernel".to_string(), k.to_string()),
            ]
            .into()
        };
        // Listed out of order: the range is by value, not by position.
        let candidates: Vec<_> = ["10", "0.1", "1"]
            .iter()
            .enumerate()
            .flat_map(|(i, a)| ["rbf", "linear"].map(|k| (point(a, k), i as f64, 2)))
            .collect();
        let at = |a: &str| Selection {
            dataset: "d".into(),
            method: "m".into(),
            point: point(a, "rbf"),
            lower_better: true,
            candidates: candidates.clone(),
        };
        let edge = |a: &str, largest| Edge {
            key: "objective.alpha".into(),
            value: a.into(),
            largest,
        };
        assert_eq!(at("10").edges(), vec![edge("10", true)]);
        assert_eq!(at("0.1").edges(), vec![edge("0.1", false)]);
        // Inside the range, and a string key (no range) whatever its value: no flag.
        assert!(at("1").edges().is_empty());
        // One value swept is no range.
        let mut one = at("1");
        one.candidates.retain(|c| c.0["objective.alpha"] == "1");
        assert!(one.edges().is_empty());
        // Every point scoring the same (a key the method ignores): the tie rule chose, no flag.
        let mut flat = at("10");
        flat.candidates.iter_mut().for_each(|c| c.1 = 0.5);
        assert!(flat.edges().is_empty());
    }
}
