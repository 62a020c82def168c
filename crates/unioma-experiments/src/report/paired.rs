//! Paired tests: each method with the GW term against its base, paired by seed (the same seed
//! means the same data split, initial weights and few-label rows), mean difference and a
//! two-sided paired t-test.

use statrs::distribution::{ContinuousCDF, StudentsT};
use unioma_train::objectives::Registry;

use super::numbers::mean_std;

/// Two-sided paired t-test p-value of the differences `d` (NaN with fewer than 2 pairs; 1
/// when every difference is 0; NaN when every difference is the same other value: the t
/// statistic is undefined, and a p of 0 would claim certainty that two seeds, say, whose
/// scores moved by the same quantum do not give).
pub fn paired_p(d: &[f64]) -> f64 {
    if d.len() < 2 {
        return f64::NAN;
    }
    let (m, s) = mean_std(d);
    if s == 0.0 {
        return if m == 0.0 { 1.0 } else { f64::NAN };
    }
    let t = m / (s / (d.len() as f64).sqrt());
    let dist = StudentsT::new(0.0, 1.0, (d.len() - 1) as f64).expect("valid degrees of freedom");
    2.0 * (1.0 - dist.cdf(t.abs()))
}

/// The objective `method` names and whether it carries the GW term, by the built-in registry
/// (`unioma`, aliases, any case); an objective from outside it goes by its `+gw` suffix.
fn objective_of(method: &str) -> (String, bool) {
    match Registry::builtin().method(method) {
        Ok(m) => (m.entry.name.to_string(), m.gw),
        Err(_) => match method.strip_suffix("+gw") {
            Some(b) => (b.to_string(), true),
            None => (method.to_string(), false),
        },
    }
}

/// Whether `method` carries the GW term.
pub(crate) fn with_gw(method: &str) -> bool {
    objective_of(method).1
}

/// Each "+gw" method of `methods` with its base among them (`unioma` pairs with `pairwise`,
/// aliases with their objective), in `methods` order.
pub(crate) fn gw_pairs(methods: &[String]) -> Vec<(String, String)> {
    methods
        .iter()
        .filter_map(|m| {
            let (name, gw) = objective_of(m);
            if !gw {
                return None;
            }
            let base = methods
                .iter()
                .find(|b| objective_of(b) == (name.clone(), false))?;
            Some((m.clone(), base.clone()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paired_t_test_matches_a_hand_value() {
        // d = [1, 2, 3]: mean 2, sd 1, t = 2 sqrt(3) = 3.4641 with 2 dof; p = 0.0742.
        assert!((paired_p(&[1.0, 2.0, 3.0]) - 0.07418).abs() < 1e-4);
        assert!(paired_p(&[1.0]).is_nan());
        assert_eq!(paired_p(&[0.0, 0.0]), 1.0);
        assert!(paired_p(&[3.571, 3.571]).is_nan());
    }

    #[test]
    fn gw_methods_pair_with_their_base_by_the_registry_not_the_spelling() {
        let methods: Vec<String> = ["cmc", "unioma", "symile", "Symile+GW", "gram+gw", "otlc+gw"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let pairs = gw_pairs(&methods);
        let want = [("unioma", "cmc"), ("Symile+GW", "symile")];
        assert_eq!(
            pairs,
            want.map(|(a, b)| (a.to_string(), b.to_string())).to_vec()
        );
        assert!(with_gw("unioma") && with_gw("otlc+gw") && !with_gw("cmc"));
        // An objective from outside the registry goes by its spelling.
        let outside: Vec<String> = vec!["mine".into(), "mine+gw".into()];
        assert_eq!(gw_pairs(&outside), vec![("mine+gw".into(), "mine".into())]);
    }
}
