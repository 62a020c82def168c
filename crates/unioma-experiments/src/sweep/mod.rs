//! Sweeps and selection on validation, in one module: an experiment file's `[sweep]` (config
//! key -> list of values; several keys = their product) makes every (dataset, method, sweep
//! point, seed) one cell, and its `[select]` rule picks, per (dataset, method), the point with
//! the best **validation** mean over seeds ([`selection`]); [`section`] writes the report's
//! part of it (the selection table, edge flags, the trade-off figure). The selector only ever
//! receives [`ValidationScores`], so the test split cannot take part in the choice.
//!
//! ```toml
//! [sweep]
//! "objective.alpha" = [0.1, 1, 10, 100]
//! [select]
//! metric = "retrieval_map"     # or "val_loss" (default), "probe:<target>"
//! ```

pub(crate) mod section;
pub mod selection;

pub use selection::{select, Edge, Selection, ValCell};

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use unioma_data::{Manifest, TargetKind};

use crate::evaluate::{EvalReport, RegressionScore, RetrievalScore, ValidationScores};
use crate::{ExperimentError, Result};

/// Keys the grid sets itself; sweeping them would fight its own axes.
pub const RESERVED_KEYS: [&str; 3] = ["seed", "objective.name", "log.progress"];

/// File in the experiment's output folder that records the sweep and the rule, so that
/// `unioma report DIR` selects the same way.
pub const PLAN_FILE: &str = "sweep.json";

/// `[select]` of an experiment file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelectSpec {
    /// `val_loss`, `retrieval_map` or `probe:<target>`.
    pub metric: String,
}

/// What selection reads, and in which direction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Metric {
    /// The validation contrastive loss of the last epoch (lower is better).
    ValLoss,
    /// Mean retrieval mAP over directions (higher is better).
    RetrievalMap,
    /// The probe of a target: regression MSE (lower), class accuracy (higher), group pair
    /// accuracy (higher).
    Probe(String),
}

impl Metric {
    /// Parses a `[select] metric`.
    pub fn parse(s: &str, origin: &str) -> Result<Metric> {
        match s {
            "val_loss" => Ok(Metric::ValLoss),
            "retrieval_map" => Ok(Metric::RetrievalMap),
            _ => match s.strip_prefix("probe:") {
                Some(t) if !t.is_empty() => Ok(Metric::Probe(t.to_string())),
                _ => Err(ExperimentError::spec(
                    origin,
                    format!(
                        "[select] metric `{s}`: expected val_loss, retrieval_map or probe:<target>"
                    ),
                )),
            },
        }
    }

    /// The spelling of the experiment file.
    pub fn name(&self) -> String {
        match self {
            Metric::ValLoss => "val_loss".into(),
            Metric::RetrievalMap => "retrieval_map".into(),
            Metric::Probe(t) => format!("probe:{t}"),
        }
    }

    /// Checks that a dataset (its manifest, and the modalities a run uses) has the metric.
    pub fn check(&self, manifest: &Manifest, modalities: usize, dataset: &str) -> Result<()> {
        let origin = format!("[select] metric `{}` on dataset `{dataset}`", self.name());
        match self {
            Metric::ValLoss => Ok(()),
            Metric::RetrievalMap => {
                if !manifest.targets.iter().any(|t| t.kind == TargetKind::Group) {
                    return Err(ExperimentError::spec(
                        origin,
                        "retrieval needs a group target (relevance = same group); the dataset has none",
                    ));
                }
                if modalities < 2 {
                    return Err(ExperimentError::spec(
                        origin,
                        "retrieval needs at least two modalities",
                    ));
                }
                Ok(())
            }
            Metric::Probe(t) => {
                if manifest.target(t).is_none() {
                    return Err(ExperimentError::spec(
                        origin,
                        format!(
                            "the dataset has no target `{t}`; it has {}",
                            manifest
                                .targets
                                .iter()
                                .map(|t| format!("`{}`", t.name))
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    ));
                }
                Ok(())
            }
        }
    }

    /// The value of the metric in one split's scores and whether lower is better (`None`:
    /// the scores lack it).
    fn read_parts(
        &self,
        loss: Option<f64>,
        regression: &BTreeMap<String, RegressionScore>,
        classification: &BTreeMap<String, f64>,
        pairs: &BTreeMap<String, f64>,
        retrieval: &[RetrievalScore],
    ) -> Option<(f64, bool)> {
        match self {
            Metric::ValLoss => loss.map(|l| (l, true)),
            Metric::RetrievalMap => (!retrieval.is_empty()).then(|| {
                (
                    retrieval.iter().map(|r| r.map).sum::<f64>() / retrieval.len() as f64,
                    false,
                )
            }),
            Metric::Probe(t) => regression
                .get(t)
                .map(|r| (r.mse, true))
                .or_else(|| classification.get(t).map(|&a| (a, false)))
                .or_else(|| pairs.get(t).map(|&a| (a, false))),
        }
    }

    /// On validation scores.
    pub fn read_val(&self, v: &ValidationScores) -> Option<(f64, bool)> {
        self.read_parts(
            Some(v.loss),
            &v.regression,
            &v.classification,
            &v.pair_discrimination,
            &v.retrieval,
        )
    }

    /// On the scored (test) split of a report: for the report's tables and figures only,
    /// never for selection. `val_loss` has no test value.
    pub fn read_test(&self, r: &EvalReport) -> Option<(f64, bool)> {
        self.read_parts(
            None,
            &r.regression,
            &r.classification,
            &r.pair_discrimination,
            &r.retrieval,
        )
    }
}

/// One point of a sweep: `(key, value)` per swept key, in key order.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepPoint(pub Vec<(String, toml::Value)>);

/// A value as it appears in a folder name and the report (strings without quotes).
pub fn label(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

impl SweepPoint {
    /// `key=value` overrides, as `unioma train --set`.
    pub fn sets(&self) -> Vec<String> {
        self.0.iter().map(|(k, v)| format!("{k}={v}")).collect()
    }

    /// Key -> label.
    pub fn labels(&self) -> BTreeMap<String, String> {
        self.0.iter().map(|(k, v)| (k.clone(), label(v))).collect()
    }
}

/// The folder segment of a sweep point: `key=value`, several joined by `,`; `None` outside a
/// sweep.
pub fn folder(labels: &BTreeMap<String, String>) -> Option<String> {
    (!labels.is_empty()).then(|| {
        labels
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(",")
    })
}

/// The points of a `[sweep]` table (their product, in key order; one empty point when the
/// table is empty). Errors name the key: an empty list, a non-list, a non-scalar value, a
/// reserved key, a value that cannot be a folder name, a repeated value.
pub fn points(sweep: &toml::Table, origin: &str) -> Result<Vec<SweepPoint>> {
    let mut out = vec![SweepPoint(Vec::new())];
    for (key, values) in sweep {
        let err = |m: String| ExperimentError::spec(origin, format!("[sweep] `{key}`: {m}"));
        if RESERVED_KEYS.contains(&key.as_str()) {
            return Err(err(
                "the grid sets this key itself (seeds and methods are its own axes)".into(),
            ));
        }
        let list = values
            .as_array()
            .ok_or_else(|| err(format!("expected a list of values, got `{values}`")))?;
        if list.is_empty() {
            return Err(err("the list of values is empty".into()));
        }
        // A key the config does not have, or a section given a value, is named here rather
        // than by the grid's own overrides later.
        if let Some(first) = list.first() {
            unioma_train::TrainConfig::from_toml_with_overrides(
                "",
                origin,
                &[format!("{key}={first}")],
            )
            .map_err(|e| err(format!("not a config key that takes `{first}`: {e}")))?;
        }
        let mut seen = Vec::new();
        let mut numbers: Vec<(f64, String)> = Vec::new();
        for v in list {
            if matches!(
                v,
                toml::Value::Array(_) | toml::Value::Table(_) | toml::Value::Datetime(_)
            ) {
                return Err(err(format!(
                    "`{v}`: sweep values must be numbers, strings or booleans"
                )));
            }
            if let toml::Value::Float(f) = v {
                if !f.is_finite() {
                    return Err(err(format!("`{v}` is not a finite number")));
                }
            }
            let l = label(v);
            if l.is_empty()
                || l.starts_with('.')
                || l.len() > 100
                || l.chars()
                    .any(|c| matches!(c, '/' | '\\' | ',' | '=') || c.is_control())
            {
                return Err(err(format!(
                    "`{l}` cannot be part of a folder name (no `/`, `\\`, `,`, `=`, leading `.`, at most 100 characters)"
                )));
            }
            if seen.contains(&l) {
                return Err(err(format!("`{l}` is listed twice")));
            }
            // `1` and `1.0` are one value under two labels: two folders of one config.
            let number = match v {
                toml::Value::Integer(i) => Some(*i as f64),
                toml::Value::Float(f) => Some(*f),
                _ => None,
            };
            if let Some(x) = number {
                if let Some(other) = numbers.iter().find(|(y, _)| *y == x) {
                    return Err(err(format!("`{l}` is listed twice (as `{}`)", other.1)));
                }
                numbers.push((x, l.clone()));
            }
            seen.push(l);
        }
        out = out
            .into_iter()
            .flat_map(|p| {
                list.iter().map(move |v| {
                    let mut q = p.0.clone();
                    q.push((key.clone(), v.clone()));
                    SweepPoint(q)
                })
            })
            .collect();
    }
    Ok(out)
}

/// The sweep and rule of an experiment, as written to [`PLAN_FILE`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Swept keys and their value labels, in sweep order.
    pub sweep: Vec<(String, Vec<String>)>,
    /// The selection metric (`val_loss`, `retrieval_map`, `probe:<target>`).
    pub metric: String,
}

impl Plan {
    /// Writes `dir/sweep.json` (atomically).
    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, "creating", e))?;
        let json = serde_json::to_string_pretty(self).expect("plan serialises");
        unioma_io::write_atomic(&dir.join(PLAN_FILE), json.as_bytes())?;
        Ok(())
    }

    /// Reads `dir/sweep.json` if there is one.
    pub fn read(dir: &Path) -> Result<Option<Plan>> {
        let path = dir.join(PLAN_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let text = unioma_io::read_bounded_to_string(&path)?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| ExperimentError::io(&path, "parsing", e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_are_the_product_and_bad_lists_name_their_key() {
        let t: toml::Table = "\"objective.alpha\" = [0.1, 1, 10]\n\"optim.lr\" = [1e-3, 3e-4]\n"
            .parse()
            .unwrap();
        let p = points(&t, "x.toml").unwrap();
        assert_eq!(p.len(), 6);
        assert_eq!(
            p[0].sets(),
            ["objective.alpha=0.1", "optim.lr=0.001"].map(String::from)
        );
        assert_eq!(
            folder(&p[5].labels()).unwrap(),
            "objective.alpha=10,optim.lr=0.0003"
        );
        assert_eq!(points(&toml::Table::new(), "x").unwrap().len(), 1);
        for (text, needle) in [
            ("\"objective.alpha\" = []", "empty"),
            ("\"objective.alpha\" = 3", "list"),
            ("seed = [1, 2]", "grid sets"),
            ("\"data.dir\" = [\"a/b\"]", "folder"),
            ("\"objective.alpha\" = [1, 1]", "twice"),
            ("\"objective.alpha\" = [1, 1.0]", "listed twice (as `1`)"),
            ("\"objective\" = [1]", "not a config key"),
            ("\"data.modalities\" = [[\"a\"]]", "numbers, strings"),
        ] {
            let t: toml::Table = text.parse().unwrap();
            let e = points(&t, "x.toml").unwrap_err().to_string();
            assert!(e.contains("x.toml") && e.contains(needle), "{text}: {e}");
        }
    }
}
