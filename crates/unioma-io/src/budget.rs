//! The memory budget: the most bytes one allocation asked for by a file header, a size option
//! or a file's length may take. Readers check the size a header declares (and the file's real
//! length) against it *before* allocating, so a 192-byte file declaring a `(10^6, 10^6)` array
//! is refused at once instead of aborting the process.
//!
//! The budget is [`DEFAULT_BUDGET_BYTES`] (8 GiB) unless the environment variable
//! [`ENV_VAR`] (`UNIOMA_MEMORY_BUDGET`) or the CLI's `--memory-budget` (which calls
//! [`set_budget`]) says otherwise: a number of bytes with an optional binary suffix `K`, `M`,
//! `G`, `T` (`KiB`, ... and lower case accepted), e.g. `UNIOMA_MEMORY_BUDGET=32G`.
//!
//! ```
//! use unioma_io::budget::{check_elements_with, parse_bytes};
//! assert_eq!(parse_bytes("2G").unwrap(), 2 << 30);
//! // A (10^6, 10^6) float64 array is 8 TB: refused by an 8 GiB budget.
//! assert!(check_elements_with(8 << 30, "C1.npy", &[1_000_000, 1_000_000], 8).is_err());
//! assert_eq!(check_elements_with(8 << 30, "C1.npy", &[100, 100], 8).unwrap(), 80_000);
//! ```

use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{IoError, Result};

/// The budget when nothing overrides it: 8 GiB.
pub const DEFAULT_BUDGET_BYTES: u64 = 8 << 30;

/// The environment variable that overrides the default.
pub const ENV_VAR: &str = crate::error::BUDGET_ENV_VAR;

pub use crate::error::human;

/// A process-wide override (0: none), set by [`set_budget`].
static OVERRIDE: AtomicU64 = AtomicU64::new(0);

/// Sets the budget for this process (the CLI's `--memory-budget`); it wins over [`ENV_VAR`].
pub fn set_budget(bytes: u64) {
    OVERRIDE.store(bytes.max(1), Ordering::Relaxed);
}

/// Parses `8G`, `512MiB`, `1000000`, ... into bytes (binary multiples).
pub fn parse_bytes(s: &str) -> Result<u64> {
    let bad = |reason: &str| IoError::BudgetSpec {
        value: s.to_string(),
        reason: reason.to_string(),
    };
    let t = s.trim();
    let split = t.find(|c: char| !c.is_ascii_digit()).unwrap_or(t.len());
    let (digits, suffix) = t.split_at(split);
    if digits.is_empty() {
        return Err(bad("expected a number of bytes, e.g. 8G or 500000000"));
    }
    let n: u64 = digits
        .parse()
        .map_err(|_| bad("the number does not fit in 64 bits"))?;
    let shift = match suffix.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 0,
        "k" | "kb" | "kib" => 10,
        "m" | "mb" | "mib" => 20,
        "g" | "gb" | "gib" => 30,
        "t" | "tb" | "tib" => 40,
        _ => return Err(bad("unknown suffix; use K, M, G or T")),
    };
    let bytes = n
        .checked_mul(1u64 << shift)
        .ok_or_else(|| bad("does not fit in 64 bits"))?;
    if bytes == 0 {
        return Err(bad("must be at least 1 byte"));
    }
    Ok(bytes)
}

/// The budget in force: [`set_budget`], else [`ENV_VAR`], else [`DEFAULT_BUDGET_BYTES`]. A
/// malformed environment value is an error, not silently the default.
pub fn budget() -> Result<u64> {
    let o = OVERRIDE.load(Ordering::Relaxed);
    if o > 0 {
        return Ok(o);
    }
    match std::env::var(ENV_VAR) {
        Ok(v) => parse_bytes(&v),
        Err(std::env::VarError::NotPresent) => Ok(DEFAULT_BUDGET_BYTES),
        Err(std::env::VarError::NotUnicode(v)) => Err(IoError::BudgetSpec {
            value: v.to_string_lossy().into_owned(),
            reason: "not valid UTF-8".into(),
        }),
    }
}

/// Refuses `bytes` for `what` when they exceed `budget`.
pub fn check_with(budget: u64, what: impl Into<String>, bytes: u128) -> Result<()> {
    if bytes > budget as u128 {
        return Err(IoError::Budget {
            what: what.into(),
            bytes,
            budget: budget as u128,
        });
    }
    Ok(())
}

/// [`check_with`] against the budget in force.
pub fn check(what: impl Into<String>, bytes: u128) -> Result<()> {
    check_with(budget()?, what, bytes)
}

/// Bytes of an array of `dims` with `elem_bytes` per element, without overflow (saturating at
/// `u128::MAX`, which no budget allows).
pub fn array_bytes(dims: &[usize], elem_bytes: usize) -> u128 {
    dims.iter()
        .try_fold(elem_bytes as u128, |acc, &d| acc.checked_mul(d as u128))
        .unwrap_or(u128::MAX)
}

/// Checks an array of `dims` x `elem_bytes` against `budget`; returns its bytes.
pub fn check_elements_with(
    budget: u64,
    what: impl Into<String>,
    dims: &[usize],
    elem_bytes: usize,
) -> Result<u128> {
    let bytes = array_bytes(dims, elem_bytes);
    check_with(budget, what, bytes)?;
    Ok(bytes)
}

/// [`check_elements_with`] against the budget in force.
pub fn check_elements(what: impl Into<String>, dims: &[usize], elem_bytes: usize) -> Result<u128> {
    check_elements_with(budget()?, what, dims, elem_bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_sizes_with_suffixes() {
        assert_eq!(parse_bytes("1024").unwrap(), 1024);
        assert_eq!(parse_bytes("4K").unwrap(), 4096);
        assert_eq!(parse_bytes("3 MiB").unwrap(), 3 << 20);
        assert_eq!(parse_bytes("8g").unwrap(), 8 << 30);
        assert_eq!(parse_bytes("1T").unwrap(), 1 << 40);
        for bad in [
            "",
            "G",
            "-1",
            "1.5G",
            "8X",
            "0",
            "99999999999999999999",
            "20000000000T",
        ] {
            let e = parse_bytes(bad).unwrap_err();
            assert!(matches!(e, IoError::BudgetSpec { .. }), "{bad}: {e}");
        }
    }

    #[test]
    fn refuses_above_the_budget_and_names_what() {
        check_with(1000, "x", 1000).unwrap();
        let e = check_with(1000, "barycenter --size 4000000000", 1001).unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("--size 4000000000") && s.contains(ENV_VAR),
            "{s}"
        );
    }

    #[test]
    fn overflowing_shapes_saturate_and_are_refused() {
        let dims = [usize::MAX, usize::MAX, 3];
        assert_eq!(array_bytes(&dims, 8), u128::MAX);
        assert!(check_elements_with(u64::MAX, "x", &dims, 8).is_err());
        assert_eq!(array_bytes(&[], 8), 8);
        assert_eq!(array_bytes(&[0, usize::MAX], 8), 0);
    }

    #[test]
    fn human_sizes() {
        assert_eq!(human(10), "10 B");
        assert!(human(8 << 30).starts_with("8.0 GiB"));
    }

    proptest! {
        #[test]
        fn array_bytes_is_the_exact_product(a in 0usize..1 << 20, b in 0usize..1 << 20, e in 1usize..16) {
            prop_assert_eq!(array_bytes(&[a, b], e), (a as u128) * (b as u128) * (e as u128));
        }
    }
}
