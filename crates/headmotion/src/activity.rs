//! The activity envelope (SPEC 9.9), port of `training.models.Activity`: a positive gain per row that
//! multiplies a semantic velocity head's output, so characters differ in how much they move and each
//! moves in bursts, as real people do.
//!
//! Each row has a level `m` (fixed for the stream) and an AR(1) `u_t` at 25 fps with time constant `tau`
//! seconds, stationary from the start:
//!
//! ```text
//! start:    m = n(k_a, 0)[0],  u_0 = n(k_a, 0)[1]                      (2 channels per knot)
//! frame t:  u_t = rho u_{t-1} + sqrt(1 - rho^2) n(k_a, t)[0],  rho = exp(-1 / (25 tau))   (t >= 1)
//! gain:     e_t = clamp(exp(a s_b m + a s_w u_t - a^2 s_w^2), 0.1, 4)
//! ```
//!
//! `n(key, j)` are the counter-based normals of [`latent_normals`](crate::latent::latent_normals) (SPEC
//! 9.7) with `L = 2` channels (channel 1 of knots `t >= 1` is unused, so no draw is shared), `k_a =
//! mix(k ^ 0xAC71_F17E_5EED_0003)` the row's activity key ([`activity_key`]) from its latent key `k`
//! (default [`latent_key`](crate::latent::latent_key)`(0, row)`, as for the slow layer), `s_b`, `s_w`,
//! `tau` the config keys `activity_between`, `activity_within`, `activity_tau` ([`ActivityConfig`])
//! and `a` the noise setting `activity` (0 = off). Arithmetic is f64 (the products `a s_b`, `a s_w`
//! formed first, as Python does), the gain rounded to f32 once. The median row (`m = 0`) has a mean
//! squared gain of 1, so the median stream keeps the generator's power.
//!
//! The generator ([`Generator`](crate::Generator)) multiplies the head output `g` of the step that
//! produces frame `t + 1` by `e_{t+1}` before SPEC 9.5's update (leak, slow layer, mode origin and bound
//! unchanged). The process `m, u_t` does not depend on `a`, so a changed amplitude applies from the next
//! step on and gives the gains a stream started with it would have there.
//!
//! Config / State: [`ActivityConfig`] (the three config keys, validated once), [`ActivityState`] (every
//! row's level, AR(1) value, frame and key, allocated once, so a step allocates nothing).

use crate::error::Error;
use crate::latent::{latent_normal, splitmix64};

/// What a row's latent key is XORed with before hashing into its activity key ([`activity_key`]).
pub const KEY_SALT: u64 = 0xAC71_F17E_5EED_0003;

/// The largest `activity_between` / `activity_within` (log-sds).
pub const MAX_LOG_SD: f64 = 2.0;

/// The range of `activity_tau`, seconds.
pub const TAU_RANGE: (f64, f64) = (0.04, 600.0);

/// `activity_tau` when the config has none, seconds.
pub const DEFAULT_TAU: f64 = 2.0;

/// The gain is clamped into this range (a row never freezes and never runs away).
pub const GAIN_RANGE: (f64, f64) = (0.1, 4.0);

/// The largest amplitude `a` (the noise setting `activity`).
pub const MAX_AMPLITUDE: f32 = 4.0;

/// Frames per second of the AR(1) (the generators' rate, [`crate::landmarks::FPS`]).
const FPS: f64 = crate::landmarks::FPS as f64;

/// Draws per knot (`L = 2`: knot 0 gives `m` and `u_0`, knot `t >= 1` gives `n_t` in channel 0).
const CHANNELS: u64 = 2;

/// The activity key `k_a = mix(k ^ KEY_SALT)` of a row with latent key `k`.
#[inline]
pub fn activity_key(latent_key: u64) -> u64 {
    splitmix64(latent_key ^ KEY_SALT)
}

/// The config keys of the activity envelope (SPEC 9.9). Both log-sds 0 (the default) is no envelope.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActivityConfig {
    /// `s_b`, the log-sd of a row's level between rows (`activity_between`, in `[0, 2]`, absent = 0).
    pub between: f64,
    /// `s_w`, the log-sd of the level's variation within a row (`activity_within`, in `[0, 2]`, absent = 0).
    pub within: f64,
    /// `tau`, the time constant of that variation in seconds (`activity_tau`, in `[0.04, 600]`, absent = 2).
    pub tau: f64,
}

impl Default for ActivityConfig {
    fn default() -> Self {
        ActivityConfig::NONE
    }
}

impl ActivityConfig {
    /// No envelope (`s_b = s_w = 0`, `tau = 2`): what a file without the keys means.
    pub const NONE: ActivityConfig = ActivityConfig {
        between: 0.0,
        within: 0.0,
        tau: DEFAULT_TAU,
    };

    /// Whether the model has an envelope (`s_b` or `s_w` nonzero).
    pub fn is_on(&self) -> bool {
        self.between != 0.0 || self.within != 0.0
    }

    /// `rho = exp(-1 / (25 tau))`, the AR(1)'s coefficient per frame.
    pub fn rho(&self) -> f64 {
        (-1.0 / (self.tau * FPS)).exp()
    }

    /// Checks the ranges (`s_b`, `s_w` in `[0, 2]`, `tau` in `[0.04, 600]`, all finite).
    ///
    /// Errors: [`Error::BadMetadata`] (key `config`) naming the key and its range.
    pub fn validate(&self) -> Result<(), Error> {
        for (key, v, (lo, hi)) in [
            ("activity_between", self.between, (0.0, MAX_LOG_SD)),
            ("activity_within", self.within, (0.0, MAX_LOG_SD)),
            ("activity_tau", self.tau, TAU_RANGE),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err(range_error(key, lo, hi, &v.to_string()));
            }
        }
        Ok(())
    }

    /// The gain of a row with level `m` and AR(1) value `u` at amplitude `a`:
    /// `clamp(exp(a s_b m + a s_w u - (a s_w)^2), 0.1, 4)` in f64, rounded to f32.
    pub fn gain(&self, a: f32, m: f64, u: f64) -> f32 {
        let (sb, sw) = (a as f64 * self.between, a as f64 * self.within);
        (sb * m + sw * u - sw * sw)
            .exp()
            .clamp(GAIN_RANGE.0, GAIN_RANGE.1) as f32
    }
}

/// The error of a config key out of its range (`found` as the file spells it).
pub(crate) fn range_error(key: &str, lo: f64, hi: f64, found: &str) -> Error {
    Error::BadMetadata {
        key: "config",
        problem: format!("`{key}` must be a number in [{lo}, {hi}], found {found}"),
    }
}

/// Every row's envelope: its level `m`, AR(1) value `u_t` and the frame `t` it belongs to, and its
/// activity key. Built once for a generator's rows; nothing allocates afterwards.
#[derive(Clone, Debug)]
pub struct ActivityState {
    config: ActivityConfig,
    rho: f64,
    /// `sqrt(1 - rho^2)`, the innovation's weight.
    inn: f64,
    level: Vec<f64>,
    u: Vec<f64>,
    t: Vec<u64>,
    key: Vec<u64>,
}

impl ActivityState {
    /// State for `rows` rows of the envelope `config`; every row starts with the key of
    /// `latent_key(0, row)` ([`ActivityState::start`] with another key re-draws it).
    pub fn new(config: ActivityConfig, rows: usize) -> ActivityState {
        let rho = config.rho();
        let mut st = ActivityState {
            config,
            rho,
            inn: (1.0 - rho * rho).sqrt(),
            level: vec![0.0; rows],
            u: vec![0.0; rows],
            t: vec![0; rows],
            key: vec![0; rows],
        };
        for r in 0..rows {
            st.start(r, crate::latent::latent_key(0, r as u64));
        }
        st
    }

    /// The envelope's config.
    pub fn config(&self) -> &ActivityConfig {
        &self.config
    }

    /// Starts row `r` at frame 0 with latent key `latent_key`: `k_a = mix(k ^ KEY_SALT)`, `m = n(k_a,
    /// 0)[0]`, `u_0 = n(k_a, 0)[1]`.
    pub fn start(&mut self, r: usize, latent_key: u64) {
        let k = activity_key(latent_key);
        self.key[r] = k;
        self.level[r] = latent_normal(k, 0) as f64;
        self.u[r] = latent_normal(k, 1) as f64;
        self.t[r] = 0;
    }

    /// Gives row `r` a new latent key without restarting it: its level and `u` so far stay, the draws
    /// of the frames after its current one use the new activity key.
    pub fn rekey(&mut self, r: usize, latent_key: u64) {
        self.key[r] = activity_key(latent_key);
    }

    /// Row `r`'s activity key `k_a`.
    pub fn key(&self, r: usize) -> u64 {
        self.key[r]
    }

    /// Row `r`'s level `m`.
    pub fn level(&self, r: usize) -> f64 {
        self.level[r]
    }

    /// Row `r`'s AR(1) value `u_t` and its frame `t`.
    pub fn within(&self, r: usize) -> (f64, u64) {
        (self.u[r], self.t[r])
    }

    /// Moves row `r`'s AR(1) on to frame `t` (`u_t = rho u_{t-1} + sqrt(1 - rho^2) n(k_a, t)[0]` for
    /// each frame after its current one; nothing when `t` is not ahead: the process never goes back).
    pub fn advance_to(&mut self, r: usize, t: u64) {
        while self.t[r] < t {
            let j = self.t[r] + 1;
            let n = latent_normal(self.key[r], j.wrapping_mul(CHANNELS)) as f64;
            self.u[r] = self.rho * self.u[r] + self.inn * n;
            self.t[r] = j;
        }
    }

    /// The gain `e_t` of row `r` at frame `t` for amplitude `a` (moving its AR(1) on to `t` first, see
    /// [`ActivityState::advance_to`]); exactly 1 for `a = 0`.
    pub fn gain(&mut self, r: usize, t: u64, a: f32) -> f32 {
        self.advance_to(r, t);
        if a == 0.0 {
            return 1.0;
        }
        self.config.gain(a, self.level[r], self.u[r])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::latent::{latent_key, latent_normals};

    const CFG: ActivityConfig = ActivityConfig {
        between: 0.45,
        within: 0.6,
        tau: 1.0,
    };

    #[test]
    fn keys_and_draws_follow_spec_9_9() {
        assert_eq!(
            activity_key(7),
            splitmix64(7 ^ 0xAC71_F17E_5EED_0003),
            "SPEC 9.9 key"
        );
        let mut st = ActivityState::new(CFG, 2);
        let k = latent_key(5, 1);
        st.start(1, k);
        let ka = activity_key(k);
        assert_eq!(st.key(1), ka);
        let mut n = [0.0f32; 2];
        latent_normals(ka, 0, &mut n);
        assert_eq!((st.level(1), st.within(1)), (n[0] as f64, (n[1] as f64, 0)));
        // frames 1 and 2 by the formula (channel 0 of knots 1 and 2)
        let (rho, m, mut u) = ((-1.0f64 / 25.0).exp(), st.level(1), n[1] as f64);
        for t in 1..=2u64 {
            latent_normals(ka, t, &mut n);
            u = rho * u + (1.0 - rho * rho).sqrt() * n[0] as f64;
            let want = (0.45 * m + 0.6 * u - 0.6 * 0.6).exp().clamp(0.1, 4.0) as f32;
            assert_eq!(st.gain(1, t, 1.0), want, "frame {t}");
            assert_eq!(st.within(1), (u, t));
        }
        // row 0 keeps its default key
        assert_eq!(st.key(0), activity_key(latent_key(0, 0)));
    }

    #[test]
    fn amplitude_zero_is_one_and_the_process_ignores_the_amplitude() {
        let mut a = ActivityState::new(CFG, 1);
        let mut b = ActivityState::new(CFG, 1);
        for t in 1..50 {
            assert_eq!(a.gain(0, t, 0.0), 1.0);
            let e = b.gain(0, t, 2.0);
            assert!((0.1..=4.0).contains(&e));
        }
        assert_eq!(a.within(0), b.within(0), "u does not depend on a");
        // the process never goes back
        let u = a.within(0);
        a.advance_to(0, 3);
        assert_eq!(a.within(0), u);
    }

    #[test]
    fn rekeying_keeps_the_past_and_changes_the_future() {
        let mut a = ActivityState::new(CFG, 1);
        let mut b = ActivityState::new(CFG, 1);
        a.advance_to(0, 10);
        b.advance_to(0, 10);
        b.rekey(0, 99);
        assert_eq!(a.level(0), b.level(0));
        assert_eq!(a.within(0), b.within(0));
        a.advance_to(0, 11);
        b.advance_to(0, 11);
        assert_ne!(a.within(0), b.within(0));
    }

    #[test]
    fn config_ranges_are_checked_by_name() {
        assert!(CFG.validate().is_ok() && CFG.is_on());
        assert!(!ActivityConfig::NONE.is_on());
        assert_eq!(ActivityConfig::default(), ActivityConfig::NONE);
        for (c, key) in [
            (
                ActivityConfig {
                    between: 2.5,
                    ..CFG
                },
                "activity_between",
            ),
            (
                ActivityConfig {
                    within: -0.1,
                    ..CFG
                },
                "activity_within",
            ),
            (
                ActivityConfig {
                    within: f64::NAN,
                    ..CFG
                },
                "activity_within",
            ),
            (ActivityConfig { tau: 0.0, ..CFG }, "activity_tau"),
            (ActivityConfig { tau: 601.0, ..CFG }, "activity_tau"),
        ] {
            let e = c.validate().unwrap_err();
            assert!(
                matches!(&e, Error::BadMetadata { key: "config", problem } if problem.contains(key)),
                "{e}"
            );
        }
    }
}
