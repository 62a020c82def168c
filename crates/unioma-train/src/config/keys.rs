//! The config's keys as data: each section is declared once ([`section!`]), its fields with
//! their doc comments and defaults, and the same declaration gives the struct, its `Default`,
//! and the key list that the reference (`unioma train --explain`, `docs/config.md`) and the
//! error messages are made from. Keys that were renamed or removed are listed in [`REMOVED`],
//! so a config that still uses one fails with the replacement.

use std::path::PathBuf;

/// One key of a section, as the reference shows it.
#[derive(Debug, Clone, Copy)]
pub struct Key {
    /// The field's name in its section.
    pub name: &'static str,
    /// The field's doc comment, one string per line.
    pub doc: &'static [&'static str],
    /// What the key holds.
    pub kind: KeyKind,
}

/// What a key holds: a value (with its spellings, where it is a choice) or a section.
#[derive(Debug, Clone, Copy)]
pub enum KeyKind {
    /// A value of the type named; `choices` lists the spellings of a choice and their meaning.
    Value {
        /// The TOML type, for the reference.
        ty: &'static str,
        /// `(spelling, meaning)` of each choice; empty for plain values.
        choices: &'static [(&'static str, &'static str)],
    },
    /// A nested section with its own keys.
    Section(&'static [Key]),
}

/// A Rust type a config key can hold, with how the reference describes it.
pub trait KeyType {
    /// What the key holds.
    const KIND: KeyKind;
}

macro_rules! plain_key_type {
    ($($t:ty => $name:literal),* $(,)?) => {
        $(impl KeyType for $t {
            const KIND: KeyKind = KeyKind::Value { ty: $name, choices: &[] };
        })*
    };
}

plain_key_type!(
    usize => "integer",
    u64 => "integer",
    f64 => "float",
    bool => "boolean",
    String => "string",
    Vec<String> => "array of strings",
    Option<String> => "string",
    Option<PathBuf> => "path",
);

/// Declares a config section: the struct (serde, `deny_unknown_fields` unless `open`), its
/// `Default` from the `= default` of each field, and `KEYS` from the fields and their docs.
/// Fields after `extra` belong to the struct but not to its keys (CoMM-style sections that
/// objectives read themselves).
macro_rules! section {
    (
        $(#[doc = $sdoc:literal])*
        $(#[serde($($cattr:tt)*)])?
        pub struct $name:ident {
            $(
                $(#[doc = $doc:literal])*
                $(#[serde($($fattr:tt)*)])?
                pub $field:ident : $ty:ty = $default:expr,
            )*
        }
        $(extra {
            $(
                $(#[doc = $xdoc:literal])*
                $(#[serde($($xattr:tt)*)])?
                pub $xfield:ident : $xty:ty = $xdefault:expr,
            )*
        })?
    ) => {
        $(#[doc = $sdoc])*
        #[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
        $(#[serde($($cattr)*)])?
        pub struct $name {
            $(
                $(#[doc = $doc])*
                $(#[serde($($fattr)*)])?
                pub $field: $ty,
            )*
            $($(
                $(#[doc = $xdoc])*
                $(#[serde($($xattr)*)])?
                pub $xfield: $xty,
            )*)?
        }

        impl Default for $name {
            fn default() -> Self {
                $name {
                    $($field: $default,)*
                    $($($xfield: $xdefault,)*)?
                }
            }
        }

        impl $name {
            /// The section's keys with their docs, in declaration order.
            pub const KEYS: &'static [$crate::config::keys::Key] = &[$(
                $crate::config::keys::Key {
                    name: stringify!($field),
                    doc: &[$($doc),*],
                    kind: <$ty as $crate::config::keys::KeyType>::KIND,
                },
            )*];
        }

        impl $crate::config::keys::KeyType for $name {
            const KIND: $crate::config::keys::KeyKind =
                $crate::config::keys::KeyKind::Section($name::KEYS);
        }
    };
}

/// Declares a choice: a unit enum with its config spellings, each variant's doc as its
/// meaning in the reference.
macro_rules! choice {
    (
        $(#[doc = $edoc:literal])*
        pub enum $name:ident {
            $(
                $(#[doc = $vdoc:literal])*
                $variant:ident = $spelling:literal,
            )*
        }
    ) => {
        $(#[doc = $edoc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
        pub enum $name {
            $(
                $(#[doc = $vdoc])*
                #[serde(rename = $spelling)]
                $variant,
            )*
        }

        impl $name {
            /// The config spelling.
            pub fn name(self) -> &'static str {
                match self {
                    $($name::$variant => $spelling,)*
                }
            }
        }

        impl $crate::config::keys::KeyType for $name {
            const KIND: $crate::config::keys::KeyKind = $crate::config::keys::KeyKind::Value {
                ty: "string",
                choices: &[$(($spelling, concat!($($vdoc),*)),)*],
            };
        }
    };
}

/// Keys that no longer exist, with what to write instead. Checked before anything else, so a
/// config written for an older unioma fails with the replacement rather than "unknown field".
pub const REMOVED: &[(&str, &str)] = &[
    (
        "data.source",
        "replaced by `data.dir = \"PATH\"` (a dataset folder); leave `data.dir` out for the built-in pushing data",
    ),
    ("data.samples", "moved to `data.builtin.samples`"),
    ("data.widen", "moved to `data.builtin.widen`"),
    (
        "structure.coupling_start",
        "the start of solved couplings is part of the choice now: `structure.couplings = \"solved\"` starts from the pairing of samples, `structure.couplings = { solved = { start = \"product\" } }` from p qᵀ",
    ),
    (
        "structure.barycenter_start",
        "removed: a solved barycenter starts from the pairing of samples (the `product` start and the tables made with it are in the git history, see RESULTS.md)",
    ),
];

/// The message for a removed key `dotted`, if it is one.
pub fn removed(dotted: &str) -> Option<&'static str> {
    REMOVED
        .iter()
        .find(|(k, _)| *k == dotted)
        .map(|(_, why)| *why)
}

/// Every dotted key under `keys`, with its entry: a section's values first, then its nested
/// sections (each heading followed by its own keys), as the reference lists them.
pub fn flatten(prefix: &str, keys: &'static [Key]) -> Vec<(String, &'static Key)> {
    let dotted = |k: &Key| {
        if prefix.is_empty() {
            k.name.to_string()
        } else {
            format!("{prefix}.{}", k.name)
        }
    };
    let mut out: Vec<(String, &'static Key)> = keys
        .iter()
        .filter(|k| matches!(k.kind, KeyKind::Value { .. }))
        .map(|k| (dotted(k), k))
        .collect();
    for k in keys {
        if let KeyKind::Section(inner) = k.kind {
            let d = dotted(k);
            out.push((d.clone(), k));
            out.extend(flatten(&d, inner));
        }
    }
    out
}

/// The doc comment of a key as one paragraph.
fn paragraph(doc: &[&str]) -> String {
    doc.iter()
        .map(|l| l.trim())
        .collect::<Vec<_>>()
        .join(" ")
        .trim()
        .to_string()
}

/// The TOML spelling of `value` for the reference.
fn spelled(value: Option<&toml::Value>) -> String {
    match value {
        None => "unset".into(),
        Some(toml::Value::String(s)) => format!("\"{s}\""),
        Some(toml::Value::Table(t)) if t.is_empty() => "{}".into(),
        Some(v) => {
            let s = v.to_string();
            if s.len() > 60 {
                "see below".into()
            } else {
                s
            }
        }
    }
}

/// The value at a dotted key of a table.
fn lookup<'a>(root: &'a toml::Table, dotted: &str) -> Option<&'a toml::Value> {
    let mut parts = dotted.split('.');
    let mut v = root.get(parts.next()?)?;
    for p in parts {
        v = v.as_table()?.get(p)?;
    }
    Some(v)
}

/// One key's entry of the reference, in Markdown.
pub fn entry(dotted: &str, key: &Key, defaults: &toml::Table) -> String {
    let mut s = String::new();
    match key.kind {
        KeyKind::Section(_) => {
            s.push_str(&format!("### `[{dotted}]`\n\n{}\n\n", paragraph(key.doc)));
        }
        KeyKind::Value { ty, choices } => {
            s.push_str(&format!(
                "- **`{dotted}`** ({ty}, default `{}`): {}\n",
                spelled(lookup(defaults, dotted)),
                paragraph(key.doc)
            ));
            for (spelling, meaning) in choices {
                s.push_str(&format!("  - `{spelling}`: {}\n", paragraph(&[meaning])));
            }
        }
    }
    s
}
