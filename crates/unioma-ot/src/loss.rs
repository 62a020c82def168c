//! The two element losses of GW and their separable form
//! `L(a, b) = f1(a) + f2(b) - h1(a) h2(b)` (Peyré et al. 2016, Prop. 1).

use crate::error::{OtError, Result};

/// Element loss between structure entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Loss {
    /// `(a - b)^2`.
    #[default]
    Square,
    /// `a log(a / b) - a + b`; needs `a >= 0` and `b > 0`.
    Kl,
}

impl Loss {
    /// `f1(a)`.
    pub(crate) fn f1(self, a: f64) -> f64 {
        match self {
            Loss::Square => a * a,
            Loss::Kl => {
                if a > 0.0 {
                    a * a.ln() - a
                } else {
                    0.0
                }
            }
        }
    }
    /// `f2(b)`.
    pub(crate) fn f2(self, b: f64) -> f64 {
        match self {
            Loss::Square => b * b,
            Loss::Kl => b,
        }
    }
    /// `h1(a)`.
    pub(crate) fn h1(self, a: f64) -> f64 {
        a
    }
    /// `h2(b)`.
    pub(crate) fn h2(self, b: f64) -> f64 {
        match self {
            Loss::Square => 2.0 * b,
            Loss::Kl => b.ln(),
        }
    }
    /// The loss itself.
    pub fn eval(self, a: f64, b: f64) -> f64 {
        self.f1(a) + self.f2(b) - self.h1(a) * self.h2(b)
    }

    /// Checks that `c1` (first argument) and `c2` (second) are in the loss's domain.
    pub(crate) fn check_domain(self, c1: &[f64], n1: usize, c2: &[f64], n2: usize) -> Result<()> {
        if self == Loss::Kl {
            if let Some(k) = c1.iter().position(|&v| v < 0.0) {
                return Err(OtError::KlDomain {
                    name: "C1",
                    requirement: "non-negative",
                    index: (k / n1, k % n1),
                    value: c1[k],
                });
            }
            if let Some(k) = c2.iter().position(|&v| v <= 0.0) {
                return Err(OtError::KlDomain {
                    name: "C2",
                    requirement: "positive",
                    index: (k / n2, k % n2),
                    value: c2[k],
                });
            }
        }
        Ok(())
    }
}

impl std::str::FromStr for Loss {
    type Err = OtError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "square" | "square_loss" => Ok(Loss::Square),
            "kl" | "kl_loss" => Ok(Loss::Kl),
            other => Err(OtError::InvalidOption {
                name: "loss",
                reason: format!("unknown loss '{other}' (expected square or kl)"),
            }),
        }
    }
}
