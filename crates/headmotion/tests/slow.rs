//! The slow layer (SPEC 9.8) in the generator, the animator and the weights file: amplitude 0 is the
//! model without it bit for bit, frame 0 is unchanged, keys replay, the shown state is the token's
//! plus the offset, teacher forcing subtracts it, and bad files are refused by name.

mod common;
use common::{face, fixture, frame_bits, run, start_template_pair, with_slow};

use std::sync::Arc;

use headmotion::slow::{self, SlowState};
use headmotion::weights::{random_tensors, write, write_raw_with, TensorSet};
use headmotion::{
    Animator, CharacterSpec, Crowd, Dtype, Error, Generator, Model, ModelConfig, ModelInfo,
    ModelKind, NoiseSettings, SlowConfig, SlowWeights, StateKind,
};

const BASES: [&str; 4] = [
    "rnn-semantic.safetensors",
    "rnn-semantic-leak.safetensors",
    "rnn-semantic-delta.safetensors",
    "transformer-semantic.safetensors",
];

#[test]
fn amplitude_zero_is_bit_identical_to_the_model_without_a_slow_layer() {
    for name in BASES {
        let base = fixture(name);
        let slow = with_slow(&base, 1);
        let off = NoiseSettings {
            slow: 0.0,
            ..NoiseSettings::default()
        };
        assert_eq!(
            run(&base, 3, NoiseSettings::default(), 80),
            run(&slow, 3, off, 80),
            "{name}: a = 0"
        );
        // gain 0 in the file is off too
        let mute = Arc::new(
            base.with_slow_layer(
                Some(SlowWeights::random(1, 4, 2)),
                SlowConfig { hold: 3, gain: 0.0 },
            )
            .unwrap(),
        );
        assert_eq!(
            run(&base, 4, NoiseSettings::default(), 40),
            run(&mute, 4, NoiseSettings::default(), 40),
            "{name}: g_0 = 0"
        );
        // and with a = 1 the face sways
        assert_ne!(
            run(&base, 3, NoiseSettings::default(), 40),
            run(&slow, 3, NoiseSettings::default(), 40),
            "{name}: a = 1 moves"
        );
    }
}

/// Starts pair 0 of `g` at the template face (partner shifted), both rows' reference the template.

#[test]
fn teacher_forcing_with_amplitude_zero_is_bit_identical_too() {
    for name in BASES {
        let base = fixture(name);
        let slow = with_slow(&base, 5);
        let mut a = Generator::new(base.clone(), 1).unwrap();
        let mut b = Generator::new(slow, 1).unwrap();
        b.set_slow(0, 0.0);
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
                let eq = |p: &[f32], q: &[f32]| {
                    p.iter()
                        .map(|v| v.to_bits())
                        .eq(q.iter().map(|v| v.to_bits()))
                };
                assert!(eq(a.position(r), b.position(r)), "{name} t {t} row {r}");
                assert!(eq(a.state(r), b.state(r)), "{name} t {t} row {r}");
                assert!(eq(a.velocity(r), b.velocity(r)), "{name} t {t} row {r}");
            }
        }
    }
}

#[test]
fn frame_zero_is_unchanged_and_the_shown_state_is_the_token_plus_the_offset() {
    let base = fixture("rnn-semantic.safetensors");
    let model = with_slow(&base, 7);
    let fm = model.face_model().unwrap().clone();
    let d = fm.width();
    let mut g = Generator::new(model, 1).unwrap();
    let mut plain = Generator::new(base, 1).unwrap();
    let (x0, x1) = start_template_pair(&mut g);
    start_template_pair(&mut plain);
    for r in 0..2 {
        assert_eq!(g.position(r), plain.position(r), "frame 0 row {r}");
        assert_eq!(g.state(r), plain.state(r), "S_0 row {r}");
        assert_eq!(g.slow_offset(r).unwrap(), vec![0.0; d], "o_0 = 0");
    }
    let mut moved = 0.0f32;
    for t in 1..=40u64 {
        let mut taps: Vec<(String, Vec<f32>)> = Vec::new();
        let mut tap = |s: &str, v: &[f32]| taps.push((s.to_string(), v.to_vec()));
        g.step_tapped(Some(&mut tap));
        let tap_of = |s: &str| taps.iter().find(|(n, _)| n == s).unwrap().1.clone();
        let (o, shown, state) = (tap_of("slow"), tap_of("shown"), tap_of("state"));
        assert_eq!(o.len(), 2 * d);
        for r in 0..2 {
            let off = g.slow_offset(r).unwrap();
            assert_eq!(&o[r * d..(r + 1) * d], off, "tap slow = o_{t}");
            assert_eq!(
                &shown[r * d..(r + 1) * d],
                g.state(r),
                "tap shown = state()"
            );
            assert_eq!(
                &state[r * d..(r + 1) * d],
                g.token_state(r),
                "tap state = token"
            );
            assert!(
                off[6..].iter().all(|v| *v == 0.0),
                "only S = 6 coordinates move"
            );
            for (i, o) in off.iter().enumerate() {
                let (tv, sv) = (g.state(r)[i], g.token_state(r)[i]);
                assert!((tv - (sv + o)).abs() <= 1e-6, "T = S + o at t {t}, {i}");
            }
            moved = moved.max(off[0].abs());
        }
        assert_eq!(g.frame_index(0), t);
    }
    assert!(moved > 1e-3, "the sway moves the pose ({moved})");
    // teacher forcing: the token takes s(x; P_r) - o, the shown state s(x; P_r)
    let real: Vec<f32> = x0.iter().chain(&x1).copied().collect();
    g.teacher_force(&real).unwrap();
    let mut want = vec![0.0f32; d];
    fm.encode(&x1, &g.reference_pose(1).unwrap(), &mut want);
    assert_eq!(g.state(1), want.as_slice());
    let off = g.slow_offset(1).unwrap().to_vec();
    for i in 0..d {
        assert_eq!(g.token_state(1)[i], want[i] - off[i]);
    }
}

#[test]
fn seeds_replay_rows_differ_and_the_amplitude_scales_the_offset() {
    let model = with_slow(&fixture("rnn-semantic.safetensors"), 9);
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
    // a crowd on two threads gives the frames of one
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
    // the offset is linear in the amplitude: a = 2 is exactly twice a = 1
    let mut g1 = Generator::new(model.clone(), 1).unwrap();
    let mut g2 = Generator::new(model.clone(), 1).unwrap();
    start_template_pair(&mut g1);
    start_template_pair(&mut g2);
    g2.set_slow(0, 2.0);
    assert_eq!(g2.slow_scale(1), 2.0);
    g1.step();
    g2.step();
    let (o1, o2) = (g1.slow_offset(0).unwrap(), g2.slow_offset(0).unwrap());
    assert!(o1.iter().zip(o2).all(|(a, b)| 2.0 * a == *b));
    assert_ne!(g1.slow_offset(0), g1.slow_offset(1), "rows differ");
    // out-of-range amplitudes are clamped, NaN is 1
    g2.set_slow(0, f32::NAN);
    assert_eq!(g2.slow_scale(0), 1.0);
    g2.set_slow(0, 9.0);
    assert_eq!(g2.slow_scale(0), 4.0);
}

#[test]
fn latent_keys_restart_the_layer_at_frame_zero_and_rekey_it_later() {
    let model = with_slow(&fixture("rnn-semantic-latent.safetensors"), 3);
    let w = model.slow_layer().unwrap().clone();
    let keys = [
        headmotion::latent::latent_key(8, 0),
        headmotion::latent::latent_key(8, 1),
    ];
    // set_latent right after start_pair: as if started with the keys
    let mut a = Generator::new(model.clone(), 1).unwrap();
    start_template_pair(&mut a);
    a.set_latent(0, keys, 1.0);
    let mut reference = SlowState::new(&w, 5, 2).unwrap();
    reference.start(&w, 1, keys[1]);
    let mut o = vec![0.0f32; 6];
    for t in 1..=30u64 {
        a.step();
        reference.offset(&w, 1, t, 1.0, &mut o);
        assert_eq!(&a.slow_offset(1).unwrap()[..6], o.as_slice(), "frame {t}");
    }
    // later: the process continues (the drawn knots stay), only new knots use the new key
    let mut b = a.clone();
    b.set_latent(0, [1, 2], 1.0);
    for t in 31..=60u64 {
        a.step();
        b.step();
        let same = a.slow_offset(1) == b.slow_offset(1);
        // frames 31..=35 interpolate knots 6 and 7, drawn before the re-key (knot 7 at frame 30)
        if t <= 35 {
            assert!(same, "frame {t}: knots drawn before the re-key are kept");
        }
        if t == 60 {
            assert!(!same, "new knots follow the new key");
        }
    }
    assert_eq!(
        slow::slow_key(2),
        SlowState::new(&w, 5, 2)
            .map(|mut s| {
                s.rekey(0, 2);
                s.key(0)
            })
            .unwrap()
    );
}

fn semantic(kind: ModelKind) -> (ModelInfo, TensorSet) {
    let cfg = ModelConfig::cpu(kind).with_state(StateKind::Semantic { modes: 6 });
    let mut t = random_tensors(&cfg, 5);
    for (name, (_, v)) in t.iter_mut() {
        if name.starts_with("out.fc3") || name.starts_with("head.fc2") {
            v.iter_mut().for_each(|x| *x *= 0.01); // a calm random head
        }
    }
    (ModelInfo::new(cfg), t)
}

#[test]
fn files_with_a_slow_layer_round_trip_in_f32_and_f16() {
    for kind in [ModelKind::Rnn, ModelKind::Transformer] {
        let (mut info, mut t) = semantic(kind);
        let plain = Model::from_bytes(&write(&info, &t, Dtype::F32)).unwrap();
        assert!(plain.slow_layer().is_none(), "no tensors, no layer");
        assert_eq!(plain.info().slow, SlowConfig::default());
        let w = SlowWeights::random(3, 5, 4);
        w.insert_tensors(&mut t);
        info.slow = SlowConfig {
            hold: 7,
            gain: 0.75,
        };
        for dtype in [Dtype::F32, Dtype::F16] {
            let bytes = write(&info, &t, dtype);
            let m = Model::from_bytes(&bytes).unwrap();
            assert_eq!(
                m.slow_layer(),
                Some(&w),
                "{kind:?} {dtype:?}: F32 even in an f16 file"
            );
            assert_eq!(m.info().slow, info.slow);
            assert_eq!(m.info().dtype, dtype);
            let mut a = Animator::new(m, &face(), 1, NoiseSettings::default()).unwrap();
            for _ in 0..20 {
                assert!(a.step().iter().flatten().all(|v| v.is_finite()));
            }
        }
    }
}

fn load(info: &ModelInfo, t: &TensorSet) -> Result<Model, Error> {
    Model::from_bytes(&write(info, t, Dtype::F32))
}

#[test]
fn bad_slow_layers_are_refused_with_named_errors() {
    let (info, mut t) = semantic(ModelKind::Rnn);
    SlowWeights::random(2, 4, 1).insert_tensors(&mut t);
    assert!(load(&info, &t).is_ok());
    for missing in slow::TENSORS {
        let mut u = t.clone();
        u.remove(missing);
        let e = load(&info, &u).unwrap_err();
        assert!(
            matches!(e, Error::SlowLayerIncomplete { missing: m } if m == missing),
            "{missing}: {e}"
        );
        assert!(e.to_string().contains("all three"), "{e}");
    }
    let mut big = t.clone();
    big.get_mut("slow.a").unwrap().1[3] = 11.0;
    assert!(matches!(
        load(&info, &big),
        Err(Error::SlowCoefficient { index: 3, .. })
    ));
    let mut nan = t.clone();
    nan.get_mut("slow.init").unwrap().1[5] = f32::INFINITY;
    assert!(matches!(
        load(&info, &nan),
        Err(Error::NonFinite { index: 5, .. })
    ));
    let mut shape = t.clone();
    shape.get_mut("slow.chol").unwrap().0 = vec![4, 2, 2];
    assert!(matches!(load(&info, &shape), Err(Error::WrongShape { .. })));
    // wider than the state (D = 10)
    let mut wide = t.clone();
    SlowWeights::random(1, 11, 1).insert_tensors(&mut wide);
    let e = load(&info, &wide).unwrap_err();
    assert!(
        matches!(
            e,
            Error::SlowLayerSize {
                width: 11,
                state_width: 10,
                ..
            }
        ),
        "{e}"
    );
    // F16 slow tensors
    let meta = |info: &ModelInfo, t: &TensorSet| {
        let bytes = write(info, t, Dtype::F32);
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        header.metadata().clone().unwrap().into_iter().collect()
    };
    let half = write_raw_with(&meta(&info, &t), &t, &|n| {
        if n == "slow.chol" {
            Dtype::F16
        } else {
            Dtype::F32
        }
    });
    let e = Model::from_bytes(&half).unwrap_err();
    assert!(
        matches!(&e, Error::FaceModelDtype { name, .. } if name == "slow.chol"),
        "{e}"
    );
    // config keys out of range
    for (key, value) in [
        ("slow_hold", serde_json::json!(0)),
        ("slow_hold", serde_json::json!(1001)),
        ("slow_hold", serde_json::json!(2.5)),
        ("slow_gain", serde_json::json!(4.5)),
        ("slow_gain", serde_json::json!(-0.1)),
        ("slow_gain", serde_json::json!("1")),
    ] {
        let mut m: std::collections::BTreeMap<String, String> = meta(&info, &t);
        let mut c: serde_json::Value = serde_json::from_str(&m["config"]).unwrap();
        c[key] = value.clone();
        m.insert("config".into(), c.to_string());
        let e = Model::from_bytes(&write_raw_with(&m, &t, &|_| Dtype::F32)).unwrap_err();
        assert!(
            matches!(&e, Error::BadMetadata { key: "config", problem } if problem.contains(key)),
            "{key} = {value}: {e}"
        );
    }
    // a landmark model has no slow layer
    let cfg = ModelConfig::cpu(ModelKind::Rnn);
    let mut lm = random_tensors(&cfg, 2);
    SlowWeights::random(1, 2, 1).insert_tensors(&mut lm);
    let e = load(&ModelInfo::new(cfg), &lm).unwrap_err();
    assert!(matches!(e, Error::UnexpectedTensor { .. }), "{e}");
    let m = Model::random(cfg, 1).unwrap();
    assert!(matches!(
        m.with_slow_layer(Some(SlowWeights::random(1, 2, 1)), SlowConfig::default()),
        Err(Error::SlowLayerSize { state_width: 0, .. })
    ));
}
