//! Loading a training config against the registered objectives: the config's own parse and
//! range checks ([`TrainConfig::parse`]), then the objective's name and every
//! `[objective.<name>]` section read by the objective it names.

use super::Registry;
use crate::config::{with_sets, ObjectiveConfig, TrainConfig};
use crate::error::{Result, TrainError};

impl TrainConfig {
    /// Parses `text` (from `origin`, for messages), applies `KEY=VALUE` overrides and checks
    /// every value against the built-in objectives.
    pub fn from_toml_with_overrides(text: &str, origin: &str, sets: &[String]) -> Result<Self> {
        Self::from_toml_with_registry(text, origin, sets, &Registry::builtin())
    }

    /// [`TrainConfig::from_toml_with_overrides`] with the objectives of `registry`.
    pub fn from_toml_with_registry(
        text: &str,
        origin: &str,
        sets: &[String],
        registry: &Registry,
    ) -> Result<Self> {
        // `parse` has range-checked the values; what is left is the registry's part.
        let cfg = TrainConfig::parse(text, origin, sets)?;
        check_sections(&cfg.objective, registry).map_err(|message| TrainError::Config {
            origin: with_sets(origin, sets),
            message,
        })?;
        cfg.check_objectives(registry)?;
        Ok(cfg)
    }

    /// Reads a config file (or the defaults when `path` is `None`) with overrides.
    pub fn load(path: Option<&std::path::Path>, sets: &[String]) -> Result<Self> {
        match path {
            Some(p) => {
                let text =
                    std::fs::read_to_string(p).map_err(|e| TrainError::io(p, "reading", e))?;
                Self::from_toml_with_overrides(&text, &p.display().to_string(), sets)
            }
            None => Self::from_toml_with_overrides("", "defaults", sets),
        }
    }

    /// Range checks that need no data, against the built-in objectives.
    pub fn check(&self) -> Result<()> {
        self.check_with(&Registry::builtin())
    }

    /// Range checks that need no data; the objective and every objective section are parsed
    /// by `registry`.
    pub fn check_with(&self, registry: &Registry) -> Result<()> {
        self.check_objectives(registry)?;
        self.check_ranges()
    }

    /// The objective's name and every `[objective.<name>]` section, parsed by the objective
    /// of `registry` it names.
    fn check_objectives(&self, registry: &Registry) -> Result<()> {
        let method = registry.method(&self.objective.name)?;
        for (name, section) in &self.objective.sections {
            let entry = registry.get(name).ok_or_else(|| {
                TrainError::invalid(
                    &format!("objective.{name}"),
                    format!("no objective is called `{name}`"),
                )
            })?;
            (entry.build)(Some(section))?;
        }
        (method.entry.build)(self.objective.section(method.entry.name))?;
        Ok(())
    }
}

/// Every key under `[objective]` is one of its own or the section of a registered objective
/// (serde's `deny_unknown_fields` does not combine with the flattened sections).
fn check_sections(o: &ObjectiveConfig, registry: &Registry) -> std::result::Result<(), String> {
    for (key, value) in &o.sections {
        if registry.get(key).is_none() {
            let own: Vec<String> = ObjectiveConfig::KEYS
                .iter()
                .map(|k| format!("`{}`", k.name))
                .collect();
            return Err(format!(
                "unknown field `objective.{key}`, expected one of {}, or an objective section ({})",
                own.join(", "),
                registry.names().join(", ")
            ));
        }
        if !value.is_table() {
            return Err(format!(
                "`objective.{key}` must be a section of {key}'s options, e.g. [objective.{key}]"
            ));
        }
    }
    Ok(())
}
