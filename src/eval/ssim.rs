//! SSIM (Wang et al. 2004) between restored and clean range images, as
//! `training/itdnet_training/metrics.py::ssim` computes it: an 11 x 11 Gaussian window
//! (sigma 1.5), K1 0.01, K2 0.03, data range 2 (range images hold [-1, 1], empty = -1),
//! each channel alone, over valid window positions only (no padding), averaged over every
//! position of every channel of every image.

use crate::lidar::projection::RangeImage;

/// Window size.
const WINDOW: usize = 11;
/// Window standard deviation, pixels.
const SIGMA: f64 = 1.5;
/// Range images hold values in [-1, 1].
pub const DATA_RANGE: f64 = 2.0;

/// A running SSIM over many image pairs: the sum of SSIM values over window positions and
/// their count, so that batches add up to the mean over all of them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SsimSum {
    /// Sum of per-position SSIM values.
    pub sum: f64,
    /// Window positions summed.
    pub count: usize,
}

impl SsimSum {
    /// Adds another sum.
    pub fn add(&mut self, other: SsimSum) {
        self.sum += other.sum;
        self.count += other.count;
    }

    /// The mean SSIM; NaN for no position.
    pub fn mean(&self) -> f64 {
        if self.count == 0 {
            f64::NAN
        } else {
            self.sum / self.count as f64
        }
    }
}

/// The 1-D Gaussian, normalised to sum 1 (the 2-D window is its outer product).
fn gaussian() -> [f64; WINDOW] {
    let half = (WINDOW / 2) as f64;
    let mut g = [0.0; WINDOW];
    for (i, v) in g.iter_mut().enumerate() {
        *v = (-((i as f64 - half).powi(2)) / (2.0 * SIGMA * SIGMA)).exp();
    }
    let total: f64 = g.iter().sum();
    g.iter_mut().for_each(|v| *v /= total);
    g
}

/// Valid 2-D Gaussian filtering of an `h x w` plane: (h - 10) x (w - 10) values.
fn blur(plane: &[f64], h: usize, w: usize, g: &[f64; WINDOW]) -> Vec<f64> {
    let (oh, ow) = (h + 1 - WINDOW, w + 1 - WINDOW);
    let mut rows = vec![0.0; h * ow];
    for r in 0..h {
        let line = &plane[r * w..(r + 1) * w];
        for c in 0..ow {
            rows[r * ow + c] = g.iter().zip(&line[c..c + WINDOW]).map(|(a, b)| a * b).sum();
        }
    }
    let mut out = vec![0.0; oh * ow];
    for r in 0..oh {
        for (k, gk) in g.iter().enumerate() {
            let src = &rows[(r + k) * ow..(r + k + 1) * ow];
            let dst = &mut out[r * ow..(r + 1) * ow];
            dst.iter_mut().zip(src).for_each(|(d, s)| *d += gk * s);
        }
    }
    out
}

/// SSIM sums of one channel plane pair of `h x w`.
fn plane_ssim(x: &[f64], y: &[f64], h: usize, w: usize, g: &[f64; WINDOW]) -> SsimSum {
    let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
    let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
    let xy: Vec<f64> = x.iter().zip(y).map(|(a, b)| a * b).collect();
    let (mx, my) = (blur(x, h, w, g), blur(y, h, w, g));
    let (bxx, byy, bxy) = (blur(&xx, h, w, g), blur(&yy, h, w, g), blur(&xy, h, w, g));
    let c1 = (0.01 * DATA_RANGE).powi(2);
    let c2 = (0.03 * DATA_RANGE).powi(2);
    let mut sum = 0.0;
    for i in 0..mx.len() {
        let (a, b) = (mx[i], my[i]);
        let (vx, vy, cov) = (bxx[i] - a * a, byy[i] - b * b, bxy[i] - a * b);
        sum += ((2.0 * a * b + c1) * (2.0 * cov + c2)) / ((a * a + b * b + c1) * (vx + vy + c2));
    }
    SsimSum {
        sum,
        count: mx.len(),
    }
}

/// Why two images cannot be compared.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SsimError {
    /// The sizes differ.
    #[error("SSIM of images of different sizes ({0} and {1})")]
    Sizes(String, String),
    /// An image is smaller than the window.
    #[error("SSIM needs images of at least {WINDOW} x {WINDOW}, not {0}")]
    TooSmall(String),
}

/// SSIM sums of one restored image against its clean twin, both channels.
pub fn ssim(restored: &RangeImage, clean: &RangeImage) -> Result<SsimSum, SsimError> {
    let size = |i: &RangeImage| format!("{} x {}", i.height, i.width);
    if (restored.height, restored.width) != (clean.height, clean.width)
        || restored.data.len() != clean.data.len()
    {
        return Err(SsimError::Sizes(size(restored), size(clean)));
    }
    let (h, w) = (restored.height, restored.width);
    if h < WINDOW || w < WINDOW {
        return Err(SsimError::TooSmall(size(restored)));
    }
    let g = gaussian();
    let mut total = SsimSum::default();
    for (x, y) in restored
        .data
        .chunks_exact(h * w)
        .zip(clean.data.chunks_exact(h * w))
    {
        let x: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let y: Vec<f64> = y.iter().map(|&v| f64::from(v)).collect();
        total.add(plane_ssim(&x, &y, h, w, &g));
    }
    Ok(total)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(h: usize, w: usize, f: impl Fn(usize, usize, usize) -> f32) -> RangeImage {
        let mut data = Vec::with_capacity(2 * h * w);
        for c in 0..2 {
            for r in 0..h {
                for col in 0..w {
                    data.push(f(c, r, col));
                }
            }
        }
        RangeImage {
            height: h,
            width: w,
            data,
        }
    }

    #[test]
    fn identical_images_score_one_over_every_valid_position() {
        let a = image(16, 20, |c, r, col| {
            ((c * 7 + r * 3 + col) % 11) as f32 / 11.0
        });
        let s = ssim(&a, &a).unwrap();
        assert_eq!(s.count, 2 * 6 * 10);
        assert!((s.mean() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn constant_images_follow_the_luminance_term() {
        // Constant planes: variances and covariance 0, so SSIM = (2ab + c1) / (a^2 + b^2 + c1).
        let a = image(11, 11, |_, _, _| 0.5);
        let b = image(11, 11, |_, _, _| -0.5);
        let c1 = (0.01f64 * 2.0).powi(2);
        let expected = (2.0 * 0.5 * -0.5 + c1) / (0.25 + 0.25 + c1);
        let s = ssim(&a, &b).unwrap();
        assert_eq!(s.count, 2);
        assert!(
            (s.mean() - expected).abs() < 1e-9,
            "{} vs {expected}",
            s.mean()
        );
    }

    #[test]
    fn sizes_must_agree_and_fit_the_window() {
        let a = image(11, 12, |_, _, _| 0.0);
        let b = image(11, 11, |_, _, _| 0.0);
        assert!(matches!(ssim(&a, &b), Err(SsimError::Sizes(..))));
        let small = image(4, 4, |_, _, _| 0.0);
        assert!(matches!(ssim(&small, &small), Err(SsimError::TooSmall(_))));
    }
}
