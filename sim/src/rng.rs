//! Small deterministic generators. They are written out here (not taken from a
//! crate) so that frames and babbling data stay bit-identical across
//! dependency upgrades: the same seed gives the same bytes forever.

/// SplitMix64 finaliser: a well-mixed 64-bit hash of `x`.
#[inline]
pub(crate) fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Sequential generator (SplitMix64 stream).
#[derive(Clone, Debug)]
pub(crate) struct SplitMix {
    state: u64,
}

impl SplitMix {
    pub(crate) fn new(seed: u64) -> Self {
        SplitMix { state: mix64(seed ^ 0x5EED_5EED_5EED_5EED) }
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix64(self.state)
    }

    /// Uniform in [0, 1).
    pub(crate) fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [−1, 1).
    pub(crate) fn symmetric(&mut self) -> f64 {
        2.0 * self.uniform() - 1.0
    }

    /// Standard normal (Box–Muller).
    pub(crate) fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // in (0, 1], so ln is finite
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// Approximately standard-normal value from a hash: the sum of four 16-bit
/// uniforms (Irwin–Hall), rescaled to unit variance. One hash per pixel keeps
/// the depth noise of a full frame well under a millisecond.
#[inline]
pub(crate) fn hashed_normal(h: u64) -> f32 {
    let a = (h & 0xFFFF) as f32;
    let b = ((h >> 16) & 0xFFFF) as f32;
    let c = ((h >> 32) & 0xFFFF) as f32;
    let d = (h >> 48) as f32;
    // Each uniform on [0, 65535] has mean 32767.5 and variance 65536²/12.
    let sum = a + b + c + d - 4.0 * 32767.5;
    sum * (3.0f32.sqrt() / 65536.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hashed_normal_has_unit_variance_and_zero_mean() {
        let n = 200_000u64;
        let (mut s, mut s2) = (0.0f64, 0.0f64);
        for i in 0..n {
            let v = hashed_normal(mix64(i)) as f64;
            s += v;
            s2 += v * v;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "variance {var}");
    }

    #[test]
    fn box_muller_normal_moments() {
        let mut r = SplitMix::new(7);
        let n = 100_000;
        let v: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = v.iter().sum::<f64>() / n as f64;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.02 && (var - 1.0).abs() < 0.02, "{mean} {var}");
    }
}
