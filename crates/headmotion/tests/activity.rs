//! The activity envelope (SPEC 9.9) in the generator and the animator: amplitude 0 (or no envelope) is
//! the model without it bit for bit, the gain multiplies the head output, it depends only on the row's
//! key and frame (so teacher forcing and a changed amplitude keep its clock), keys restart it at frame 0
//! and re-key it later, and its statistics are those of the process.

mod common;
use common::{face, fixture, frame_bits, run, start_template_pair};

use std::sync::Arc;

use headmotion::activity::{activity_key, ActivityState};
use headmotion::latent::latent_key;
use headmotion::{ActivityConfig, CharacterSpec, Crowd, Generator, Model, NoiseSettings};

const ACT: ActivityConfig = ActivityConfig {
    between: 0.45,
    within: 0.6,
    tau: 1.0,
};

fn with_activity(base: &Model, config: ActivityConfig) -> Arc<Model> {
    Arc::new(base.with_activity(config).unwrap())
}

fn activity(a: f32) -> NoiseSettings {
    NoiseSettings {
        activity: a,
        ..NoiseSettings::default()
    }
}

/// Semantic velocity heads: plain, leaky, Transformer, with a slow layer, with a mode origin.
const BASES: [&str; 5] = [
    "rnn-semantic.safetensors",
    "rnn-semantic-leak.safetensors",
    "transformer-semantic.safetensors",
    "rnn-semantic-slow.safetensors",
    "rnn-semantic-origin.safetensors",
];

#[test]
fn amplitude_zero_is_bit_identical_to_the_model_without_an_envelope() {
    for name in BASES {
        let base = fixture(name);
        let act = with_activity(&base, ACT);
        let plain = run(&base, 3, NoiseSettings::default(), 80);
        assert_eq!(plain, run(&act, 3, activity(0.0), 80), "{name}: a = 0");
        // a model without an envelope ignores the setting
        assert_eq!(
            plain,
            run(&base, 3, activity(3.0), 80),
            "{name}: no envelope"
        );
        // and with a = 1 the motion changes
        assert_ne!(
            plain,
            run(&act, 3, activity(1.0), 80),
            "{name}: a = 1 moves"
        );
        // both log-sds 0 (whatever tau) is no envelope
        let off = with_activity(
            &base,
            ActivityConfig {
                tau: 0.5,
                ..ActivityConfig::NONE
            },
        );
        assert!(!Generator::new(off.clone(), 1).unwrap().has_activity());
        assert_eq!(
            plain,
            run(&off, 3, activity(2.0), 80),
            "{name}: s_b = s_w = 0"
        );
    }
}

fn same_bits(p: &[f32], q: &[f32]) -> bool {
    p.iter()
        .map(|v| v.to_bits())
        .eq(q.iter().map(|v| v.to_bits()))
}

#[test]
fn teacher_forcing_with_amplitude_zero_is_bit_identical_too() {
    for name in BASES {
        let base = fixture(name);
        let mut a = Generator::new(base.clone(), 1).unwrap();
        let mut b = Generator::new(with_activity(&base, ACT), 1).unwrap();
        b.set_activity(0, 0.0);
        let (x0, x1) = start_template_pair(&mut a);
        start_template_pair(&mut b);
        for t in 0..60 {
            a.step();
            b.step();
            if t % 7 < 2 {
                let real: Vec<f32> = x0.iter().chain(&x1).map(|v| v + 0.001 * t as f32).collect();
                a.teacher_force(&real).unwrap();
                b.teacher_force(&real).unwrap();
            }
            for r in 0..2 {
                assert!(
                    same_bits(a.position(r), b.position(r)),
                    "{name} t {t} row {r}"
                );
                assert!(same_bits(a.state(r), b.state(r)), "{name} t {t} row {r}");
                assert!(
                    same_bits(a.velocity(r), b.velocity(r)),
                    "{name} t {t} row {r}"
                );
            }
            assert_eq!(b.activity_gain(0), Some(1.0), "a = 0: gain 1");
        }
        assert_eq!(a.activity_gain(0), None, "{name}: no envelope, no gain");
    }
}

#[test]
fn the_gain_multiplies_the_head_output_before_the_update() {
    let base = fixture("rnn-semantic.safetensors");
    let model = with_activity(&base, ACT);
    let d = model.config().width();
    let mut g = Generator::new(model, 1).unwrap();
    start_template_pair(&mut g);
    assert_eq!(g.activity_gain(0), Some(1.0), "1 after a start");
    let (mut seen, mut free) = ([f32::NAN; 2], 0);
    for t in 1..=30u64 {
        let mut taps: Vec<(String, Vec<f32>)> = Vec::new();
        let mut tap = |s: &str, v: &[f32]| taps.push((s.to_string(), v.to_vec()));
        let prev: Vec<Vec<f32>> = (0..2).map(|r| g.token_state(r).to_vec()).collect();
        g.step_tapped(Some(&mut tap));
        let heads: Vec<&Vec<f32>> = taps
            .iter()
            .filter(|(n, _)| n == "head")
            .map(|(_, v)| v)
            .collect();
        assert_eq!(heads.len(), 2, "the network's head, then the gained one");
        let e = &taps.iter().find(|(n, _)| n == "activity").unwrap().1;
        assert_eq!(e.len(), 2);
        for r in 0..2 {
            assert_eq!(
                Some(e[r]),
                g.activity_gain(r),
                "tap activity = activity_gain"
            );
            assert!((0.1..=4.0).contains(&e[r]));
            for i in 0..d {
                assert_eq!(
                    heads[1][r * d + i],
                    e[r] * heads[0][r * d + i],
                    "e g at t {t}"
                );
            }
            // leak 1: where the bound does not engage, the state moves by e g
            if !g.bound_engaged_last_step(r) {
                free += 1;
                for i in 0..d {
                    let want = prev[r][i] + heads[1][r * d + i];
                    assert_eq!(g.token_state(r)[i], want, "t {t} row {r} coordinate {i}");
                }
            }
            seen[r] = e[r];
        }
        assert_eq!(g.frame_index(0), t);
    }
    assert_ne!(seen[0], seen[1], "rows differ");
    assert!(free > 0, "some steps left the bound alone");
}

#[test]
fn the_gain_depends_on_key_and_frame_only_and_the_amplitude_applies_at_once() {
    let model = with_activity(&fixture("rnn-semantic-leak.safetensors"), ACT);
    let mut one = Generator::new(model.clone(), 1).unwrap();
    let mut late = Generator::new(model.clone(), 1).unwrap();
    let mut forced = Generator::new(model.clone(), 1).unwrap();
    let (x0, x1) = start_template_pair(&mut one);
    start_template_pair(&mut late);
    start_template_pair(&mut forced);
    late.set_activity(0, 0.0);
    assert_eq!(late.activity_scale(1), 0.0);
    let real: Vec<f32> = x0.iter().chain(&x1).copied().collect();
    for t in 1..=60u64 {
        if t == 11 {
            late.set_activity(0, 1.0); // from the next step on
        }
        one.step();
        late.step();
        forced.step();
        forced.teacher_force(&real).unwrap();
        for r in 0..2 {
            let e = one.activity_gain(r);
            assert_eq!(
                forced.activity_gain(r),
                e,
                "teacher forcing keeps the clock (t {t})"
            );
            if t >= 11 {
                assert_eq!(late.activity_gain(r), e, "a applies at once (t {t})");
            } else {
                assert_eq!(late.activity_gain(r), Some(1.0));
            }
        }
    }
    // the gains are ActivityState's for the rows' default keys
    let mut st = ActivityState::new(ACT, 2);
    let mut g = Generator::new(model.clone(), 1).unwrap();
    start_template_pair(&mut g);
    g.set_activity(0, 2.0);
    for t in 1..=20u64 {
        g.step();
        for r in 0..2 {
            assert_eq!(g.activity_gain(r), Some(st.gain(r, t, 2.0)), "t {t}");
        }
    }
    assert_eq!(st.key(1), activity_key(latent_key(0, 1)));
    // out-of-range amplitudes are clamped, NaN is 1
    g.set_activity(0, f32::NAN);
    assert_eq!(g.activity_scale(0), 1.0);
    g.set_activity(0, 9.0);
    assert_eq!(g.activity_scale(1), 4.0);
}

#[test]
fn latent_keys_restart_the_envelope_at_frame_zero_and_rekey_it_later() {
    let model = with_activity(&fixture("rnn-semantic-latent.safetensors"), ACT);
    let keys = [latent_key(8, 0), latent_key(8, 1)];
    let mut a = Generator::new(model.clone(), 1).unwrap();
    start_template_pair(&mut a);
    a.set_latent(0, keys, 1.0);
    let mut want = ActivityState::new(ACT, 2);
    want.start(1, keys[1]);
    assert_eq!(a.activity_state().unwrap().key(1), activity_key(keys[1]));
    for t in 1..=30u64 {
        a.step();
        assert_eq!(a.activity_gain(1), Some(want.gain(1, t, 1.0)), "frame {t}");
    }
    // later: the level and u so far stay, only the draws after frame 30 use the new key
    let mut b = a.clone();
    b.set_latent(0, [1, 2], 1.0);
    let st = b.activity_state().unwrap();
    assert_eq!(st.level(1), a.activity_state().unwrap().level(1));
    assert_eq!(st.within(1), a.activity_state().unwrap().within(1));
    assert_eq!(st.key(1), activity_key(2));
    a.step();
    b.step();
    assert_ne!(
        a.activity_gain(1),
        b.activity_gain(1),
        "new draws follow the new key"
    );
}

#[test]
fn seeds_replay_characters_differ_and_threads_agree() {
    let model = with_activity(&fixture("rnn-semantic.safetensors"), ACT);
    let set = NoiseSettings::default();
    assert_eq!(
        run(&model, 11, set, 60),
        run(&model, 11, set, 60),
        "same seed, same bytes"
    );
    assert_ne!(
        run(&model, 11, set, 60),
        run(&model, 12, set, 60),
        "seeds differ"
    );
    assert_ne!(run(&model, 11, set, 60), run(&model, 11, activity(2.0), 60));
    // NONE turns it off
    assert_eq!(
        run(&model, 5, NoiseSettings::NONE, 30),
        run(
            &fixture("rnn-semantic.safetensors"),
            5,
            NoiseSettings::NONE,
            30
        )
    );
    let specs: Vec<_> = (0..4).map(|s| CharacterSpec::new(face(), s)).collect();
    let mut one = Crowd::new(model.clone(), specs.clone()).unwrap();
    let mut two = Crowd::with_threads(model.clone(), specs, 2).unwrap();
    for _ in 0..30 {
        one.step();
        two.step();
    }
    for i in 0..4 {
        assert_eq!(
            frame_bits(one.frame(i)),
            frame_bits(two.frame(i)),
            "character {i}"
        );
    }
}

/// Gains `(rows, frames)` of frames `1..=frames` for rows keyed `latent_key(9, r)` (the keys of
/// `tests/python/test_activity.py::test_gain_statistics_match_the_process`).
fn gains(config: ActivityConfig, rows: usize, frames: u64) -> Vec<Vec<f64>> {
    let mut st = ActivityState::new(config, rows);
    (0..rows)
        .map(|r| {
            st.start(r, latent_key(9, r as u64));
            (1..=frames).map(|t| st.gain(r, t, 1.0) as f64).collect()
        })
        .collect()
}

#[test]
fn gain_statistics_match_the_process() {
    const ROWS: usize = 400;
    const FRAMES: u64 = 500;
    let (sb, sw, tau) = (0.4, 0.3, 0.5);
    let cfg = ActivityConfig {
        between: sb,
        within: sw,
        tau,
    };
    let e = gains(cfg, ROWS, FRAMES);
    assert!(
        e.iter().flatten().all(|v| (0.1..=4.0).contains(v)),
        "inside the clamp"
    );
    // the mean squared gain is 1 without a between part (the median row's power is kept)
    let flat = gains(
        ActivityConfig {
            between: 0.0,
            ..cfg
        },
        ROWS,
        FRAMES,
    );
    let n = (ROWS as u64 * FRAMES) as f64;
    let e2 = flat.iter().flatten().map(|v| v * v).sum::<f64>() / n;
    assert!((e2 - 1.0).abs() < 0.05, "mean e^2 = {e2}");
    // the row means of log e spread by s_b (plus what is left of the within part over 500 frames)
    let le: Vec<Vec<f64>> = e
        .iter()
        .map(|r| r.iter().map(|v| v.ln()).collect())
        .collect();
    let means: Vec<f64> = le
        .iter()
        .map(|r| r.iter().sum::<f64>() / FRAMES as f64)
        .collect();
    let mm = means.iter().sum::<f64>() / ROWS as f64;
    let sd = (means.iter().map(|m| (m - mm) * (m - mm)).sum::<f64>() / ROWS as f64).sqrt();
    let want_sd = sb.hypot(sw * (2.0 * tau * 25.0 / FRAMES as f64).sqrt());
    assert!((sd - want_sd).abs() < 0.06, "level sd {sd} vs {want_sd}");
    // the within part is an AR(1) with rho = exp(-1 / (25 tau))
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (r, m) in le.iter().zip(&means) {
        for k in 1..r.len() {
            num += (r[k] - m) * (r[k - 1] - m);
            den += (r[k - 1] - m) * (r[k - 1] - m);
        }
    }
    let rho = num / den;
    let want_rho = (-1.0 / (25.0 * tau)).exp();
    assert!(
        (rho - want_rho).abs() < 0.02,
        "lag-1 autocorrelation {rho} vs {want_rho}"
    );
    eprintln!(
        "mean e^2 {e2:.4} (s_b 0), level sd {sd:.3} ({want_sd:.3}), lag-1 rho {rho:.4} ({want_rho:.4})"
    );
    // counter-based: a row alone gives the same gains
    let mut one = ActivityState::new(cfg, 1);
    one.start(0, latent_key(9, 7));
    let again: Vec<f64> = (1..=FRAMES).map(|t| one.gain(0, t, 1.0) as f64).collect();
    assert_eq!(again, e[7]);
}
