//! Inference stochasticity (SPEC 6, SUHMO.md section 7): the partner is an augmented copy of the
//! reference face and each row starts with a random velocity. These are the "augmentation noise" controls.
//!
//! Draw order for one character (one [`SplitMix64`] seeded with the character's seed), fixed so a seed
//! always gives the same stream:
//! 1. `flip = u < flip_prob`; 2. rescale factor `s ~ U[rescale_min, 1]`; 3. translation x, 4. translation y,
//!    each `~ U[-translate * room_lo, translate * room_hi]`; 5-6. initial velocity of the reference row
//!    `(vx, vy) ~ U[-init_vel, init_vel]^2`; 7-8. the partner row's.
//!
//! The partner: mirror (`x -> 1 - x`, re-indexed by [`MIRROR`](crate::landmarks::MIRROR)) if `flip`,
//! rescale about (0.5, 0.5) by `s`, then translate; the room keeps the face inside `[0, 0.99]^2`
//! (`room_lo = min coordinate`, `room_hi = 0.99 - max coordinate`, clamped at 0).

use crate::landmarks::{mirror_frame, FRAME, N_POINTS};

/// The augmentation settings of one character. `Default` is SPEC 6: `flip_prob 0.5, rescale_min 0.8,
/// translate 1.0, init_vel 0.01`, a latent amplitude of 1 (SPEC 9.7), a slow-layer amplitude of 1
/// (SPEC 9.8), an activity amplitude of 1 (SPEC 9.9) and the model's own mode origin (SPEC 9.5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseSettings {
    /// Probability that the partner is the mirrored reference, in `[0, 1]`.
    pub flip_prob: f32,
    /// Smallest rescale factor of the partner, in `[0.01, 1]` (the factor is uniform in `[rescale_min, 1]`).
    pub rescale_min: f32,
    /// Fraction of the free room used by the partner's random translation, in `[0, 1]`.
    pub translate: f32,
    /// Magnitude of the random initial velocity (normalised units per frame), in `[0, 1]`.
    pub init_vel: f32,
    /// Amplitude of a latent model's latent input (SPEC 9.7), in `[0, 4]`: 1 is what the model was
    /// trained with, 0 a deterministic stream. Models without a latent ignore it.
    pub latent: f32,
    /// Amplitude `a` of a slow model's sway layer (SPEC 9.8), in `[0, 4]`: 1 is as trained, 0 turns it
    /// off (frames bit-identical to the model without it). Models without one ignore it.
    pub slow: f32,
    /// Amplitude `a` of a model's activity envelope (SPEC 9.9), in `[0, 4]`: how much characters differ
    /// in liveliness and move in bursts; 1 is as shipped, 0 turns it off (frames bit-identical to the
    /// model without it). Models without one ignore it.
    pub activity: f32,
    /// Mode origin `m` of a semantic model (SPEC 9.5), in `[0, 1]`: the share of the face's own start
    /// coefficients the generator measures the expression modes from. `None` (the default) is the
    /// model's own, the one it was trained with (its config key `mode_origin`,
    /// [`ModelInfo::mode_origin`](crate::weights::ModelInfo::mode_origin); 0 when absent); `Some(m)`
    /// overrides it (0 = the modes measured from the mean face, 0.5 keeps unusual faces themselves). It
    /// takes effect when a character (re)starts. Landmark models ignore it.
    pub mode_origin: Option<f32>,
}

impl Default for NoiseSettings {
    fn default() -> Self {
        NoiseSettings {
            flip_prob: 0.5,
            rescale_min: 0.8,
            translate: 1.0,
            init_vel: 0.01,
            latent: 1.0,
            slow: 1.0,
            activity: 1.0,
            mode_origin: None,
        }
    }
}

impl NoiseSettings {
    /// No randomness at all: no flip, no rescale, no translation, zero initial velocity, no latent, no
    /// slow sway, no activity envelope. The mode origin is the model's own (not a source of randomness).
    pub const NONE: NoiseSettings = NoiseSettings {
        flip_prob: 0.0,
        rescale_min: 1.0,
        translate: 0.0,
        init_vel: 0.0,
        latent: 0.0,
        slow: 0.0,
        activity: 0.0,
        mode_origin: None,
    };

    /// The mode origin a stream runs with (SPEC 9.5): the override [`NoiseSettings::mode_origin`]
    /// (sanitized) or, when it is `None`, `model`: the model's own
    /// ([`ModelInfo::mode_origin`](crate::weights::ModelInfo::mode_origin)).
    pub fn mode_origin_or(&self, model: f32) -> f32 {
        self.sanitized().mode_origin.unwrap_or(model)
    }

    /// The settings clamped into their documented ranges; NaN fields take the default (a NaN mode
    /// origin is `None`, the model's own). Never panics.
    pub fn sanitized(self) -> Self {
        let d = NoiseSettings::default();
        let fix =
            |v: f32, def: f32, lo: f32, hi: f32| if v.is_nan() { def } else { v.clamp(lo, hi) };
        NoiseSettings {
            flip_prob: fix(self.flip_prob, d.flip_prob, 0.0, 1.0),
            rescale_min: fix(self.rescale_min, d.rescale_min, 0.01, 1.0),
            translate: fix(self.translate, d.translate, 0.0, 1.0),
            init_vel: fix(self.init_vel, d.init_vel, 0.0, 1.0),
            latent: fix(self.latent, d.latent, 0.0, 4.0),
            slow: fix(self.slow, d.slow, 0.0, 4.0),
            activity: fix(self.activity, d.activity, 0.0, 4.0),
            mode_origin: self
                .mode_origin
                .filter(|m| !m.is_nan())
                .map(|m| m.clamp(0.0, 1.0)),
        }
    }
}

/// SplitMix64: a tiny, fast, seedable generator (Steele, Lea, Flood 2014). Not cryptographic.
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)` with 24 random bits.
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Uniform in `[lo, hi)` (`lo` when `hi <= lo`).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        let u = self.next_f32();
        if hi > lo {
            lo + (hi - lo) * u
        } else {
            lo
        }
    }
}

/// The random draws of one character: the partner face and both rows' initial velocities.
#[derive(Clone, Debug)]
pub struct Draws {
    /// The partner's frame 0 (normalised, 136 floats).
    pub partner: [f32; FRAME],
    /// Whether the partner is mirrored.
    pub flipped: bool,
    /// The partner's rescale factor.
    pub scale: f32,
    /// The partner's translation.
    pub shift: [f32; 2],
    /// Initial velocity of the reference row (one 2-vector for all 68 points).
    pub vel_ref: [f32; 2],
    /// Initial velocity of the partner row.
    pub vel_partner: [f32; 2],
}

impl Draws {
    /// Draws the augmentation of `reference` (normalised frame) from `seed` with `settings` (sanitized first).
    pub fn new(reference: &[f32; FRAME], seed: u64, settings: NoiseSettings) -> Self {
        let s = settings.sanitized();
        let mut rng = SplitMix64::new(seed);
        let flipped = rng.next_f32() < s.flip_prob;
        let scale = rng.uniform(s.rescale_min, 1.0);
        let u = [rng.next_f32(), rng.next_f32()];
        let mut vel = || {
            [
                rng.uniform(-s.init_vel, s.init_vel),
                rng.uniform(-s.init_vel, s.init_vel),
            ]
        };
        let vel_ref = vel();
        let vel_partner = vel();
        Draws::from_draws(reference, s, flipped, scale, u, [vel_ref, vel_partner])
    }

    /// The partner for given draws (what [`Draws::new`] does after drawing; `training.models.make_pair`
    /// with the same draws gives the same partner, tested against `tests/fixtures/noise-pair`):
    /// mirror if `flipped`, rescale about (0.5, 0.5) by `scale`, then translate each axis by
    /// `lo + (hi - lo) u` with `lo = -translate * room_lo`, `hi = translate * room_hi` (`lo` when
    /// `hi <= lo`), the room keeping the rescaled face inside `[0, 0.99]^2`. `vel` is the initial
    /// velocity of the reference row and of the partner row. Only `settings.translate` is used.
    pub fn from_draws(
        reference: &[f32; FRAME],
        settings: NoiseSettings,
        flipped: bool,
        scale: f32,
        u: [f32; 2],
        vel: [[f32; 2]; 2],
    ) -> Self {
        let s = settings.sanitized();
        let mut p = if flipped {
            mirror_frame(reference)
        } else {
            *reference
        };
        for v in p.iter_mut() {
            *v = 0.5 + (*v - 0.5) * scale;
        }
        let mut shift = [0.0f32; 2];
        for (axis, sh) in shift.iter_mut().enumerate() {
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for i in 0..N_POINTS {
                lo = lo.min(p[2 * i + axis]);
                hi = hi.max(p[2 * i + axis]);
            }
            let room_lo = lo.max(0.0);
            let room_hi = (0.99 - hi).max(0.0);
            let (a, b) = (-s.translate * room_lo, s.translate * room_hi);
            *sh = if b > a { a + (b - a) * u[axis] } else { a };
        }
        for i in 0..N_POINTS {
            p[2 * i] += shift[0];
            p[2 * i + 1] += shift[1];
        }
        Draws {
            partner: p,
            flipped,
            scale,
            shift,
            vel_ref: vel[0],
            vel_partner: vel[1],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::landmarks::template_face;

    #[test]
    fn sanitized_clamps_and_replaces_nan() {
        let s = NoiseSettings {
            flip_prob: f32::NAN,
            rescale_min: -3.0,
            translate: 1e30,
            init_vel: f32::INFINITY,
            latent: f32::NAN,
            slow: f32::NAN,
            activity: f32::NAN,
            mode_origin: Some(f32::NAN),
        }
        .sanitized();
        assert_eq!(
            s,
            NoiseSettings {
                flip_prob: 0.5,
                rescale_min: 0.01,
                translate: 1.0,
                init_vel: 1.0,
                latent: 1.0,
                slow: 1.0,
                activity: 1.0,
                mode_origin: None,
            }
        );
        let act = |a: f32| {
            NoiseSettings {
                activity: a,
                ..NoiseSettings::default()
            }
            .sanitized()
            .activity
        };
        assert_eq!((act(9.0), act(-1.0), act(0.5)), (4.0, 0.0, 0.5));
        assert_eq!(NoiseSettings::NONE.activity, 0.0);
        let with = |m: Option<f32>| NoiseSettings {
            mode_origin: m,
            ..NoiseSettings::default()
        };
        assert_eq!(with(Some(7.0)).sanitized().mode_origin, Some(1.0));
        assert_eq!(with(Some(-1.0)).sanitized().mode_origin, Some(0.0));
        assert_eq!(with(Some(0.25)).sanitized().mode_origin, Some(0.25));
        assert_eq!(with(None).sanitized().mode_origin, None);
        assert_eq!(NoiseSettings::default().mode_origin, None);
        assert_eq!(NoiseSettings::NONE.mode_origin, None);
    }

    #[test]
    fn the_mode_origin_is_the_models_unless_overridden() {
        let with = |m: Option<f32>| NoiseSettings {
            mode_origin: m,
            ..NoiseSettings::default()
        };
        assert_eq!(with(None).mode_origin_or(0.5), 0.5);
        assert_eq!(with(Some(f32::NAN)).mode_origin_or(0.5), 0.5);
        assert_eq!(with(Some(0.0)).mode_origin_or(0.5), 0.0);
        assert_eq!(with(Some(3.0)).mode_origin_or(0.5), 1.0);
        assert_eq!(with(Some(0.25)).mode_origin_or(0.0), 0.25);
    }

    #[test]
    fn draws_keep_the_partner_inside_the_frame_and_are_seeded() {
        let mut r = [0.0f32; FRAME];
        for (i, q) in template_face().iter().enumerate() {
            r[2 * i] = q[0];
            r[2 * i + 1] = q[1];
        }
        for seed in 0..200 {
            let d = Draws::new(&r, seed, NoiseSettings::default());
            assert!(
                d.partner.iter().all(|v| (-1e-6..=0.99 + 1e-6).contains(v)),
                "seed {seed}"
            );
            assert!(d.scale >= 0.8 && d.scale <= 1.0);
            assert!(d
                .vel_ref
                .iter()
                .chain(&d.vel_partner)
                .all(|v| v.abs() <= 0.01));
            assert_eq!(
                d.partner,
                Draws::new(&r, seed, NoiseSettings::default()).partner
            );
        }
        let none = Draws::new(&r, 1, NoiseSettings::NONE);
        assert_eq!(none.partner, r);
        assert_eq!(none.vel_ref, [0.0, 0.0]);
        let flips = (0..1000)
            .filter(|&s| Draws::new(&r, s, NoiseSettings::default()).flipped)
            .count();
        assert!((400..600).contains(&flips), "{flips}");
    }
}
