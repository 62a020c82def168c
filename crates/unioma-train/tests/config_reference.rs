//! `docs/config.md` is the reference printed from the config's declarations: a key added,
//! removed or re-documented in the code without regenerating the page fails here.

use std::path::PathBuf;

#[test]
fn docs_config_md_is_the_printed_reference() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/config.md");
    let printed = unioma_train::config::reference();
    if std::env::var_os("UNIOMA_WRITE_CONFIG_REFERENCE").is_some() {
        std::fs::write(&path, &printed).unwrap();
    }
    let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        on_disk == printed,
        "docs/config.md differs from the reference the code prints; regenerate it with\n  \
         cargo run --release -p unioma-cli -- train --explain > docs/config.md\n\
         first differing line: {:?}",
        on_disk
            .lines()
            .zip(printed.lines())
            .find(|(a, b)| a != b)
            .map(|(a, b)| format!("file: {a:?} / printed: {b:?}"))
            .unwrap_or_else(|| "(one is a prefix of the other)".into())
    );
}
