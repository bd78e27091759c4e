//! Deterministic, order-independent randomness: hashes of integer coordinates.
//!
//! Textures and sensor noise are pure functions of a seed and a position (or a pixel, or a lidar
//! ring and column), so a surface has the same colour whoever looks at it, and the output does not
//! depend on the order in which rays are traced.

/// SplitMix64's finaliser: a fast 64-bit mixing function with good avalanche.
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Hash of a seed and two integers.
pub(crate) fn hash2(seed: u64, a: i64, b: i64) -> u64 {
    mix64(mix64(seed ^ (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)) ^ b as u64)
}

/// Hash of a seed and three integers.
pub(crate) fn hash3(seed: u64, a: i64, b: i64, c: i64) -> u64 {
    mix64(hash2(seed, a, b) ^ (c as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93))
}

/// A hash mapped to `[0, 1)`.
pub(crate) fn unit(hash: u64) -> f64 {
    (hash >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A hash mapped to `[-1, 1)`.
pub(crate) fn signed_unit(hash: u64) -> f64 {
    2.0 * unit(hash) - 1.0
}

/// A standard normal sample from a hash (Box–Muller on two derived uniforms).
pub(crate) fn gaussian(hash: u64) -> f64 {
    let u1 = unit(hash).max(1e-300);
    let u2 = unit(mix64(hash ^ 0x5851_F42D_4C95_7F2D));
    (-2.0 * u1.ln()).sqrt() * (core::f64::consts::TAU * u2).cos()
}

/// An approximately standard normal sample from a hash, cheaply: the Irwin–Hall sum of four
/// 16-bit uniforms, scaled to unit variance (bounded by ±2√3).
pub(crate) fn approx_gaussian(hash: u64) -> f64 {
    let sum: u64 = (0..4).map(|i| (hash >> (16 * i)) & 0xFFFF).sum();
    (sum as f64 / 65536.0 - 2.0) * 3.0_f64.sqrt()
}

fn smoothstep(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// Smooth value noise in `[0, 1)` on a unit lattice: bilinear interpolation of hashed lattice
/// values with a smoothstep weight.
pub(crate) fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let x0 = x.floor();
    let y0 = y.floor();
    let tx = smoothstep(x - x0);
    let ty = smoothstep(y - y0);
    let (ix, iy) = (x0 as i64, y0 as i64);
    let v00 = unit(hash2(seed, ix, iy));
    let v10 = unit(hash2(seed, ix + 1, iy));
    let v01 = unit(hash2(seed, ix, iy + 1));
    let v11 = unit(hash2(seed, ix + 1, iy + 1));
    let a = v00 + (v10 - v00) * tx;
    let b = v01 + (v11 - v01) * tx;
    a + (b - a) * ty
}

/// Two octaves of value noise, in `[0, 1)`, with features of about `scale_m` metres.
pub(crate) fn fbm2(seed: u64, x: f64, y: f64, scale_m: f64) -> f64 {
    let (x, y) = (x / scale_m, y / scale_m);
    (2.0 * value_noise(seed, x, y) + value_noise(seed ^ 0xA5A5, 2.03 * x + 17.0, 2.03 * y - 5.0))
        / 3.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_has_unit_variance_and_zero_mean() {
        let n = 20_000;
        let samples: Vec<f64> = (0..n).map(|i| gaussian(hash2(7, i, 3))).collect();
        let mean = samples.iter().sum::<f64>() / n as f64;
        let variance = samples.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((variance - 1.0).abs() < 0.05, "variance {variance}");
    }

    #[test]
    fn approx_gaussian_has_unit_variance_and_zero_mean() {
        let n = 20_000;
        let samples: Vec<f64> = (0..n).map(|i| approx_gaussian(hash2(9, i, 1))).collect();
        let mean = samples.iter().sum::<f64>() / n as f64;
        let variance = samples.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((variance - 1.0).abs() < 0.05, "variance {variance}");
    }

    #[test]
    fn value_noise_is_continuous_and_bounded() {
        for i in 0..1000 {
            let x = f64::from(i) * 0.0137 - 3.0;
            let a = value_noise(1, x, 0.5 * x);
            let b = value_noise(1, x + 1e-6, 0.5 * x);
            assert!((0.0..1.0).contains(&a));
            assert!((a - b).abs() < 1e-4, "jump at {x}: {a} vs {b}");
        }
    }
}
