//! The one rule for names that become path components: modalities and targets (tensor names,
//! encoder files), datasets, methods, experiments, runs, splits. A valid name is one ordinary
//! file name, so `dir.join(name)` stays inside `dir`.
//!
//! A name is refused when it is empty, longer than [`MAX_NAME_BYTES`] bytes, `.` or `..`,
//! starts with `.` (hidden files, and every relative form of `..`), contains `/` or `\` (a
//! path, absolute or not, on any platform), or contains NUL or another control character.
//!
//! ```
//! use unioma_io::{validate_name, NameKind};
//! assert!(validate_name(NameKind::Modality, "image").is_ok());
//! assert!(validate_name(NameKind::Method, "pairwise+gw").is_ok());
//! let e = validate_name(NameKind::Dataset, "../../escaped").unwrap_err();
//! assert!(e.to_string().contains("dataset"));
//! ```

use crate::error::{IoError, Result};

/// Longest name accepted, in bytes (file systems allow 255; suffixes are added to some).
pub const MAX_NAME_BYTES: usize = 128;

/// What a name names; it appears in the error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NameKind {
    /// A modality (tensor name, encoder and TCK file names).
    Modality,
    /// A target (tensor name).
    Target,
    /// A split (`<split>.safetensors`).
    Split,
    /// A dataset (manifest name, experiment dataset folder).
    Dataset,
    /// A method (experiment method folder).
    Method,
    /// An experiment (default output folder).
    Experiment,
    /// A run folder.
    Run,
}

impl NameKind {
    /// The word used in errors.
    pub fn as_str(self) -> &'static str {
        match self {
            NameKind::Modality => "modality",
            NameKind::Target => "target",
            NameKind::Split => "split",
            NameKind::Dataset => "dataset",
            NameKind::Method => "method",
            NameKind::Experiment => "experiment",
            NameKind::Run => "run",
        }
    }
}

/// Why `name` is not a safe path component, if it is not.
pub fn name_problem(name: &str) -> Option<String> {
    if name.is_empty() {
        return Some("is empty".into());
    }
    if name.len() > MAX_NAME_BYTES {
        return Some(format!(
            "is {} bytes long; at most {MAX_NAME_BYTES} are allowed",
            name.len()
        ));
    }
    if name == "." || name == ".." {
        return Some("is a relative path, not a name".into());
    }
    if name.starts_with('.') {
        return Some("starts with '.'".into());
    }
    if let Some(c) = name.chars().find(|c| *c == '/' || *c == '\\') {
        return Some(format!(
            "contains '{c}': a name is one path component, not a path"
        ));
    }
    if let Some(c) = name.chars().find(|c| c.is_control()) {
        return Some(format!("contains the control character {:?}", c));
    }
    None
}

/// Checks `name` against the rule above; the error names its kind and the rule it breaks.
pub fn validate_name(kind: NameKind, name: &str) -> Result<()> {
    match name_problem(name) {
        None => Ok(()),
        Some(reason) => Err(IoError::Name {
            kind: kind.as_str(),
            name: name.to_string(),
            reason,
        }),
    }
}

/// Checks every name and that none occurs twice (the second occurrence is named).
pub fn validate_unique_names<'a>(
    kind: NameKind,
    names: impl IntoIterator<Item = &'a str>,
) -> Result<()> {
    let mut seen = std::collections::HashSet::new();
    for n in names {
        validate_name(kind, n)?;
        if !seen.insert(n) {
            return Err(IoError::Name {
                kind: kind.as_str(),
                name: n.to_string(),
                reason: "is given twice".into(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::path::{Component, Path};

    const HOSTILE: &[&str] = &[
        "",
        ".",
        "..",
        "../escaped",
        "../../../escaped",
        "a/../../b",
        "/etc/passwd",
        "/",
        "a/b",
        "a\\b",
        "..\\..\\x",
        "C:\\Windows",
        ".hidden",
        "...",
        "nul\0byte",
        "new\nline",
        "tab\there",
        "\u{7f}del",
        "\u{1b}[31m",
    ];

    #[test]
    fn hostile_names_are_refused_for_every_kind() {
        let long = "x".repeat(MAX_NAME_BYTES + 1);
        for kind in [
            NameKind::Modality,
            NameKind::Target,
            NameKind::Split,
            NameKind::Dataset,
            NameKind::Method,
            NameKind::Experiment,
            NameKind::Run,
        ] {
            for name in HOSTILE.iter().copied().chain([long.as_str()]) {
                let e = validate_name(kind, name).unwrap_err();
                assert!(e.to_string().contains(kind.as_str()), "{e}");
            }
        }
    }

    #[test]
    fn ordinary_names_pass() {
        for n in [
            "image",
            "force",
            "pairwise+gw",
            "seed-0",
            "push builtin",
            "vfd_7",
            "été",
            "a.b",
        ] {
            validate_name(NameKind::Dataset, n).unwrap();
        }
        validate_name(NameKind::Run, &"x".repeat(MAX_NAME_BYTES)).unwrap();
    }

    #[test]
    fn duplicates_are_refused() {
        validate_unique_names(NameKind::Method, ["a", "b"]).unwrap();
        let e = validate_unique_names(NameKind::Method, ["a", "b", "a"]).unwrap_err();
        assert!(e.to_string().contains("twice"), "{e}");
    }

    proptest! {
        /// Whatever string passes, joining it to a folder gives exactly one normal component
        /// below that folder: no name escapes.
        #[test]
        fn an_accepted_name_never_leaves_its_folder(name in any::<String>()) {
            if validate_name(NameKind::Dataset, &name).is_ok() {
                let p = Path::new("/base").join(&name);
                let comps: Vec<Component> = p.strip_prefix("/base").unwrap().components().collect();
                prop_assert_eq!(comps.len(), 1);
                prop_assert!(matches!(comps[0], Component::Normal(_)));
                prop_assert!(p.starts_with("/base"));
            }
        }

        #[test]
        fn names_from_path_characters_are_judged_consistently(name in "[./\\\\a\\x00]{0,6}") {
            let ok = validate_name(NameKind::Modality, &name).is_ok();
            let expect = !name.is_empty()
                && !name.starts_with('.')
                && !name.contains('/')
                && !name.contains('\\')
                && !name.contains('\0');
            prop_assert_eq!(ok, expect);
        }
    }
}
