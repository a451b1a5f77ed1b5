//! Behaviour of the public API: pair mixing is real, causality, determinism and batch independence,
//! face coordinates, resets and settings, bad arguments.

use std::path::PathBuf;
use std::sync::Arc;

use headmotion::landmarks::{template_face, FRAME};
use headmotion::{
    Animator, CharacterSpec, Crowd, Error, Face, Generator, KvStorage, Model, ModelConfig,
    ModelKind, NoiseSettings, StateKind,
};

fn fixture(name: &str) -> Arc<Model> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name);
    Arc::new(Model::load(p).unwrap())
}

fn models() -> Vec<(&'static str, Arc<Model>)> {
    let mut small_tf = ModelConfig::cpu(ModelKind::Transformer);
    if let ModelConfig::Transformer(t) = &mut small_tf {
        t.context = 8;
    }
    vec![
        ("rnn fixture", fixture("rnn-gan.safetensors")),
        (
            "transformer fixture",
            fixture("transformer-window.safetensors"),
        ),
        (
            "rnn cpu random",
            Arc::new(Model::random(ModelConfig::cpu(ModelKind::Rnn), 5).unwrap()),
        ),
        (
            "transformer cpu random W8",
            Arc::new(Model::random(small_tf, 6).unwrap()),
        ),
        ("rnn semantic fixture", fixture("rnn-semantic.safetensors")),
        (
            "transformer semantic fixture",
            fixture("transformer-semantic.safetensors"),
        ),
        (
            "rnn cpu random semantic K12",
            Arc::new(
                Model::random(
                    ModelConfig::cpu(ModelKind::Rnn).with_state(StateKind::Semantic { modes: 12 }),
                    7,
                )
                .unwrap(),
            ),
        ),
    ]
}

fn pixel_face(shift: f32) -> Face {
    let p = template_face().map(|q| [q[0] * 720.0 + 100.0 + shift, q[1] * 540.0 + 40.0]);
    Face::from_points(&p).unwrap()
}

fn frame(f: &[f32]) -> [f32; FRAME] {
    f.try_into().unwrap()
}

#[test]
fn changing_the_partner_changes_the_output_only_with_pair_mixing() {
    let face = Face::normalised(&template_face()).unwrap().model_frame();
    let mut other = face;
    for v in other.iter_mut().step_by(2) {
        *v += 0.1;
    }
    for (name, model) in models()
        .into_iter()
        .chain([("rnn nomix", fixture("rnn-nomix.safetensors"))])
    {
        let mixing = model.config().pair_mixing();
        let run = |partner: &[f32; FRAME]| {
            let mut g = Generator::new(model.clone(), 1).unwrap();
            g.start_pair(
                0,
                [&face, partner],
                [&[0.0; FRAME], &[0.0; FRAME]],
                [&face, &face],
                None,
            );
            let mut out = Vec::new();
            for _ in 0..5 {
                g.step();
                out.extend_from_slice(g.position(0));
            }
            out
        };
        let (a, b) = (run(&face), run(&other));
        if mixing {
            assert_ne!(a, b, "{name}: the partner has no influence");
        } else {
            assert_eq!(
                a, b,
                "{name}: without pair mixing the partner must not matter"
            );
        }
    }
}

#[test]
fn future_inputs_never_change_past_outputs() {
    for (name, model) in models() {
        let run = |perturb_at: usize| {
            let mut g = Generator::new(model.clone(), 1).unwrap();
            let f0 = Face::normalised(&template_face()).unwrap().model_frame();
            g.start_pair(
                0,
                [&f0, &f0],
                [&[0.001; FRAME], &[-0.001; FRAME]],
                [&f0, &f0],
                None,
            );
            let mut out = Vec::new();
            for t in 0..20 {
                g.step();
                out.push(g.position(0).to_vec());
                // teacher-force a slightly different "real" frame from `perturb_at` on
                let mut real = Vec::new();
                for r in 0..2 {
                    let mut p = frame(g.position(r));
                    if t >= perturb_at {
                        p[7] += 0.05;
                    }
                    real.extend_from_slice(&p);
                }
                g.teacher_force(&real).unwrap();
            }
            out
        };
        let (a, b) = (run(usize::MAX), run(10));
        assert_eq!(
            a[..11],
            b[..11],
            "{name}: outputs up to the perturbation changed"
        );
        assert_ne!(
            a[11..],
            b[11..],
            "{name}: the perturbation had no effect at all"
        );
    }
}

#[test]
fn same_seed_same_frames_whatever_shares_the_batch() {
    for (name, model) in models() {
        let face = pixel_face(0.0);
        let alone = {
            let mut c =
                Crowd::new(model.clone(), vec![CharacterSpec::new(face.clone(), 42)]).unwrap();
            (0..30)
                .map(|_| {
                    c.step();
                    *c.frame(0)
                })
                .collect::<Vec<_>>()
        };
        let specs = (0..13)
            .map(|i| {
                if i == 9 {
                    CharacterSpec::new(face.clone(), 42)
                } else {
                    CharacterSpec::new(pixel_face(i as f32 * 3.0), i)
                }
            })
            .collect();
        let mut crowd = Crowd::new(model.clone(), specs).unwrap();
        let mut shared = Vec::new();
        for _ in 0..30 {
            crowd.step();
            shared.push(*crowd.frame(9));
        }
        assert_eq!(
            alone, shared,
            "{name}: a character's frames depend on its batch"
        );
        let mut a = Animator::new(model.clone(), &face, 42, NoiseSettings::default()).unwrap();
        let again: Vec<_> = (0..30).map(|_| *a.step()).collect();
        assert_eq!(alone, again, "{name}: animator differs from a crowd of one");
        let mut b = Animator::new(model.clone(), &face, 43, NoiseSettings::default()).unwrap();
        let other: Vec<_> = (0..30).map(|_| *b.step()).collect();
        assert_ne!(alone, other, "{name}: the seed has no effect");
    }
}

#[test]
fn animator_streams_in_face_coordinates_and_resets() {
    let model = fixture("rnn-gan.safetensors");
    let face = pixel_face(0.0);
    let mut a = Animator::new(model.clone(), &face, 1, NoiseSettings::default()).unwrap();
    assert_eq!(a.frame_index(), 0);
    for (p, q) in a.frame().iter().zip(face.points()) {
        assert!(
            (p[0] - q[0]).abs() < 1e-2 && (p[1] - q[1]).abs() < 1e-2,
            "frame 0 is the reference"
        );
    }
    let first: Vec<_> = (0..50).map(|_| *a.step()).collect();
    assert_eq!(a.frame_index(), 50);
    for (f, m) in [(a.frame(), a.frame_model())] {
        for (p, q) in f.iter().zip(m.iter()) {
            let back = a.face().from_model(*q);
            assert!((p[0] - back[0]).abs() < 1e-3 && (p[1] - back[1]).abs() < 1e-3);
        }
    }
    // pixel output: the face stays near where it was (the tiny random model barely moves)
    assert!(first
        .iter()
        .flatten()
        .all(|p| p[0].is_finite() && p[1].is_finite()));
    a.reset(1);
    assert_eq!(a.frame_index(), 0);
    let again: Vec<_> = (0..50).map(|_| *a.step()).collect();
    assert_eq!(first, again, "reset with the same seed replays the stream");
    // settings apply at the next reset, sanitized
    a.set_settings(NoiseSettings {
        flip_prob: 7.0,
        rescale_min: f32::NAN,
        translate: -1.0,
        init_vel: 0.0,
        latent: 9.0,
        slow: -2.0,
        activity: 7.5,
        mode_origin: Some(f32::NAN),
    });
    assert_eq!(a.settings(), NoiseSettings::default());
    a.reset(1);
    assert_eq!(
        a.settings(),
        NoiseSettings {
            flip_prob: 1.0,
            rescale_min: 0.8,
            translate: 0.0,
            init_vel: 0.0,
            latent: 4.0,
            slow: 0.0,
            activity: 4.0,
            mode_origin: None,
        }
    );
    let partner_model = *a.partner_model();
    // flipped partner with no translation: mirrored about x = 0.5 (then rescaled about the centre)
    let mirrored = headmotion::landmarks::mirror_frame(&a.face().model_frame());
    let cx = |f: &[[f32; 2]; 68]| f.iter().map(|p| p[0]).sum::<f32>() / 68.0;
    let mx: f32 = mirrored.iter().step_by(2).sum::<f32>() / 68.0;
    assert!((cx(&partner_model) - (0.5 + (mx - 0.5) * 0.9)).abs() < 0.05);
}

#[test]
fn extreme_settings_and_long_streams_stay_finite() {
    let model = fixture("transformer-window.safetensors");
    let extreme = NoiseSettings {
        flip_prob: f32::INFINITY,
        rescale_min: -1e9,
        translate: 1e9,
        init_vel: 1e9,
        latent: f32::NEG_INFINITY,
        slow: f32::INFINITY,
        activity: f32::INFINITY,
        mode_origin: Some(f32::INFINITY),
    };
    let mut a = Animator::new(model, &pixel_face(0.0), u64::MAX, extreme).unwrap();
    for _ in 0..2000 {
        let f = a.step();
        assert!(f.iter().all(|p| p[0].is_finite() && p[1].is_finite()));
    }
    assert_eq!(a.frame_index(), 2000);
}

#[test]
fn bad_arguments_are_errors() {
    let model = fixture("rnn-gan.safetensors");
    assert!(matches!(
        Crowd::new(model.clone(), vec![]),
        Err(Error::EmptyCrowd)
    ));
    let mut c = Crowd::new(model.clone(), vec![CharacterSpec::new(pixel_face(0.0), 0)]).unwrap();
    assert!(matches!(c.reset(1, 0), Err(Error::BadArgument(_))));
    assert!(matches!(
        c.set_settings(5, NoiseSettings::default()),
        Err(Error::BadArgument(_))
    ));
    assert!(matches!(
        Generator::new(model.clone(), 0),
        Err(Error::BadArgument(_))
    ));
    let mut g = Generator::new(model, 2).unwrap();
    assert!(matches!(
        g.teacher_force(&[0.0; 3]),
        Err(Error::BadArgument(_))
    ));
    // a huge context for many characters is an allocation error naming the context, not an abort
    let mut cfg = ModelConfig::cpu(ModelKind::Transformer);
    if let ModelConfig::Transformer(t) = &mut cfg {
        t.context = 1 << 20;
    }
    let huge = Arc::new(Model::random(cfg, 1).unwrap());
    let specs = (0..4096)
        .map(|s| CharacterSpec::new(pixel_face(0.0), s))
        .collect();
    assert!(matches!(
        Crowd::new(huge, specs),
        Err(Error::ContextTooLarge {
            context: 1048576,
            rows: 8192,
            ..
        })
    ));
}

#[test]
fn crowds_are_send_and_models_are_shareable() {
    fn is_send<T: Send>() {}
    fn is_send_sync<T: Send + Sync>() {}
    is_send::<Crowd>();
    is_send::<Animator>();
    is_send_sync::<Model>();
    let model = fixture("rnn-gan.safetensors");
    let handles: Vec<_> = (0..2)
        .map(|i| {
            let m = model.clone();
            std::thread::spawn(move || {
                let mut c = Crowd::new(m, vec![CharacterSpec::new(pixel_face(0.0), i)]).unwrap();
                c.step();
                *c.frame(0)
            })
        })
        .collect();
    let frames: Vec<_> = handles.into_iter().map(|h| h.join().unwrap()).collect();
    assert_ne!(frames[0], frames[1]);
}

/// Semantic models (SPEC 9.5): frame 0 is the reference, the partner shares the reference pose, the
/// identity is fixed, engagement is counted and reset, the noise still changes the motion, and the
/// glam view equals the arrays.
#[test]
fn semantic_streams_keep_the_reference_and_count_the_bound() {
    for name in [
        "rnn-semantic.safetensors",
        "transformer-semantic-delta.safetensors",
    ] {
        let model = fixture(name);
        let k = model.state().modes();
        assert!(model.state().is_semantic() && k > 0, "{name}");
        assert_eq!(model.config().width(), 4 + k);
        let face = pixel_face(0.0);
        let mut a = Animator::new(model.clone(), &face, 3, NoiseSettings::default()).unwrap();
        for (p, q) in a.frame().iter().zip(face.points()) {
            assert!(
                (p[0] - q[0]).abs() < 1e-3 && (p[1] - q[1]).abs() < 1e-3,
                "{name}: frame 0 is the reference ({p:?} vs {q:?})"
            );
        }
        assert_eq!(a.state().len(), 4 + k);
        assert!(
            a.state()[..4].iter().all(|v| v.abs() < 1e-5),
            "{name}: the reference row starts at the reference pose: {:?}",
            &a.state()[..4]
        );
        let mut engaged_steps = 0;
        for _ in 0..200 {
            a.step();
            let v = a.frame_vec2();
            for (p, q) in v.iter().zip(a.frame()) {
                assert_eq!([p.x, p.y], *q);
            }
            engaged_steps = a.bound_engaged();
        }
        assert!(engaged_steps <= 200);
        eprintln!("{name}: bound engaged on {engaged_steps} of 200 steps (random-init fixture)");
        a.reset(3);
        assert_eq!(a.bound_engaged(), 0, "{name}: reset clears the count");

        // the generator: the partner row is encoded against the character's reference
        let mut g = Generator::new(model.clone(), 1).unwrap();
        let r = face.clone().with_face_size(0.45).model_frame();
        let d = headmotion::noise::Draws::new(&r, 5, NoiseSettings::default());
        let v0 = [0.0f32; FRAME];
        g.start_pair(0, [&r, &d.partner], [&v0, &v0], [&r, &r], None);
        assert_eq!(g.reference_pose(0), g.reference_pose(1));
        let id1 = g.identity(1).unwrap().to_vec();
        assert!(
            g.state(1)[..2].iter().any(|v| v.abs() > 1e-4) || d.shift == [0.0, 0.0],
            "{name}: the partner starts at its augmentation offset"
        );
        for _ in 0..20 {
            g.step();
        }
        assert_eq!(
            g.identity(1).unwrap(),
            id1.as_slice(),
            "no step changes who the face is"
        );

        // noise changes the motion; no noise is deterministic across seeds
        let run = |seed: u64, s: NoiseSettings| {
            let mut a = Animator::new(model.clone(), &face, seed, s).unwrap();
            (0..30).map(|_| *a.step()).collect::<Vec<_>>()
        };
        assert_ne!(
            run(1, NoiseSettings::default()),
            run(2, NoiseSettings::default()),
            "{name}: seeds differ"
        );
        assert_eq!(
            run(1, NoiseSettings::NONE),
            run(2, NoiseSettings::NONE),
            "{name}: without noise the seed has no effect"
        );
    }
    // landmark models never engage a bound
    let mut a = Animator::new(
        fixture("rnn-gan.safetensors"),
        &pixel_face(0.0),
        1,
        NoiseSettings::default(),
    )
    .unwrap();
    a.step();
    assert_eq!(a.bound_engaged(), 0);
    assert_eq!(a.model().state(), StateKind::Landmarks);
}

#[test]
fn latent_amplitude_changes_the_motion_and_seeds_replay() {
    // SPEC 9.7: a latent model's head-speed latent is keyed by the seed; its amplitude is a noise control
    let model = fixture("rnn-semantic-latent.safetensors");
    assert_eq!(model.config().latent().channels, 3);
    let run = |seed: u64, latent: f32| -> Vec<[[f32; 2]; 68]> {
        let settings = NoiseSettings {
            latent,
            ..NoiseSettings::default()
        };
        let mut a = Animator::new(model.clone(), &pixel_face(0.0), seed, settings).unwrap();
        (0..60).map(|_| *a.step()).collect()
    };
    let base = run(5, 1.0);
    assert_eq!(base, run(5, 1.0), "same seed and amplitude replay exactly");
    let quiet = run(5, 0.0);
    let loud = run(5, 4.0);
    let dist = |a: &[[[f32; 2]; 68]], b: &[[[f32; 2]; 68]]| -> f32 {
        a.iter()
            .zip(b)
            .flat_map(|(x, y)| x.iter().zip(y.iter()))
            .map(|(p, q)| (p[0] - q[0]).abs() + (p[1] - q[1]).abs())
            .sum()
    };
    assert!(
        dist(&base, &quiet) > 0.0,
        "the latent amplitude reaches the frames"
    );
    assert!(
        dist(&loud, &quiet) > dist(&base, &quiet),
        "a larger amplitude moves further from none"
    );
    assert!(loud
        .iter()
        .all(|f| f.iter().all(|p| p[0].is_finite() && p[1].is_finite())));
}

#[test]
fn frame_at_interpolates_between_the_last_two_frames() {
    let model = fixture("rnn-semantic.safetensors");
    let mut a = Animator::new(model, &pixel_face(0.0), 3, NoiseSettings::default()).unwrap();
    let f0 = *a.frame();
    assert_eq!(
        a.frame_at(0.3),
        f0,
        "after a start both ends are the reference"
    );
    a.step();
    a.step();
    let (prev, cur) = (a.frame_at(0.0), *a.frame());
    assert_eq!(a.frame_at(1.0), cur);
    assert_eq!(a.frame_at(f32::NAN), cur);
    assert_eq!(a.frame_at(-5.0), prev);
    assert_eq!(a.frame_at(7.0), cur);
    assert_ne!(prev, cur);
    let mid = a.frame_at(0.25);
    for k in 0..68 {
        for d in 0..2 {
            let want = prev[k][d] + 0.25 * (cur[k][d] - prev[k][d]);
            assert!((mid[k][d] - want).abs() <= 1e-4 * (1.0 + want.abs()));
        }
    }
    a.step();
    assert_eq!(
        a.frame_at(0.0),
        cur,
        "the previous frame is the one before the last step"
    );
}

#[test]
fn block_sizes_give_frames_bit_identical() {
    // a crowd step carries blocks of rows through the whole network; any block gives the same bits
    for name in [
        "rnn-semantic-latent.safetensors",
        "rnn-gan.safetensors",
        "transformer-semantic-latent.safetensors",
    ] {
        let model = fixture(name);
        assert_eq!(model.block_rows(), headmotion::rnn::BLOCK_ROWS);
        assert_eq!(model.with_block_rows(0).block_rows(), 2);
        assert_eq!(model.with_block_rows(5).block_rows(), 6);
        let specs: Vec<CharacterSpec> = (0..11)
            .map(|i| CharacterSpec::new(pixel_face(i as f32), 300 + i))
            .collect();
        let mut crowds: Vec<Crowd> = [1usize << 20, 2, 6, 8]
            .iter()
            .map(|&b| Crowd::new(model.with_block_rows(b), specs.clone()).unwrap())
            .collect();
        for t in 0..40 {
            if t == 17 {
                for c in crowds.iter_mut() {
                    c.reset(5, 77).unwrap(); // a restart inside a block
                }
            }
            for c in crowds.iter_mut() {
                c.step();
            }
            for i in 0..11 {
                for c in &crowds[1..] {
                    assert_eq!(
                        crowds[0].frame(i),
                        c.frame(i),
                        "{name} character {i} step {t}"
                    );
                    assert_eq!(crowds[0].state(i), c.state(i));
                }
            }
        }
    }
}

#[test]
fn reduced_kv_caches_stay_close_to_f32_and_only_round_the_cache() {
    // KvStorage::F16 rounds every cached key and value to half precision, KvStorage::I8
    // quantises them to bytes with a half scale per slot and head; frames move away from the f32
    // cache's only by that (an RNN has no cache: identical frames)
    let rnn = fixture("rnn-semantic-latent.safetensors");
    let tr = fixture("transformer-semantic-latent.safetensors");
    assert_eq!(tr.kv_storage(), KvStorage::F32);
    let f32_bytes = tr.stream_bytes_per_row_step();
    for (kv, bytes_at_most, px) in [(KvStorage::F16, 0.6, 0.5), (KvStorage::I8, 0.4, 1.0)] {
        assert_eq!(tr.with_kv_storage(kv).kv_storage(), kv);
        assert_eq!(KvStorage::parse(kv.as_str()), Some(kv));
        let b = tr.with_kv_storage(kv).stream_bytes_per_row_step();
        assert!(
            (b as f64) < f32_bytes as f64 * bytes_at_most,
            "{kv:?}: {b} of {f32_bytes} bytes"
        );
        let specs: Vec<CharacterSpec> = (0..4)
            .map(|i| CharacterSpec::new(pixel_face(i as f32), 40 + i))
            .collect();
        for (model, exact) in [(rnn.clone(), true), (tr.clone(), false)] {
            let mut a = Crowd::new(model.clone(), specs.clone()).unwrap();
            let mut b = Crowd::new(model.with_kv_storage(kv), specs.clone()).unwrap();
            let mut worst = 0.0f32;
            for _ in 0..60 {
                a.step();
                b.step();
                for i in 0..4 {
                    for (p, q) in a.frame(i).iter().zip(b.frame(i)) {
                        worst = worst.max((p[0] - q[0]).abs()).max((p[1] - q[1]).abs());
                    }
                }
            }
            eprintln!("{kv:?} exact {exact}: worst {worst} px");
            if exact {
                assert_eq!(worst, 0.0);
            } else {
                // pixel faces of about 700 px: the cache's rounding moves 60 frames by under `px`
                assert!(worst > 0.0 && worst < px, "{kv:?}: worst {worst} px");
            }
        }
    }
}

#[test]
fn threads_give_frames_bit_identical_to_one_thread() {
    let models = [
        "rnn-semantic-latent.safetensors",
        "transformer-semantic-latent.safetensors",
        "rnn-gan.safetensors",
    ];
    for name in models {
        let model = fixture(name);
        let specs: Vec<CharacterSpec> = (0..7)
            .map(|i| {
                let mut s = CharacterSpec::new(pixel_face(i as f32), 100 + i);
                s.settings.latent = 0.5 + 0.25 * i as f32;
                s
            })
            .collect();
        let mut one = Crowd::new(model.clone(), specs.clone()).unwrap();
        let mut three = Crowd::with_threads(model.clone(), specs.clone(), 3).unwrap();
        let mut many = Crowd::with_threads(model.clone(), specs.clone(), 64).unwrap();
        assert_eq!((one.threads(), three.threads(), many.threads()), (1, 3, 7));
        for t in 0..60 {
            if t == 25 {
                for c in [&mut one, &mut three, &mut many] {
                    c.reset(4, 999).unwrap(); // a restart inside a shard of several
                    c.reset(6, 5).unwrap(); // and in the last one
                }
            }
            one.step();
            three.step();
            many.step();
            for i in 0..7 {
                assert_eq!(
                    one.frame(i),
                    three.frame(i),
                    "{name} character {i} step {t}"
                );
                assert_eq!(one.frame(i), many.frame(i), "{name} character {i} step {t}");
                assert_eq!(one.partner(i), three.partner(i));
                assert_eq!(one.state(i), three.state(i));
                assert_eq!(one.frame_at(i, 0.5), three.frame_at(i, 0.5));
                assert_eq!(one.frame_index(i), many.frame_index(i));
                assert_eq!(one.bound_engaged(i), three.bound_engaged(i));
            }
        }
    }
    let model = fixture("rnn-gan.safetensors");
    let err =
        Crowd::with_threads(model, vec![CharacterSpec::new(pixel_face(0.0), 0)], 0).unwrap_err();
    assert!(err.to_string().contains("threads"), "{err}");
}

#[test]
fn a_face_from_glam_points_is_the_face_from_arrays() {
    let pts = headmotion::landmarks::template_face();
    let v = pts.map(headmotion::glam::Vec2::from_array);
    let (a, b) = (
        Face::from_points(&pts).unwrap(),
        Face::from_vec2(&v).unwrap(),
    );
    assert_eq!(a.points(), b.points());
    assert_eq!(a.mapping(), b.mapping());
    let bad = v.map(|_| headmotion::glam::Vec2::ZERO);
    assert!(
        Face::from_vec2(&bad).is_err(),
        "an all-zero face is refused"
    );
    let from_vec: Vec<_> = v.to_vec();
    assert_eq!(Face::from_vec2(&from_vec).unwrap().points(), a.points());
    for n in [0, 67, 69] {
        let pts = vec![headmotion::glam::Vec2::ONE; n];
        let e = Face::from_vec2(&pts).unwrap_err();
        assert!(matches!(e, Error::BadFace(_)), "{e:?}");
        let msg = e.to_string();
        assert!(
            msg.contains(&format!("{n} points")) && msg.contains("68"),
            "{msg}"
        );
    }
}

#[test]
fn models_from_load_and_the_builders_go_into_crowds_as_they_are() {
    // Model::load, Model::random and every with_* builder return a Model; Crowd, Animator and
    // Generator take it as it is or as an Arc<Model>, and both give the same frames
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/rnn-gan.safetensors");
    let model = Model::load(path).unwrap().with_block_rows(8);
    let face = Face::from_points(&headmotion::landmarks::template_face()).unwrap();
    let shared = Arc::new(model.clone());
    let mut a = Animator::new(model, &face, 4, NoiseSettings::default()).unwrap();
    let mut b = Animator::new(Arc::clone(&shared), &face, 4, NoiseSettings::default()).unwrap();
    for _ in 0..5 {
        assert_eq!(a.step(), b.step());
    }
    assert!(
        Arc::ptr_eq(b.model(), &shared),
        "an Arc is shared, not copied"
    );
}
