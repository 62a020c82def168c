//! A checksummed envelope for files the project writes and later trusts (checkpoints, cached
//! models): a fixed 24-byte header, then the payload.
//!
//! | bytes  | field                                                           |
//! |--------|-----------------------------------------------------------------|
//! | 0..8   | magic, chosen per file kind                                     |
//! | 8..12  | format version, `u32` little endian                             |
//! | 12..20 | payload length, `u64` little endian                             |
//! | 20..24 | CRC-32 (IEEE) of bytes 0..20 followed by the payload, `u32` LE  |
//! | 24..   | payload                                                         |
//!
//! Opening checks, in this order, that the file is at least a header long, the magic, that the
//! declared length is exactly what follows the header, the checksum, then the version. CRC-32
//! detects every error burst of up to 32 bits, so every single flipped byte and every
//! truncation or extension is refused; it guards against damage, not against a deliberate
//! forger (who could recompute it).
//!
//! ```
//! use unioma_io::envelope::{open, seal};
//! let bytes = seal(b"UNIOMAEX", 3, b"payload");
//! let (version, payload) = open("x.bin".as_ref(), &bytes, b"UNIOMAEX", &[3]).unwrap();
//! assert_eq!((version, payload), (3, &b"payload"[..]));
//! let mut bad = bytes.clone();
//! bad[30] ^= 1;
//! assert!(open("x.bin".as_ref(), &bad, b"UNIOMAEX", &[3]).is_err());
//! ```

use std::path::Path;

use crate::error::{IoError, Result};

/// Bytes before the payload.
pub const HEADER_BYTES: usize = 24;

fn checksum(head: &[u8], payload: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(head);
    h.update(payload);
    h.finalize()
}

/// The file bytes of `payload` under `magic` and `version`.
pub fn seal(magic: &[u8; 8], version: u32, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_BYTES + payload.len());
    out.extend_from_slice(magic);
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    let crc = checksum(&out, payload);
    out.extend_from_slice(&crc.to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// Checks `bytes` (read from `path`, named in errors) and returns the version and payload.
/// `versions` lists the versions the reader understands.
pub fn open<'a>(
    path: &Path,
    bytes: &'a [u8],
    magic: &[u8; 8],
    versions: &[u32],
) -> Result<(u32, &'a [u8])> {
    let bad = |reason: String| IoError::Envelope {
        path: path.to_path_buf(),
        reason,
    };
    if bytes.len() < HEADER_BYTES {
        return Err(bad(format!(
            "truncated: {} bytes, shorter than the {HEADER_BYTES}-byte header",
            bytes.len()
        )));
    }
    if &bytes[..8] != magic {
        return Err(bad(format!(
            "not a {} file (magic {:?}, expected {:?})",
            String::from_utf8_lossy(magic),
            String::from_utf8_lossy(&bytes[..8]),
            String::from_utf8_lossy(magic)
        )));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    let len = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
    let stored = u32::from_le_bytes(bytes[20..24].try_into().expect("4 bytes"));
    let payload = &bytes[HEADER_BYTES..];
    if len != payload.len() as u64 {
        return Err(bad(format!(
            "the header declares a {len}-byte payload but {} bytes follow it (truncated or damaged)",
            payload.len()
        )));
    }
    let crc = checksum(&bytes[..20], payload);
    if crc != stored {
        return Err(bad(format!(
            "checksum mismatch (stored {stored:08x}, computed {crc:08x}): the file is damaged"
        )));
    }
    if !versions.contains(&version) {
        return Err(bad(format!(
            "format version {version}, this build reads {versions:?}"
        )));
    }
    Ok((version, payload))
}

/// Writes `payload` sealed, atomically.
pub fn write_sealed(path: &Path, magic: &[u8; 8], version: u32, payload: &[u8]) -> Result<()> {
    crate::write_atomic(path, &seal(magic, version, payload))
}

/// Reads and opens a sealed file (its length checked against the budget before reading).
pub fn read_sealed(path: &Path, magic: &[u8; 8], versions: &[u32]) -> Result<(u32, Vec<u8>)> {
    let bytes = crate::read_bounded(path)?;
    let (v, payload) = open(path, &bytes, magic, versions)?;
    Ok((v, payload.to_vec()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const M: &[u8; 8] = b"UNIOMATS";

    #[test]
    fn every_byte_flip_and_truncation_is_refused() {
        let bytes = seal(M, 1, b"a small payload of some bytes");
        let p = Path::new("t.bin");
        let mut refused = 0;
        for k in 0..bytes.len() {
            for bit in 0..8 {
                let mut b = bytes.clone();
                b[k] ^= 1 << bit;
                assert!(open(p, &b, M, &[1]).is_err(), "flip of bit {bit} at {k}");
                refused += 1;
            }
        }
        for cut in 0..bytes.len() {
            let e = open(p, &bytes[..cut], M, &[1]).unwrap_err();
            assert!(e.to_string().contains("t.bin"));
            refused += 1;
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(open(p, &longer, M, &[1]).is_err());
        assert_eq!(refused, bytes.len() * 9);
        println!(
            "corruption sweep: envelope ({} bytes): {refused} corruptions (every bit flip, every truncation), {refused} refused",
            bytes.len()
        );
    }

    #[test]
    fn errors_say_what_failed() {
        let p = Path::new("c.bin");
        let bytes = seal(M, 2, b"xyz");
        let msg = |b: &[u8]| open(p, b, M, &[2]).unwrap_err().to_string();
        assert!(msg(&bytes[..10]).contains("truncated"));
        let mut m = bytes.clone();
        m[0] = b'X';
        assert!(msg(&m).contains("magic"));
        let mut c = bytes.clone();
        c[HEADER_BYTES] ^= 0xff;
        assert!(msg(&c).contains("checksum"));
        assert!(open(p, &bytes, M, &[1])
            .unwrap_err()
            .to_string()
            .contains("version 2"));
    }

    #[test]
    fn round_trips_through_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.bin");
        write_sealed(&p, M, 7, b"hello").unwrap();
        assert_eq!(read_sealed(&p, M, &[7]).unwrap(), (7, b"hello".to_vec()));
    }

    proptest! {
        #[test]
        fn round_trip(payload in proptest::collection::vec(any::<u8>(), 0..512), v in any::<u32>()) {
            let b = seal(M, v, &payload);
            let (v2, p2) = open(Path::new("x"), &b, M, &[v]).unwrap();
            prop_assert_eq!(v2, v);
            prop_assert_eq!(p2, &payload[..]);
        }

        #[test]
        fn any_corruption_is_refused(payload in proptest::collection::vec(any::<u8>(), 1..256),
                                     at in any::<prop::sample::Index>(), x in 1u8..=255) {
            let mut b = seal(M, 1, &payload);
            let k = at.index(b.len());
            b[k] ^= x;
            prop_assert!(open(Path::new("x"), &b, M, &[1]).is_err());
        }
    }
}
