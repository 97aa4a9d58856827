//! Deterministic random streams.
//!
//! Two kinds of randomness drive the simulation:
//! - each [`Nozzle`](crate::stages::emit::Nozzle) owns a seeded [`rand_chacha::ChaCha8Rng`]: a portable generator
//!   whose output is the same on every platform, drawn in emission order;
//! - each particle carries a 64-bit [`ParticleRng`] state seeded by one draw from its nozzle's generator
//!   at emission; its start point, direction and speed are drawn from that fast stream, and so are its
//!   impacts. The impacts draw from that state alone, so the outcome of a collision does not depend on which other
//!   particles were processed before it, nor on how the pool is split between threads.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// SplitMix64 (Steele, Lea & Flood 2014): a tiny, fast, well-mixed 64-bit generator, used as the
/// per-particle stream and to derive independent seeds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ParticleRng(pub u64);

impl ParticleRng {
    /// Advances the state and returns 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix64(self.0)
    }

    /// A uniform value in [0, 1) with 53 random bits.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// So that the samplers written against [`rand::RngCore`] can draw from a particle's stream.
impl rand::RngCore for ParticleRng {
    #[inline]
    fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    #[inline]
    fn next_u64(&mut self) -> u64 {
        ParticleRng::next_u64(self)
    }

    fn fill_bytes(&mut self, dst: &mut [u8]) {
        for chunk in dst.chunks_mut(8) {
            let bytes = ParticleRng::next_u64(self).to_le_bytes();
            chunk.copy_from_slice(&bytes[..chunk.len()]);
        }
    }
}

/// The SplitMix64 output function: a bijective 64-bit mixer.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The generator for one emission stream (a nozzle, or detached material of a surface) of a run.
pub fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix64(seed ^ mix64(stream.wrapping_add(0x5EED))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_values_stay_in_unit_interval_with_the_right_mean() {
        let mut rng = ParticleRng(7);
        let n = 200_000;
        let mut sum = 0.0;
        for _ in 0..n {
            let x = rng.next_f64();
            assert!((0.0..1.0).contains(&x));
            sum += x;
        }
        // Standard error of the mean of U(0,1) is 1/sqrt(12 n) = 6.5e-4; allow 5 sigma.
        assert!((sum / n as f64 - 0.5).abs() < 5.0 * (1.0 / (12.0 * n as f64)).sqrt());
    }

    #[test]
    fn streams_differ_and_repeat() {
        use rand::RngCore;
        let a: Vec<u64> = (0..4).map(|_| 0).scan(stream_rng(1, 0), |r, _| Some(r.next_u64())).collect();
        let b: Vec<u64> = (0..4).map(|_| 0).scan(stream_rng(1, 0), |r, _| Some(r.next_u64())).collect();
        let c: Vec<u64> = (0..4).map(|_| 0).scan(stream_rng(1, 1), |r, _| Some(r.next_u64())).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
