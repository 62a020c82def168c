//! The config reference, printed from the sections' declarations: `docs/config.md` is this
//! text (the test command fails when the file differs), and `unioma train --explain KEY`
//! prints one key or section of it.

use super::keys::{entry, flatten, Key, KeyKind, REMOVED};
use super::TrainConfig;
use crate::error::{Result, TrainError};

/// The defaults as a TOML table, to read each key's default from.
fn defaults() -> toml::Table {
    toml::Table::try_from(TrainConfig::default()).expect("the defaults serialise")
}

/// The whole reference, in Markdown: every section, every key with its type, default and
/// meaning, the spellings of each choice, and the keys that were removed.
///
/// ```
/// let text = unioma_train::config::reference();
/// assert!(text.contains("`structure.couplings`"));
/// ```
pub fn reference() -> String {
    let defaults = defaults();
    let all = flatten("", TrainConfig::KEYS);
    let count = all
        .iter()
        .filter(|(_, k)| matches!(k.kind, KeyKind::Value { .. }))
        .count();
    let mut s = String::from(
        "# Config reference\n\n\
         Every key of a training config (`unioma train --config FILE`, `--set KEY=VALUE`, and the \
         `config`/`set` of an experiment file), with its type, default and meaning. This page is \
         printed by `unioma train --explain` from the code's own declarations; \
         `unioma train --explain KEY` prints one key or section.\n\n",
    );
    s.push_str(&format!(
        "{count} keys in {} sections, plus the objectives' own sections `[objective.<name>]` \
         (`docs/objectives.md`).\n\n## Keys\n\n",
        all.len() - count
    ));
    for (dotted, key) in &all {
        if let KeyKind::Section(_) = key.kind {
            s.push('\n');
        }
        s.push_str(&entry(dotted, key, &defaults));
    }
    s.push_str("\n## Removed keys\n\nA config that uses one of these fails with this message.\n\n");
    for (k, why) in REMOVED {
        s.push_str(&format!("- `{k}`: {why}\n"));
    }
    s
}

/// One key or section of the reference (`KEY` dotted, e.g. `structure.couplings` or
/// `structure`); the whole reference without a key.
pub fn explain(key: Option<&str>) -> Result<String> {
    let Some(key) = key else {
        return Ok(reference());
    };
    let defaults = defaults();
    let all = flatten("", TrainConfig::KEYS);
    if let Some(why) = super::keys::removed(key) {
        return Ok(format!("`{key}` is no longer a key: {why}\n"));
    }
    let Some((_, found)) = all.iter().find(|(d, _)| d == key) else {
        return Err(TrainError::Config {
            origin: "--explain".into(),
            message: format!("no config key `{key}`{}", nearby(key, &all)),
        });
    };
    let mut s = entry(key, found, &defaults);
    if let KeyKind::Section(inner) = found.kind {
        s.push('\n');
        for (dotted, k) in flatten(key, inner) {
            s.push_str(&entry(&dotted, k, &defaults));
        }
    }
    Ok(s)
}

/// "; did you mean ..." with the keys whose last part contains the last part of `key` (or
/// the other way round), else the keys of its section.
fn nearby(key: &str, all: &[(String, &Key)]) -> String {
    let last = key.rsplit('.').next().unwrap_or(key);
    let tail = |d: &str| d.rsplit('.').next().unwrap_or(d).to_string();
    let mut near: Vec<&str> = all
        .iter()
        .map(|(d, _)| d.as_str())
        .filter(|d| !last.is_empty() && (tail(d).contains(last) || last.contains(&tail(d))))
        .collect();
    if near.is_empty() {
        let section = key.rsplit_once('.').map_or("", |(s, _)| s);
        near = all
            .iter()
            .map(|(d, _)| d.as_str())
            .filter(|d| {
                !section.is_empty() && d.rsplit_once('.').is_some_and(|(s, _)| s == section)
            })
            .collect();
    }
    if near.is_empty() {
        "; `unioma train --explain` lists every key".into()
    } else {
        format!("; did you mean {}?", near.join(", "))
    }
}

/// Every dotted value key of the config (sections expanded), in declaration order.
pub fn all_keys() -> Vec<String> {
    flatten("", TrainConfig::KEYS)
        .into_iter()
        .filter(|(_, k): &(String, &Key)| matches!(k.kind, KeyKind::Value { .. }))
        .map(|(d, _)| d)
        .collect()
}
