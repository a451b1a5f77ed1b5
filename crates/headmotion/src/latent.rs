//! Noise at head speed (SPEC 9.7), port of `training.models.Latent`.
//!
//! A latent model appends `L` latent channels `z_t` to every step token (`[S, V, z]`). Each row draws
//! standard-normal knots every `hold` frames and eases between them with smoothstep:
//!
//! ```text
//! z_t = scale * (k_j + w (k_{j+1} - k_j)),  j = t / hold,  u = (t mod hold) / hold,  w = u^2 (3 - 2u)
//! ```
//!
//! Knots are counter-based, so any knot of any row can be computed on its own and Python and Rust draw
//! the same latent for the same key: channel `c` of knot `j` is Box-Muller on two SplitMix64 hashes
//! (Steele, Lea, Flood 2014) of `(key, 2 (j L + c))` and `(key, 2 (j L + c) + 1)`:
//!
//! ```text
//! a = mix(key ^ mix(2 i)),  b = mix(key ^ mix(2 i + 1)),  i = j L + c
//! u1 = ((a >> 11) + 0.5) 2^-53,  u2 = (b >> 11) 2^-53,  n = sqrt(-2 ln u1) cos(2 pi u2)
//! ```
//!
//! Row keys: [`latent_key`]`(seed, row)` (a character of seed `s` uses rows 0 and 1, as
//! `training.models.ReferenceAnimator(seed=s)`).

/// The SplitMix64 finaliser of `x` (one step of the generator, as a hash).
#[inline]
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The latent key of row `row` of a stream seeded `seed` (`training.models.latent_key`).
pub fn latent_key(seed: u64, row: u64) -> u64 {
    splitmix64(splitmix64(seed).wrapping_add(row))
}

/// Channel values of knot `knot` for the row with `key`: `out.len()` standard normals (f64 maths,
/// rounded to f32 as Python does).
pub fn latent_normals(key: u64, knot: u64, out: &mut [f32]) {
    let l = out.len() as u64;
    for (c, o) in out.iter_mut().enumerate() {
        *o = latent_normal(key, knot.wrapping_mul(l).wrapping_add(c as u64));
    }
}

/// The `i`-th standard normal of the row with `key` (`i = j L + c`: channel `c` of knot `j` of an
/// `L`-channel draw, so [`latent_normals`] is this for `i = j L .. j L + L - 1`).
#[inline]
pub fn latent_normal(key: u64, i: u64) -> f32 {
    let a = splitmix64(key ^ splitmix64(i.wrapping_mul(2)));
    let b = splitmix64(key ^ splitmix64(i.wrapping_mul(2).wrapping_add(1)));
    let u1 = ((a >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64);
    let u2 = (b >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// The smoothstep weight of step `t` between knots `t / hold` and `t / hold + 1`.
#[inline]
pub fn ease(t: u64, hold: u64) -> f32 {
    let u = (t % hold) as f64 / hold as f64;
    (u * u * (3.0 - 2.0 * u)) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normals_look_standard() {
        let mut v = vec![0.0f32; 8];
        let (mut s, mut s2, mut n) = (0.0f64, 0.0f64, 0.0f64);
        for j in 0..4000 {
            latent_normals(latent_key(7, 1), j, &mut v);
            for &x in &v {
                assert!(x.is_finite());
                s += x as f64;
                s2 += (x as f64) * (x as f64);
                n += 1.0;
            }
        }
        let mean = s / n;
        let var = s2 / n - mean * mean;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "variance {var}");
    }

    #[test]
    fn keys_and_knots_differ() {
        let (mut a, mut b) = ([0.0f32; 4], [0.0f32; 4]);
        latent_normals(latent_key(1, 0), 0, &mut a);
        latent_normals(latent_key(1, 1), 0, &mut b);
        assert_ne!(a, b);
        latent_normals(latent_key(1, 0), 1, &mut b);
        assert_ne!(a, b);
        assert_eq!(ease(0, 20), 0.0);
        assert!((ease(10, 20) - 0.5).abs() < 1e-6);
    }
}
