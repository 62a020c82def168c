//! CoMM's augmentations on raw batches, drawn from the run's seeded stream: images get a random
//! resized crop, brightness/contrast jitter and a horizontal flip; series Gaussian noise
//! (std 0.1) and zeroed time rows (up to 80 %); vectors Gaussian noise.

use rand::Rng;
use rand_distr::{Distribution, Normal};
use unioma_data::ModalityKind;

/// Augments one flat sample `x` of a modality with shape `shape` in place.
pub fn augment(kind: ModalityKind, shape: &[usize], x: &mut [f32], rng: &mut impl Rng) {
    let noise = Normal::new(0.0f32, 0.1).expect("valid std");
    match kind {
        ModalityKind::Image => {
            let (c, h, w) = match shape {
                [c, h, w] => (*c, *h, *w),
                [h, w] => (1, *h, *w),
                _ => return,
            };
            image(x, c, h, w, rng);
        }
        ModalityKind::Series => {
            let (t, v) = (shape[0], shape.get(1).copied().unwrap_or(1));
            let drop = rng.random_range(0.0..0.8);
            for row in 0..t {
                let zero = rng.random::<f64>() < drop;
                for k in 0..v {
                    let e = &mut x[row * v + k];
                    *e = if zero { 0.0 } else { *e + noise.sample(rng) };
                }
            }
        }
        ModalityKind::Vector => x.iter_mut().for_each(|e| *e += noise.sample(rng)),
    }
}

fn image(x: &mut [f32], c: usize, h: usize, w: usize, rng: &mut impl Rng) {
    // Crop of 50-100 % of the area, aspect ratio in [3/4, 4/3], resized back bilinearly.
    let area = rng.random_range(0.5..1.0);
    let ratio: f64 = rng.random_range((0.75f64).ln()..(4.0f64 / 3.0).ln()).exp();
    let ch = ((area / ratio).sqrt() * h as f64).clamp(2.0, h as f64);
    let cw = ((area * ratio).sqrt() * w as f64).clamp(2.0, w as f64);
    let y0 = rng.random_range(0.0..=(h as f64 - ch));
    let x0 = rng.random_range(0.0..=(w as f64 - cw));
    let flip = rng.random::<bool>();
    let brightness = rng.random_range(-0.2f32..0.2);
    let contrast = rng.random_range(0.8f32..1.2);
    let src = x.to_vec();
    for k in 0..c {
        let plane = &src[k * h * w..(k + 1) * h * w];
        let mean = plane.iter().sum::<f32>() / plane.len() as f32;
        for i in 0..h {
            for j in 0..w {
                let jj = if flip { w - 1 - j } else { j };
                let sy = y0 + (i as f64 + 0.5) * ch / h as f64 - 0.5;
                let sx = x0 + (jj as f64 + 0.5) * cw / w as f64 - 0.5;
                let v = bilinear(plane, h, w, sy, sx);
                x[k * h * w + i * w + j] = (v - mean) * contrast + mean + brightness;
            }
        }
    }
}

fn bilinear(p: &[f32], h: usize, w: usize, y: f64, x: f64) -> f32 {
    let y = y.clamp(0.0, (h - 1) as f64);
    let x = x.clamp(0.0, (w - 1) as f64);
    let (y0, x0) = (y.floor() as usize, x.floor() as usize);
    let (y1, x1) = ((y0 + 1).min(h - 1), (x0 + 1).min(w - 1));
    let (fy, fx) = ((y - y0 as f64) as f32, (x - x0 as f64) as f32);
    let top = p[y0 * w + x0] * (1.0 - fx) + p[y0 * w + x1] * fx;
    let bottom = p[y1 * w + x0] * (1.0 - fx) + p[y1 * w + x1] * fx;
    top * (1.0 - fy) + bottom * fy
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn seeded_and_shape_preserving() {
        let base: Vec<f32> = (0..2 * 8 * 8).map(|i| (i % 7) as f32 / 7.0).collect();
        let run = |seed| {
            let mut x = base.clone();
            augment(
                ModalityKind::Image,
                &[2, 8, 8],
                &mut x,
                &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed),
            );
            x
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
        assert!(run(1).iter().all(|v| v.is_finite()));
        let mut s = vec![1.0f32; 10 * 3];
        augment(
            ModalityKind::Series,
            &[10, 3],
            &mut s,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(0),
        );
        assert!(s.iter().all(|v| *v == 0.0 || (*v - 1.0).abs() < 1.0));
    }
}
