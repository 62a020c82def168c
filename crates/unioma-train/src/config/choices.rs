//! Config values with more shape than a unit enum: the couplings (a solved coupling carries its
//! start), the TCK cache (on, off or a folder), and where the data comes from.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::keys::{KeyKind, KeyType};
use super::CouplingInit;

/// How the couplings `T_m` of `GW(C*, K_z^m)` are chosen (`structure.couplings`): `"pairing"`,
/// `"solved"`, or `{ solved = { start = "product" } }`.
///
/// ```
/// use unioma_train::config::{CouplingInit, Couplings, TrainConfig};
/// let cfg = TrainConfig::parse(
///     "[structure]\ncouplings = { solved = { start = \"product\" } }\n",
///     "example.toml",
///     &[],
/// )
/// .unwrap();
/// assert_eq!(cfg.structure.couplings, Couplings::Solved { start: CouplingInit::Product });
/// let cfg = TrainConfig::parse("", "x", &["structure.couplings=solved".into()]).unwrap();
/// assert_eq!(cfg.structure.couplings, Couplings::Solved { start: CouplingInit::Pairing });
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "toml::Value", into = "toml::Value")]
pub enum Couplings {
    /// Held at the pairing of samples (no solve): `d_m` also asks that sample i sit where `C*`
    /// puts sample i.
    Pairing,
    /// Solved exactly (Frank–Wolfe, the paper's), from `start`; GW then compares shapes only.
    Solved {
        /// Where the solves start.
        start: CouplingInit,
    },
}

impl KeyType for Couplings {
    const KIND: KeyKind = KeyKind::Value {
        ty: "string or table",
        choices: &[
            ("pairing", "held at the pairing of samples (no solve)."),
            (
                "solved",
                "solved exactly by Frank–Wolfe from the pairing of samples (GW then compares shapes only).",
            ),
            (
                "{ solved = { start = \"product\" } }",
                "solved from the product coupling p qᵀ (POT's start).",
            ),
        ],
    };
}

impl TryFrom<toml::Value> for Couplings {
    type Error = String;

    fn try_from(v: toml::Value) -> Result<Self, String> {
        let expected = "expected \"pairing\", \"solved\" or { solved = { start = \"pairing\" | \"product\" } }";
        match &v {
            toml::Value::String(s) if s == "pairing" => Ok(Couplings::Pairing),
            toml::Value::String(s) if s == "solved" => Ok(Couplings::Solved {
                start: CouplingInit::Pairing,
            }),
            toml::Value::Table(t) if t.len() == 1 && t.contains_key("solved") => {
                let inner = t["solved"]
                    .as_table()
                    .ok_or_else(|| format!("`solved` must be a table: {expected}"))?;
                if let Some(k) = inner.keys().find(|k| *k != "start") {
                    return Err(format!("unknown key `{k}` under `solved`: {expected}"));
                }
                let start = match inner.get("start").map(|s| s.as_str()) {
                    None | Some(Some("pairing")) => CouplingInit::Pairing,
                    Some(Some("product")) => CouplingInit::Product,
                    Some(_) => return Err(format!("bad `start`: {expected}")),
                };
                Ok(Couplings::Solved { start })
            }
            other => Err(format!("got {other}: {expected}")),
        }
    }
}

impl From<Couplings> for toml::Value {
    fn from(c: Couplings) -> toml::Value {
        match c {
            Couplings::Pairing => toml::Value::String("pairing".into()),
            Couplings::Solved {
                start: CouplingInit::Pairing,
            } => toml::Value::String("solved".into()),
            Couplings::Solved { start } => {
                let mut inner = toml::Table::new();
                inner.insert("start".into(), toml::Value::String(start.name().into()));
                let mut t = toml::Table::new();
                t.insert("solved".into(), toml::Value::Table(inner));
                toml::Value::Table(t)
            }
        }
    }
}

choice! {
    /// The couplings of the barycenter `C*` in stage 1 (`structure.barycenter_couplings`).
    pub enum BarycenterCouplings {
        /// The weighted GW barycenter (the paper's), its first solves started from the pairing
        /// of samples: it only descends from the pairing's objective, and stops after one round
        /// where the pairing is optimal.
        Solved = "solved",
        /// Held at the pairing of samples: `C*` is then the lambda-weighted mean of the input
        /// kernels, with no solve.
        Pairing = "pairing",
    }
}

/// Where fitted TCKs are kept for later runs (`structure.tck_cache`): `true`, `false` or a
/// folder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "toml::Value", into = "toml::Value")]
pub enum TckCache {
    /// The command's default folder (`.tck-cache` beside a run, `OUT/tck-cache` for an
    /// experiment); a trainer built directly from a config treats it as [`TckCache::Off`].
    Default,
    /// Fit in every run.
    Off,
    /// This folder.
    Folder(PathBuf),
}

impl TckCache {
    /// The folder to use, if any.
    pub fn folder(&self) -> Option<&std::path::Path> {
        match self {
            TckCache::Folder(p) => Some(p),
            TckCache::Default | TckCache::Off => None,
        }
    }
}

impl KeyType for TckCache {
    const KIND: KeyKind = KeyKind::Value {
        ty: "boolean or path",
        choices: &[],
    };
}

impl TryFrom<toml::Value> for TckCache {
    type Error = String;

    fn try_from(v: toml::Value) -> Result<Self, String> {
        match v {
            toml::Value::Boolean(true) => Ok(TckCache::Default),
            toml::Value::Boolean(false) => Ok(TckCache::Off),
            toml::Value::String(s) if s.is_empty() || s == "none" => Err(format!(
                "`{s}` is not a folder: write `true` for the default folder or `false` to fit in every run"
            )),
            toml::Value::String(s) => Ok(TckCache::Folder(PathBuf::from(s))),
            other => Err(format!("expected true, false or a folder, got {other}")),
        }
    }
}

impl From<TckCache> for toml::Value {
    fn from(c: TckCache) -> toml::Value {
        match c {
            TckCache::Default => toml::Value::Boolean(true),
            TckCache::Off => toml::Value::Boolean(false),
            TckCache::Folder(p) => toml::Value::String(p.display().to_string()),
        }
    }
}

/// Where a run's samples come from ([`super::DataConfig::source`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DataSource {
    /// The built-in planar pushing generator (`unioma_data::push`).
    Builtin,
    /// A dataset folder in the project's format.
    Folder(PathBuf),
}

impl std::fmt::Display for DataSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DataSource::Builtin => f.write_str("the built-in pushing data"),
            DataSource::Folder(p) => write!(f, "{}", p.display()),
        }
    }
}
