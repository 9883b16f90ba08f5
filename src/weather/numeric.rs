//! Numeric helpers the models share: Poisson counts and Simpson integration.

use rand_distr::{Distribution, Poisson};

use super::Rng;

/// A Poisson count: inversion for the small means the models draw per beam, rand_distr's
/// sampler beyond (where e^-mean would underflow).
pub(crate) fn poisson(rng: &mut Rng, mean: f64) -> usize {
    if mean <= 0.0 {
        return 0;
    }
    if mean > 30.0 {
        return Poisson::new(mean).map_or(0, |d| d.sample(rng) as usize);
    }
    let u: f64 = rand::RngExt::random(rng);
    let (mut k, mut term) = (0, (-mean).exp());
    let mut cumulative = term;
    while u > cumulative && term > 0.0 {
        k += 1;
        term *= mean / k as f64;
        cumulative += term;
    }
    k
}

/// Composite Simpson rule of `f` on [a, b] with `n` (even) intervals.
pub(crate) fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
    let h = (b - a) / n as f64;
    let inner: f64 = (1..n)
        .map(|i| f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 })
        .sum();
    (f(a) + inner + f(b)) * h / 3.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn poisson_counts_have_the_asked_mean() {
        let mut rng = Rng::seed_from_u64(1);
        for mean in [0.01, 0.7, 4.0, 80.0] {
            let n = 20_000;
            let total: usize = (0..n).map(|_| poisson(&mut rng, mean)).sum();
            let measured = total as f64 / n as f64;
            // Five standard errors of the mean.
            assert!(
                (measured - mean).abs() < 5.0 * (mean / n as f64).sqrt(),
                "{mean}: {measured}"
            );
        }
    }

    #[test]
    fn simpson_is_exact_for_cubics() {
        let v = simpson(|x| x * x * x - x, 0.0, 2.0, 2);
        assert!((v - 2.0).abs() < 1e-12, "{v}");
    }
}
