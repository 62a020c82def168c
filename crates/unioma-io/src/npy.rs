//! Checks of `.npy` headers before any reader allocates: the magic and version, a header
//! length within the file, a readable `descr`/`fortran_order`/`shape` dict, and a declared data
//! size that the file really holds and that fits the memory budget (8 bytes per element are
//! counted, as the project's readers widen to `f64`/`i64`).
//!
//! ```
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("huge.npy");
//! // A 128-byte file whose header declares a (10^6, 10^6) float64 array.
//! let mut h = b"{'descr': '<f8', 'fortran_order': False, 'shape': (1000000, 1000000), }".to_vec();
//! while !(10 + h.len() + 1).is_multiple_of(64) { h.push(b' '); }
//! h.push(b'\n');
//! let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
//! bytes.extend_from_slice(&(h.len() as u16).to_le_bytes());
//! bytes.extend_from_slice(&h);
//! std::fs::write(&path, &bytes).unwrap();
//! let e = unioma_io::npy::check_npy(&path).unwrap_err();
//! assert!(e.to_string().contains("only 0 bytes"), "{e}");
//! ```

use std::io::Read;
use std::path::Path;

use crate::error::{IoError, Result};

/// The `.npy` magic string.
pub const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// Longest header accepted (numpy itself refuses headers over 10 000 bytes by default).
pub const MAX_HEADER_BYTES: usize = 1 << 20;

/// What an `.npy` header declares.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NpyHeader {
    /// The dtype string, e.g. `<f8`.
    pub descr: String,
    /// Column-major data.
    pub fortran_order: bool,
    /// The shape.
    pub shape: Vec<usize>,
    /// Bytes per element.
    pub elem_bytes: usize,
    /// Offset of the data in the file.
    pub data_offset: u64,
}

impl NpyHeader {
    /// Elements declared (saturating).
    pub fn elements(&self) -> u128 {
        crate::budget::array_bytes(&self.shape, 1)
    }
}

/// Parses the value of `key` in a Python dict literal: the text after `'key':`.
fn value_of<'a>(dict: &'a str, key: &str) -> Option<&'a str> {
    for quote in ['\'', '"'] {
        let pat = format!("{quote}{key}{quote}");
        if let Some(at) = dict.find(&pat) {
            let rest = dict[at + pat.len()..].trim_start();
            return rest.strip_prefix(':').map(str::trim_start);
        }
    }
    None
}

/// Parses a header dict (the text between the length field and the data).
pub fn parse_header_dict(text: &str) -> std::result::Result<(String, bool, Vec<usize>), String> {
    let t = text.trim();
    if !(t.starts_with('{') && t.ends_with('}')) {
        return Err("the header is not a dict literal".into());
    }
    let descr_v = value_of(t, "descr").ok_or("the header has no 'descr'")?;
    let q = descr_v
        .chars()
        .next()
        .filter(|c| *c == '\'' || *c == '"')
        .ok_or("'descr' is not a plain dtype string (structured arrays are not supported)")?;
    let end = descr_v[1..]
        .find(q)
        .ok_or("'descr' is an unterminated string")?;
    let descr = descr_v[1..1 + end].to_string();
    let fo = value_of(t, "fortran_order").ok_or("the header has no 'fortran_order'")?;
    let fortran = if fo.starts_with("True") {
        true
    } else if fo.starts_with("False") {
        false
    } else {
        return Err("'fortran_order' is neither True nor False".into());
    };
    let sh = value_of(t, "shape").ok_or("the header has no 'shape'")?;
    let inner = sh
        .strip_prefix('(')
        .and_then(|s| s.find(')').map(|e| &s[..e]))
        .ok_or("'shape' is not a tuple")?;
    let mut shape = Vec::new();
    for part in inner.split(',') {
        let p = part.trim().trim_end_matches('L');
        if p.is_empty() {
            continue;
        }
        shape.push(
            p.parse::<usize>()
                .map_err(|_| format!("'shape' has the entry {p:?}, not a size"))?,
        );
    }
    Ok((descr, fortran, shape))
}

/// Bytes per element of a dtype string (`<f8` -> 8), if it is a simple numeric one.
fn elem_bytes(descr: &str) -> Option<usize> {
    let body = descr.trim_start_matches(['<', '>', '|', '=']);
    let kind = body.chars().next()?;
    if !"fiucb".contains(kind) {
        return None;
    }
    body[1..]
        .parse::<usize>()
        .ok()
        .filter(|&b| (1..=16).contains(&b))
}

/// Checks the `.npy` file at `path` against its real length and `budget`; returns the header.
pub fn check_npy_with(budget: u64, path: &Path) -> Result<NpyHeader> {
    let bad = |reason: String| IoError::Npy {
        path: path.to_path_buf(),
        reason,
    };
    let mut f = std::fs::File::open(path).map_err(|e| IoError::io(path, "open", e))?;
    let len = f
        .metadata()
        .map_err(|e| IoError::io(path, "inspect", e))?
        .len();
    let mut pre = [0u8; 8];
    f.read_exact(&mut pre).map_err(|_| {
        bad(format!(
            "not a .npy file: {len} bytes, too short for the magic"
        ))
    })?;
    if &pre[..6] != MAGIC {
        return Err(bad("not a .npy file (bad magic string)".into()));
    }
    let (header_len, prefix) = match pre[6] {
        1 => {
            let mut b = [0u8; 2];
            f.read_exact(&mut b)
                .map_err(|_| bad("truncated in the header length".into()))?;
            (u16::from_le_bytes(b) as u64, 10u64)
        }
        2 | 3 => {
            let mut b = [0u8; 4];
            f.read_exact(&mut b)
                .map_err(|_| bad("truncated in the header length".into()))?;
            (u32::from_le_bytes(b) as u64, 12u64)
        }
        v => {
            return Err(bad(format!(
                ".npy format version {v}.{} is not supported",
                pre[7]
            )))
        }
    };
    if header_len > len.saturating_sub(prefix) {
        return Err(bad(format!(
            "the header declares {header_len} bytes but the file has {} after the prefix (truncated)",
            len.saturating_sub(prefix)
        )));
    }
    if header_len as usize > MAX_HEADER_BYTES {
        return Err(bad(format!(
            "a {header_len}-byte header is longer than the {MAX_HEADER_BYTES} accepted"
        )));
    }
    let mut h = vec![0u8; header_len as usize];
    f.read_exact(&mut h)
        .map_err(|e| IoError::io(path, "read the header of", e))?;
    let text = std::str::from_utf8(&h).map_err(|_| bad("the header is not text".into()))?;
    let (descr, fortran_order, shape) =
        parse_header_dict(text).map_err(|r| bad(format!("unreadable header: {r}")))?;
    let elem =
        elem_bytes(&descr).ok_or_else(|| bad(format!("dtype {descr:?} is not a numeric dtype")))?;
    let data_offset = prefix + header_len;
    let declared = crate::budget::array_bytes(&shape, elem);
    let available = (len - data_offset) as u128;
    if declared > available {
        return Err(bad(format!(
            "the header declares shape {shape:?} of {descr}, {}, but the file holds only {available} bytes of data",
            crate::budget::human(declared)
        )));
    }
    crate::budget::check_elements_with(
        budget,
        format!("{} (shape {shape:?})", path.display()),
        &shape,
        8.max(elem),
    )?;
    Ok(NpyHeader {
        descr,
        fortran_order,
        shape,
        elem_bytes: elem,
        data_offset,
    })
}

/// [`check_npy_with`] against the budget in force.
pub fn check_npy(path: &Path) -> Result<NpyHeader> {
    check_npy_with(crate::budget::budget()?, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(header: &str, data: &[u8]) -> Vec<u8> {
        let mut h = header.as_bytes().to_vec();
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(b' ');
        }
        h.push(b'\n');
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&[1, 0]);
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(&h);
        b.extend_from_slice(data);
        b
    }

    fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }

    #[test]
    fn a_good_header_is_read() {
        let d = tempfile::tempdir().unwrap();
        let p = write(
            d.path(),
            "a.npy",
            &npy(
                "{'descr': '<f4', 'fortran_order': True, 'shape': (2, 3), }",
                &[0; 24],
            ),
        );
        let h = check_npy(&p).unwrap();
        assert_eq!(h.shape, vec![2, 3]);
        assert!(h.fortran_order);
        assert_eq!(h.elem_bytes, 4);
        assert_eq!(h.data_offset, 128);
        let s = write(
            d.path(),
            "s.npy",
            &npy(
                "{'descr': '<i8', 'fortran_order': False, 'shape': (), }",
                &[0; 8],
            ),
        );
        assert_eq!(check_npy(&s).unwrap().shape, Vec::<usize>::new());
        let one = write(
            d.path(),
            "o.npy",
            &npy(
                "{'descr': '<f8', 'fortran_order': False, 'shape': (3,), }",
                &[0; 24],
            ),
        );
        assert_eq!(check_npy(&one).unwrap().shape, vec![3]);
    }

    #[test]
    fn absurd_and_short_shapes_are_refused_quickly() {
        let d = tempfile::tempdir().unwrap();
        let t = std::time::Instant::now();
        for (name, header, data) in [
            ("huge", "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000, 1000000), }", 0),
            ("overflow", "{'descr': '<f8', 'fortran_order': False, 'shape': (18446744073709551615, 18446744073709551615), }", 0),
            ("short", "{'descr': '<f8', 'fortran_order': False, 'shape': (4, 4), }", 64),
        ] {
            let p = write(d.path(), &format!("{name}.npy"), &npy(header, &vec![0; data]));
            let e = check_npy(&p).unwrap_err();
            assert!(e.to_string().contains("holds only"), "{name}: {e}");
        }
        assert!(t.elapsed().as_secs_f64() < 1.0);
    }

    #[test]
    fn the_budget_is_enforced_for_data_the_file_holds() {
        let d = tempfile::tempdir().unwrap();
        let p = write(
            d.path(),
            "b.npy",
            &npy(
                "{'descr': '<f8', 'fortran_order': False, 'shape': (10, 10), }",
                &[0; 800],
            ),
        );
        check_npy_with(800, &p).unwrap();
        let e = check_npy_with(799, &p).unwrap_err();
        assert!(matches!(e, IoError::Budget { .. }), "{e}");
    }

    #[test]
    fn malformed_headers_are_typed_errors() {
        let d = tempfile::tempdir().unwrap();
        let mut cases: Vec<(&str, Vec<u8>)> = vec![
            ("empty", vec![]),
            ("magic", b"\x93NUMPZ\x01\x00\x10\x00".to_vec()),
            ("version", b"\x93NUMPY\x09\x00\x10\x00".to_vec()),
            ("hlen", b"\x93NUMPY\x01\x00\xff\xff{}".to_vec()),
            ("v2hlen", b"\x93NUMPY\x02\x00\xff\xff\xff\xff{}".to_vec()),
        ];
        for h in [
            "not a dict",
            "{'fortran_order': False, 'shape': (2,), }",
            "{'descr': [('a', '<f8')], 'fortran_order': False, 'shape': (2,), }",
            "{'descr': '<f8', 'fortran_order': Maybe, 'shape': (2,), }",
            "{'descr': '<f8', 'fortran_order': False, 'shape': [2], }",
            "{'descr': '<f8', 'fortran_order': False, 'shape': (-2,), }",
            "{'descr': '|O', 'fortran_order': False, 'shape': (2,), }",
        ] {
            cases.push(("dict", npy(h, &[0; 16])));
        }
        for (k, (name, bytes)) in cases.iter().enumerate() {
            let p = write(d.path(), &format!("{k}.npy"), bytes);
            let e = check_npy(&p).unwrap_err();
            assert!(matches!(e, IoError::Npy { .. }), "{name}: {e}");
            assert!(e.to_string().contains(&format!("{k}.npy")), "{name}: {e}");
        }
    }
}
