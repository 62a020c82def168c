//! The few-label probes' subsamples: which train rows a probe fitted on 1 % or 10 % of the
//! labels sees.

use std::collections::BTreeMap;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The label fractions of the few-label probes: key in [`super::EvalReport::few_label`], fraction.
pub const FEW_LABEL_FRACTIONS: [(&str, f64); 2] = [("1%", 0.01), ("10%", 0.10)];

/// The fewest train rows (or pairs) a few-label probe is fitted on, whatever the fraction: a
/// handful, so that 1 % of a small split still gives the probe something to fit.
pub const FEW_LABEL_MIN_ROWS: usize = 8;

/// The seed of the few-label subsample at `fraction` for a run seeded `seed` (one subsample per
/// run and fraction, the same for every method of that seed, so "+gw − base" pairs compare
/// probes fitted on the same rows).
pub fn few_label_seed(seed: u64, fraction: f64) -> u64 {
    seed ^ 0xFE11_ABE1_0000_0000 ^ (fraction * 1e6).round() as u64
}

/// A seeded subsample of the rows `0..n` for a few-label probe: `ceil(fraction n)` rows, at
/// least [`FEW_LABEL_MIN_ROWS`] and one per class, at most `n`; sorted. With `classes` (one
/// label per row) it is stratified: each class keeps its share of the rows (rounded by largest
/// remainder) and at least one, so that no class present in train is lost to the subsample.
pub fn few_label_rows(n: usize, classes: Option<&[usize]>, fraction: f64, seed: u64) -> Vec<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let Some(classes) = classes else {
        let size = ((fraction * n as f64).ceil() as usize)
            .max(FEW_LABEL_MIN_ROWS)
            .min(n);
        let mut rows = rand::seq::index::sample(&mut rng, n, size).into_vec();
        rows.sort_unstable();
        return rows;
    };
    assert_eq!(classes.len(), n, "one class per row");
    let mut by_class: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (i, &c) in classes.iter().enumerate() {
        by_class.entry(c).or_default().push(i);
    }
    let size = ((fraction * n as f64).ceil() as usize)
        .max(FEW_LABEL_MIN_ROWS)
        .max(by_class.len())
        .min(n);
    // Proportional quotas, at least one per class, then moved by one row at a time to reach
    // `size` exactly: up where the quota is furthest below its share, down where furthest
    // above (ties to the lower class, for reproducibility).
    let ideal: Vec<f64> = by_class
        .values()
        .map(|r| size as f64 * r.len() as f64 / n as f64)
        .collect();
    let cap: Vec<usize> = by_class.values().map(Vec::len).collect();
    let mut quota: Vec<usize> = ideal
        .iter()
        .zip(&cap)
        .map(|(&x, &c)| (x.floor() as usize).clamp(1, c))
        .collect();
    let gap = |q: &[usize], k: usize| ideal[k] - q[k] as f64;
    while quota.iter().sum::<usize>() < size {
        let k = (0..quota.len())
            .filter(|&k| quota[k] < cap[k])
            .max_by(|&a, &b| gap(&quota, a).total_cmp(&gap(&quota, b)).then(b.cmp(&a)))
            .expect("size <= n leaves room");
        quota[k] += 1;
    }
    while quota.iter().sum::<usize>() > size {
        let k = (0..quota.len())
            .filter(|&k| quota[k] > 1)
            .min_by(|&a, &b| gap(&quota, a).total_cmp(&gap(&quota, b)).then(a.cmp(&b)))
            .expect("size >= classes leaves room");
        quota[k] -= 1;
    }
    let mut rows: Vec<usize> = by_class
        .values()
        .zip(&quota)
        .flat_map(|(r, &q)| {
            rand::seq::index::sample(&mut rng, r.len(), q)
                .into_iter()
                .map(|i| r[i])
                .collect::<Vec<_>>()
        })
        .collect();
    rows.sort_unstable();
    rows
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(rows: &[usize], labels: &[usize]) -> BTreeMap<usize, usize> {
        let mut c = BTreeMap::new();
        for &i in rows {
            *c.entry(labels[i]).or_insert(0) += 1;
        }
        c
    }

    #[test]
    fn few_label_rows_are_stratified_seeded_and_of_the_requested_size() {
        // 1000 rows in classes of 600, 300 and 100, interleaved.
        let labels: Vec<usize> = (0..1000)
            .map(|i| match i % 10 {
                0..=5 => 0,
                6..=8 => 1,
                _ => 2,
            })
            .collect();
        for (fraction, want) in [(0.10, [60, 30, 10]), (0.01, [6, 3, 1])] {
            let rows = few_label_rows(1000, Some(&labels), fraction, 7);
            assert_eq!(rows.len(), (fraction * 1000.0) as usize);
            assert!(rows.windows(2).all(|w| w[0] < w[1]), "sorted, no repeats");
            assert!(rows.iter().all(|&i| i < 1000));
            let c = counts(&rows, &labels);
            assert_eq!(c.values().copied().collect::<Vec<_>>(), want, "{fraction}");
            // Seeded: the same seed draws the same rows, another seed other rows of the same
            // class counts.
            assert_eq!(rows, few_label_rows(1000, Some(&labels), fraction, 7));
            let other = few_label_rows(1000, Some(&labels), fraction, 8);
            assert_ne!(rows, other);
            assert_eq!(counts(&other, &labels), c);
        }
        // A class of one row among 1000 keeps it at 1 %: 10 rows, every class present.
        let rare: Vec<usize> = (0..1000)
            .map(|i| match i {
                0 => 2,
                1..=4 => 1,
                _ => 0,
            })
            .collect();
        let rows = few_label_rows(1000, Some(&rare), 0.01, 3);
        assert_eq!(rows.len(), 10);
        assert_eq!(
            counts(&rows, &rare).into_iter().collect::<Vec<_>>(),
            [(0, 8), (1, 1), (2, 1)]
        );
        assert!(rows.contains(&0));
        // A small split keeps a handful of rows; a split smaller than that keeps all.
        assert_eq!(
            few_label_rows(50, Some(&labels[..50]), 0.01, 1).len(),
            FEW_LABEL_MIN_ROWS
        );
        assert_eq!(few_label_rows(5, None, 0.01, 1), (0..5).collect::<Vec<_>>());
        // Without classes: a plain seeded draw of ceil(fraction n) rows.
        let plain = few_label_rows(1000, None, 0.10, 7);
        assert_eq!(plain.len(), 100);
        assert_eq!(plain, few_label_rows(1000, None, 0.10, 7));
        assert_ne!(plain, few_label_rows(1000, None, 0.10, 8));
        // The run's seed gives each fraction its own draw, and each seed its own.
        assert_ne!(few_label_seed(0, 0.01), few_label_seed(0, 0.10));
        assert_ne!(few_label_seed(0, 0.01), few_label_seed(1, 0.01));
    }
}
