//! Seeded, portable random streams.
//!
//! One `u64` seed drives everything. Components never share a stream: each derives its own
//! child stream from the root seed and a list of tags ([`Rng::derive`]), so adding a random
//! draw in one component does not shift the draws of another, and a rollout's stream can be
//! derived from `(seed, cycle, worker)` independently of thread scheduling.
//!
//! The generator is ChaCha8, whose output is a documented, portable stream (unlike `StdRng`).
//! Gaussian and uniform floats are computed here with `libm`, so the same seed gives
//! bit-identical samples on every platform. The full state ([`RngState`]) is serialisable, so
//! a checkpoint restores a stream exactly.

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// A seeded random stream (ChaCha8) with the samplers the project needs.
#[derive(Clone, Debug)]
pub struct Rng {
    inner: ChaCha8Rng,
}

/// The complete state of an [`Rng`]: key, stream id and position in the stream.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// The 256-bit ChaCha key.
    pub seed: [u8; 32],
    /// The ChaCha stream id.
    pub stream: u64,
    /// Position in the stream, in 32-bit words (stored as a decimal string in JSON, since it is a `u128`).
    #[serde(with = "u128_string")]
    pub word_pos: u128,
}

mod u128_string {
    use serde::{Deserialize, Deserializer, Serializer};
    pub fn serialize<S: Serializer>(v: &u128, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&v.to_string())
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u128, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

/// SplitMix64 finaliser: a bijective 64-bit mixer used to derive child seeds.
fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Derives a child seed from a root seed and a path of tags, e.g. `(seed, [cycle, worker])`.
pub fn derive_seed(root: u64, tags: &[u64]) -> u64 {
    tags.iter()
        .fold(mix64(root), |acc, &t| mix64(acc ^ mix64(t)))
}

/// Turns a label into a tag for [`derive_seed`] (FNV-1a, stable across versions and platforms).
pub fn tag(label: &str) -> u64 {
    label.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

impl Rng {
    /// A stream seeded from a `u64`.
    pub fn seed_from_u64(seed: u64) -> Self {
        Self {
            inner: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The child stream of `root` for a path of tags (see [`derive_seed`] and [`tag`]).
    pub fn derive(root: u64, tags: &[u64]) -> Self {
        Self::seed_from_u64(derive_seed(root, tags))
    }

    /// The complete state, for checkpoints.
    pub fn state(&self) -> RngState {
        RngState {
            seed: self.inner.get_seed(),
            stream: self.inner.get_stream(),
            word_pos: self.inner.get_word_pos(),
        }
    }

    /// Restores a stream from [`Rng::state`]; it continues exactly where the saved one stopped.
    pub fn from_state(state: &RngState) -> Self {
        let mut inner = ChaCha8Rng::from_seed(state.seed);
        inner.set_stream(state.stream);
        inner.set_word_pos(state.word_pos);
        Self { inner }
    }

    /// A uniform `u64`.
    pub fn next_u64(&mut self) -> u64 {
        self.inner.next_u64()
    }

    /// A uniform `f64` in `[0, 1)` (53 random bits).
    pub fn uniform_f64(&mut self) -> f64 {
        (self.inner.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A uniform `f32` in `[0, 1)` (24 random bits).
    pub fn uniform(&mut self) -> f32 {
        (self.inner.next_u32() >> 8) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    /// A uniform `f32` in `[lo, hi)`.
    pub fn uniform_range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.uniform()
    }

    /// A uniform integer in `0..n`. Returns 0 for `n == 0`.
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            return 0;
        }
        // Lemire's multiply-shift; the bias is below 2^-32 for the small n used here.
        ((self.inner.next_u64() >> 32).wrapping_mul(n as u64) >> 32) as usize
    }

    /// `true` with probability `p`.
    pub fn bernoulli(&mut self, p: f64) -> bool {
        self.uniform_f64() < p
    }

    /// A standard normal `f64` (Box–Muller with `libm`, bit-identical on every platform).
    pub fn normal_f64(&mut self) -> f64 {
        // 1 - u is in (0, 1], so the log is finite.
        let u1 = 1.0 - self.uniform_f64();
        let u2 = self.uniform_f64();
        libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(std::f64::consts::TAU * u2)
    }

    /// A standard normal `f32`.
    pub fn normal(&mut self) -> f32 {
        self.normal_f64() as f32
    }

    /// Fills `out` with standard normal samples.
    pub fn fill_normal(&mut self, out: &mut [f32]) {
        for x in out {
            *x = self.normal();
        }
    }

    /// Samples an index from unnormalised non-negative weights. Falls back to uniform if all
    /// weights are zero or any is not finite.
    pub fn categorical(&mut self, weights: &[f64]) -> usize {
        let total: f64 = weights.iter().sum();
        if !(total.is_finite() && total > 0.0) || weights.iter().any(|w| *w < 0.0) {
            return self.below(weights.len());
        }
        let mut r = self.uniform_f64() * total;
        for (i, w) in weights.iter().enumerate() {
            if r < *w {
                return i;
            }
            r -= w;
        }
        // Rounding left r at the very top: return the last index with positive weight.
        weights.iter().rposition(|w| *w > 0.0).unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_round_trip_continues_the_stream() {
        let mut a = Rng::seed_from_u64(7);
        for _ in 0..13 {
            a.normal();
        }
        let s = a.state();
        let json = serde_json::to_string(&s).unwrap();
        let mut b = Rng::from_state(&serde_json::from_str(&json).unwrap());
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
    }

    #[test]
    fn derived_streams_differ_and_repeat() {
        let a: Vec<u64> = (0..4).map(|_| Rng::derive(1, &[2, 3]).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(
            Rng::derive(1, &[2, 3]).next_u64(),
            Rng::derive(1, &[3, 2]).next_u64()
        );
        assert_ne!(
            Rng::derive(1, &[2]).next_u64(),
            Rng::derive(2, &[2]).next_u64()
        );
    }

    #[test]
    fn samplers_have_the_right_moments() {
        let mut r = Rng::seed_from_u64(0);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal_f64()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
        let us: Vec<f32> = (0..n).map(|_| r.uniform()).collect();
        assert!(us.iter().all(|u| (0.0..1.0).contains(u)));
        let counts = (0..30_000).fold([0usize; 3], |mut c, _| {
            c[r.categorical(&[1.0, 2.0, 0.0])] += 1;
            c
        });
        assert_eq!(counts[2], 0);
        assert!(
            (counts[1] as f64 / counts[0] as f64 - 2.0).abs() < 0.1,
            "{counts:?}"
        );
    }
}
