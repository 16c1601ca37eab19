//! A random number generator whose values are the same on every platform and every build: the
//! ChaCha8 stream (a specified cipher, not an implementation detail) turned into floats with exact
//! integer arithmetic, and normal deviates from Box-Muller with the pure-Rust `libm`, so no result
//! depends on the platform's maths library or on a crate's choice of sampling algorithm.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

/// A value-stable stream of uniform and normal deviates.
pub struct StableRng {
    inner: ChaCha8Rng,
}

impl StableRng {
    /// Stream `stream` of the generator keyed by `seed`: every (seed, stream) pair gives an
    /// independent sequence, so items (scenes, layers) can be drawn in parallel and in any order.
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut inner = ChaCha8Rng::seed_from_u64(seed);
        inner.set_stream(stream);
        Self { inner }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.inner.next_u64()
    }

    /// Uniform in [0, 1), 53 random bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform integer in [0, n); 0 when n is 0.
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            return 0;
        }
        // Multiply-shift on 64 bits; the bias (n / 2^64) is far below anything measurable here.
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// One of `items` chosen with probability proportional to `weights`.
    pub fn weighted<T: Copy>(&mut self, items: &[(T, f64)]) -> T {
        let total: f64 = items.iter().map(|(_, w)| w.max(0.0)).sum();
        let mut u = self.unit() * total;
        for &(item, w) in items {
            u -= w.max(0.0);
            if u < 0.0 {
                return item;
            }
        }
        items[items.len() - 1].0
    }

    /// Standard normal deviate (Box-Muller, one of the pair).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.unit(); // (0, 1]
        let u2 = self.unit();
        libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * std::f64::consts::PI * u2)
    }

    /// Normal deviate with mean `mean` and standard deviation `std`.
    pub fn gaussian(&mut self, mean: f64, std: f64) -> f64 {
        mean + std * self.normal()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| StableRng::new(7, 3).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        let mut x = StableRng::new(7, 3);
        let mut y = StableRng::new(7, 4);
        assert_ne!(x.next_u64(), y.next_u64());
    }

    #[test]
    fn first_values_are_pinned() {
        // The ChaCha8 stream and the conversions are specified, so these hold on every platform
        // and must not change with a dependency update.
        let mut r = StableRng::new(0, 0);
        assert_eq!(r.next_u64(), 0xb585_f767_a79a_3b6c);
        assert_eq!(r.next_u64(), 0x7746_a55f_bad8_c037);
        let mut r = StableRng::new(1, 2);
        assert_eq!(r.unit(), 0.8763941225053686);
        assert_eq!(r.normal(), -0.7849530244895365);
    }

    #[test]
    fn moments_are_right() {
        let mut r = StableRng::new(42, 0);
        let n = 20000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "variance {var}");
        let counts = (0..6000).fold([0usize; 3], |mut c, _| {
            c[r.below(3)] += 1;
            c
        });
        assert!(
            counts.iter().all(|&c| (1800..2200).contains(&c)),
            "{counts:?}"
        );
    }
}
