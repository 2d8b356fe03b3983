//! A tiny seeded generator (SplitMix64) for the random intervals and lengths of the load.
//!
//! Quality is far beyond what jittering a few timers needs; what matters is that a seed gives
//! the same sequence on every run and every thread gets its own stream.

/// SplitMix64 (Steele, Lea and Flood 2014): a 64-bit counter passed through a strong mixer.
#[derive(Debug, Clone)]
pub(crate) struct Rng {
    state: u64,
}

const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

impl Rng {
    /// Stream `stream` of `seed`: different streams of one seed are unrelated sequences.
    pub(crate) fn new(seed: u64, stream: u64) -> Self {
        let mut rng = Self {
            state: seed ^ mix(stream.wrapping_add(1).wrapping_mul(GOLDEN_GAMMA)),
        };
        // Discard one output so that nearby seeds do not start from nearby states.
        rng.next_u64();
        rng
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix(self.state)
    }

    /// Uniform in [0, 1), with 53 random bits.
    pub(crate) fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi] (lo when lo == hi).
    pub(crate) fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Exponentially distributed with the given mean (the gaps of a Poisson process).
    pub(crate) fn exponential(&mut self, mean: f64) -> f64 {
        // 1 - unit() is in (0, 1], so the logarithm is finite.
        -mean * (1.0 - self.unit()).ln()
    }

    /// Uniform index in 0..n; `n` must be > 0 (0 gives 0).
    pub(crate) fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            return 0;
        }
        // The modulo bias is below n / 2^64: irrelevant for picking one of a few processes.
        (self.next_u64() % n as u64) as usize
    }
}

fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_sequence_other_stream_other_sequence() {
        let a: Vec<u64> = (0..8)
            .map({
                let mut r = Rng::new(42, 0);
                move |_| r.next_u64()
            })
            .collect();
        let b: Vec<u64> = (0..8)
            .map({
                let mut r = Rng::new(42, 0);
                move |_| r.next_u64()
            })
            .collect();
        let c: Vec<u64> = (0..8)
            .map({
                let mut r = Rng::new(42, 1);
                move |_| r.next_u64()
            })
            .collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn distributions_have_the_right_range_and_mean() {
        let mut r = Rng::new(7, 3);
        let n = 100_000;
        let mut sum_exp = 0.0;
        for _ in 0..n {
            let u = r.uniform(2.0, 25.0);
            assert!((2.0..=25.0).contains(&u));
            let e = r.exponential(200.0);
            assert!(e.is_finite() && e >= 0.0);
            sum_exp += e;
            assert!(r.below(3) < 3);
        }
        let mean = sum_exp / f64::from(n);
        // The standard error of the mean is 200 / sqrt(1e5) ~ 0.6: 10 is > 15 sigma.
        assert!((mean - 200.0).abs() < 10.0, "mean {mean}");
        assert_eq!(r.uniform(5.0, 5.0), 5.0);
    }
}
