//! Stateless, seeded noise: every value is a pure function of (seed, position), so rows can be
//! generated in parallel and any frame can be rendered on its own.

/// A 64-bit finaliser (SplitMix64); good avalanche for lattice hashing.
#[inline]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hash of a lattice point, in [0, 1).
#[inline]
pub(crate) fn hash2(seed: u64, x: i64, y: i64) -> f64 {
    let h = mix64(
        seed ^ (x as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (y as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f),
    );
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

#[inline]
fn smooth(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// Value noise on the unit lattice with quintic interpolation, in [0, 1).
#[inline]
pub(crate) fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (xf, yf) = (x.floor(), y.floor());
    let (xi, yi) = (xf as i64, yf as i64);
    let (tx, ty) = (smooth(x - xf), smooth(y - yf));
    let a = hash2(seed, xi, yi);
    let b = hash2(seed, xi + 1, yi);
    let c = hash2(seed, xi, yi + 1);
    let d = hash2(seed, xi + 1, yi + 1);
    let top = a + (b - a) * tx;
    let bottom = c + (d - c) * tx;
    top + (bottom - top) * ty
}

/// Fractal (multi-octave) value noise at metre coordinates: the coarsest octave has period
/// `base_m`, each further octave halves it. Returns roughly [0, 1], mean 0.5.
pub(crate) fn fbm(seed: u64, x_m: f64, y_m: f64, base_m: f64, octaves: u32) -> f64 {
    let mut sum = 0.0;
    let mut amp = 0.5;
    let mut norm = 0.0;
    let mut freq = 1.0 / base_m;
    for o in 0..octaves {
        // Rotate each octave a little so lattice axes do not line up across scales.
        let (c, s) = (0.8_f64, 0.6_f64);
        let (rx, ry) = if o % 2 == 1 {
            (c * x_m - s * y_m, s * x_m + c * y_m)
        } else {
            (x_m, y_m)
        };
        sum += amp * value_noise(seed.wrapping_add(u64::from(o) * 7919), rx * freq, ry * freq);
        norm += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_noise_is_deterministic_and_bounded() {
        for i in 0..1000 {
            let (x, y) = (i as f64 * 0.37, i as f64 * 0.11);
            let v = value_noise(5, x, y);
            assert!((0.0..1.0).contains(&v));
            assert_eq!(v, value_noise(5, x, y));
        }
        assert_ne!(value_noise(5, 0.5, 0.5), value_noise(6, 0.5, 0.5));
    }
}
