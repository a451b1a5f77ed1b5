//! The mode origin (SPEC 9.5): `m = 0` is today bit for bit (with and without a slow
//! layer, in the generator and the animator), the first token's modes are `(1 - m) a_0`, the shown state
//! stays absolute, teacher forcing subtracts the origin, and the setting applies at the next start. A
//! file's config key `mode_origin` is the model's own m: the default of every stream, which the setting
//! overrides.

mod common;
use common::{bits, face, fixture, with_slow};

use std::path::PathBuf;
use std::sync::Arc;

use headmotion::landmarks::FRAME;
use headmotion::weights::{self, ModelInfo, TensorSet};
use headmotion::{Animator, Generator, Model, NoiseSettings};

/// A face away from the mean: the template with its mouth stretched, so `a_0 != 0`.
fn unusual() -> [f32; FRAME] {
    let mut f = face().model_frame();
    for k in 48..68 {
        f[2 * k] = 0.5 + (f[2 * k] - 0.5) * 1.3;
        f[2 * k + 1] += 0.02;
    }
    f
}

fn start(model: &Arc<Model>, m: Option<f32>) -> Generator {
    let mut g = Generator::new(model.clone(), 1).unwrap();
    if let Some(m) = m {
        g.set_mode_origin(0, m);
    }
    let f = unusual();
    g.start_pair(0, [&f, &f], [&[0.0; FRAME]; 2], [&f, &f], None);
    g
}

/// Every row's frame, shown state, token and velocity for `n` steps, as bits.
fn trace(g: &mut Generator, n: usize) -> Vec<Vec<u32>> {
    let mut out = Vec::new();
    for _ in 0..n {
        g.step();
        for r in 0..2 {
            let mut v = bits(g.position(r));
            v.extend(bits(g.state(r)));
            v.extend(bits(g.token_state(r)));
            v.extend(bits(g.velocity(r)));
            out.push(v);
        }
    }
    out
}

const BASES: [&str; 4] = [
    "rnn-semantic.safetensors",
    "rnn-semantic-leak.safetensors",
    "rnn-semantic-delta.safetensors",
    "transformer-semantic.safetensors",
];

#[test]
fn zero_is_bit_identical_to_today_with_and_without_a_slow_layer() {
    for name in BASES {
        let base = fixture(name);
        for model in [base.clone(), with_slow(&base, 3)] {
            let today = trace(&mut start(&model, None), 60);
            assert_eq!(today, trace(&mut start(&model, Some(0.0)), 60), "{name}");
            assert_eq!(
                today,
                trace(&mut start(&model, Some(f32::NAN)), 60),
                "{name}"
            );
            assert_eq!(today, trace(&mut start(&model, Some(-3.0)), 60), "{name}");
        }
        // the animator: the default settings have m = 0
        let settings = NoiseSettings::default();
        assert_eq!(settings.mode_origin, None);
        assert_eq!(base.info().mode_origin, 0.0, "{name}: no config key");
        let run = |s: NoiseSettings| {
            let mut a = Animator::new(base.clone(), &face(), 5, s).unwrap();
            (0..40)
                .map(|_| a.step().iter().flatten().map(|v| v.to_bits()).collect())
                .collect::<Vec<Vec<u32>>>()
        };
        let off = run(settings);
        assert_eq!(off, run(settings), "{name}: replays");
        let zero = run(NoiseSettings {
            mode_origin: Some(0.0),
            ..settings
        });
        assert_eq!(off, zero, "{name}: Some(0) is the key-less model's own");
        let half = run(NoiseSettings {
            mode_origin: Some(0.5),
            ..settings
        });
        assert_ne!(off, half, "{name}: m = 0.5 changes the stream");
    }
}

#[test]
fn the_first_token_holds_the_modes_relative_to_the_origin() {
    for name in BASES {
        let model = fixture(name);
        let today = start(&model, None);
        let a0 = today.token_state(0).to_vec();
        assert!(a0[4..].iter().any(|v| v.abs() > 1e-3), "{name}: a_0 = 0");
        for m in [0.5f32, 1.0] {
            let g = start(&model, Some(m));
            assert_eq!(g.mode_origin(0), m);
            for r in 0..2 {
                let s0 = today.token_state(r);
                let tok = g.token_state(r);
                assert_eq!(&tok[..4], &s0[..4], "{name}: the pose part is unchanged");
                for i in 4..tok.len() {
                    assert_eq!(tok[i], s0[i] - m * s0[i], "{name} m {m} mode {i}");
                    if m == 1.0 {
                        assert_eq!(tok[i], 0.0);
                    }
                }
                // the shown state and the frame stay absolute, the velocity is unchanged
                assert_eq!(bits(g.state(r)), bits(s0), "{name}");
                assert_eq!(bits(g.position(r)), bits(today.position(r)));
                assert_eq!(bits(g.velocity(r)), bits(today.velocity(r)));
            }
        }
    }
}

#[test]
fn steps_show_token_plus_origin_and_teacher_forcing_subtracts_it() {
    let base = fixture("rnn-semantic.safetensors");
    for model in [base.clone(), with_slow(&base, 3)] {
        let mut g = start(&model, Some(1.0));
        let a0: Vec<f32> = g.state(0).to_vec();
        for _ in 0..5 {
            g.step();
            for r in 0..2 {
                let (t, s) = (g.state(r), g.token_state(r));
                let o = g.slow_offset(r).map(<[f32]>::to_vec);
                for i in 0..t.len() {
                    let oi = o.as_ref().map_or(0.0, |o| o[i]);
                    let og = if i >= 4 { a0[i] } else { 0.0 };
                    assert_eq!(s[i], t[i] - oi - og, "row {r} coordinate {i}");
                }
            }
        }
        // teacher-forcing the start frame itself: the token's modes are a_0 - o - a_0
        let f = unusual();
        let real: Vec<f32> = [f, f].concat();
        g.teacher_force(&real).unwrap();
        for r in 0..2 {
            let s = g.token_state(r);
            assert_eq!(bits(g.state(r)), bits(&a0), "the shown state is s(x)");
            let o = g.slow_offset(r).map(<[f32]>::to_vec);
            for i in 4..s.len() {
                let oi = o.as_ref().map_or(0.0, |o| o[i]);
                assert_eq!(s[i], a0[i] - oi - a0[i]);
            }
        }
    }
}

#[test]
fn the_setting_applies_at_the_next_start() {
    let model = fixture("rnn-semantic.safetensors");
    let mut g = start(&model, None);
    let mut today = start(&model, None);
    g.set_mode_origin(0, 1.0);
    assert_eq!(
        trace(&mut g, 10),
        trace(&mut today, 10),
        "mid-stream: nothing yet"
    );
    let f = unusual();
    g.start_pair(0, [&f, &f], [&[0.0; FRAME]; 2], [&f, &f], None);
    assert!(g.token_state(0)[4..].iter().all(|v| *v == 0.0));
    // landmark models ignore it
    let lm = fixture("rnn-gan.safetensors");
    let run = |m: f32| {
        let mut g = Generator::new(lm.clone(), 1).unwrap();
        g.set_mode_origin(0, m);
        g.start_pair(0, [&f, &f], [&[0.0; FRAME]; 2], [&f, &f], None);
        trace(&mut g, 10)
    };
    assert_eq!(run(0.0), run(1.0));
}

/// The keyed fixture (config `mode_origin` 0.5) read back and its tensors.
fn keyed() -> (ModelInfo, TensorSet) {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/rnn-semantic-origin.safetensors");
    weights::read(&std::fs::read(p).unwrap()).unwrap()
}

/// `info` written with the mode origin `m` (0 = no config key) and loaded again.
fn rewritten(info: &ModelInfo, t: &TensorSet, m: f32) -> Arc<Model> {
    let info = ModelInfo {
        mode_origin: m,
        ..info.clone()
    };
    let bytes = weights::write(&info, t, info.dtype);
    let model = Model::from_bytes(&bytes).unwrap();
    assert_eq!(model.info().mode_origin, m);
    assert_eq!(model.info().leak, info.leak);
    Arc::new(model)
}

/// Every character's frames of a 40-frame animation, as bits.
fn animate(model: &Arc<Model>, s: NoiseSettings) -> Vec<Vec<u32>> {
    let mut a = Animator::new(model.clone(), &face(), 5, s).unwrap();
    (0..40)
        .map(|_| a.step().iter().flatten().map(|v| v.to_bits()).collect())
        .collect()
}

#[test]
fn the_config_key_is_the_models_own_origin_and_the_setting_overrides_it() {
    let (info, t) = keyed();
    assert_eq!(info.mode_origin, 0.5, "the fixture's weights carry the key");
    let model = fixture("rnn-semantic-origin.safetensors");
    let plain = rewritten(&info, &t, 0.0);
    // the generator starts with the model's own, on every row
    let g = Generator::new(model.clone(), 3).unwrap();
    assert!((0..6).all(|r| g.mode_origin(r) == 0.5));
    assert!((0..6).all(|r| Generator::new(plain.clone(), 3).unwrap().mode_origin(r) == 0.0));
    // NaN is the model's own, not 0
    let mut g = Generator::new(model.clone(), 1).unwrap();
    g.set_mode_origin(0, f32::NAN);
    assert_eq!(g.mode_origin(0), 0.5);
    // the keyed model by default = the same weights without the key at m = 0.5, bit for bit
    assert_eq!(
        trace(&mut start(&model, None), 60),
        trace(&mut start(&plain, Some(0.5)), 60)
    );
    assert_eq!(
        trace(&mut start(&model, Some(0.0)), 60),
        trace(&mut start(&plain, None), 60)
    );
    // the animator: the default settings run the model as trained; Some(0) on the keyed file is the
    // default on the file without the key, and differs from the keyed default
    let d = NoiseSettings::default();
    let keyed_default = animate(&model, d);
    let zero = NoiseSettings {
        mode_origin: Some(0.0),
        ..d
    };
    let half = NoiseSettings {
        mode_origin: Some(0.5),
        ..d
    };
    assert_eq!(animate(&model, zero), animate(&plain, d));
    assert_ne!(keyed_default, animate(&model, zero));
    assert_eq!(keyed_default, animate(&plain, half));
    assert_eq!(keyed_default, animate(&model, half));
    // NoiseSettings::NONE keeps the model's own too
    assert_eq!(
        animate(&model, NoiseSettings::NONE),
        animate(
            &plain,
            NoiseSettings {
                mode_origin: Some(0.5),
                ..NoiseSettings::NONE
            }
        )
    );
}

#[test]
fn the_writer_round_trips_the_key() {
    let (info, t) = keyed();
    for m in [0.0f32, 0.25, 0.5, 1.0, 0.3] {
        let info = ModelInfo {
            mode_origin: m,
            ..info.clone()
        };
        let bytes = weights::write(&info, &t, info.dtype);
        let (back, t2) = weights::read(&bytes).unwrap();
        assert_eq!(back, info, "m {m}");
        assert_eq!(t2, t);
        // the key is written only when it is not 0 (absent = 0)
        let again = weights::write(&back, &t2, back.dtype);
        assert_eq!(again, bytes, "m {m}: a second round trip is byte-identical");
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let config: serde_json::Value =
            serde_json::from_str(&header.metadata().as_ref().unwrap()["config"]).unwrap();
        match config.get("mode_origin") {
            None => assert_eq!(m, 0.0),
            Some(v) => assert_eq!(v.as_f64().map(|x| x as f32), Some(m)),
        }
    }
}
