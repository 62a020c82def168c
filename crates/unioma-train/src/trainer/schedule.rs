//! The learning-rate schedule: linear warm-up, then constant or half a cosine to zero.

use crate::config::{OptimConfig, Schedule};

/// The learning rate of step `step` (0-based) of `total`.
///
/// ```
/// use unioma_train::config::{OptimConfig, Schedule};
/// use unioma_train::trainer::schedule::learning_rate;
/// let c = OptimConfig { lr: 1.0, warmup_steps: 2, schedule: Schedule::Cosine, ..Default::default() };
/// assert_eq!(learning_rate(&c, 0, 12), 0.5);
/// assert_eq!(learning_rate(&c, 2, 12), 1.0);
/// assert!((learning_rate(&c, 7, 12) - 0.5).abs() < 1e-12);
/// ```
pub fn learning_rate(c: &OptimConfig, step: u64, total: u64) -> f64 {
    let warm = c.warmup_steps as u64;
    if step < warm {
        return c.lr * (step + 1) as f64 / warm as f64;
    }
    match c.schedule {
        Schedule::Cosine => {
            let span = total.saturating_sub(warm).max(1) as f64;
            let t = (step - warm) as f64 / span;
            c.lr * 0.5 * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
        }
        Schedule::Constant => c.lr,
    }
}
