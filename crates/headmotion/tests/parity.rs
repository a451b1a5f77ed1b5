//! Parity with the PyTorch reference: every golden fixture in `tests/fixtures/` (written by
//! `python -m training.fixtures`, SPEC 8) is replayed through [`headmotion::Generator`] and every labelled
//! stage of steps 0 and 1, the one-step reconstructions and the 120 free-running frames are compared.
//! Semantic fixtures (SPEC 9.6) add the encoder of the reference (`encode.*`), the states after the
//! bound (`step{t}.state`, `output.states`), engagement (`step{t}.engaged`, `output.engaged`, exact) and
//! the bound on probe values (`bound.probe_in/out`). `noise-pair` and `face-norm` compare the partner
//! augmentation and the face normalisation with Python's for the same inputs.
//!
//! Tolerances (`|got - want| <= tol * (1 + |want|)`): 1e-5 per stage of the first steps, 1e-4 after 120
//! frames (f32 rounding differs from PyTorch's summation order and compounds through the autoregression).

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::Arc;

use headmotion::landmarks::FRAME;
use headmotion::{Generator, KernelPath, Model};

const STAGE_TOL: f32 = 1e-5;
const FRAMES_TOL: f32 = 1e-4;

fn fixtures_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures")
}

/// The one comparison helper: panics with the label, max abs diff, where, and the first values.
fn assert_close(label: &str, got: &[f32], want: &[f32], tol: f32) -> f32 {
    assert_eq!(
        got.len(),
        want.len(),
        "{label}: length {} vs {}",
        got.len(),
        want.len()
    );
    let (mut worst, mut at, mut max_abs) = (0.0f32, 0usize, 0.0f32);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let d = (g - w).abs();
        let rel = d / (1.0 + w.abs());
        if rel.is_nan() || worst.is_nan() || rel > worst || !g.is_finite() {
            worst = if g.is_finite() { rel } else { f32::INFINITY };
            at = i;
        }
        max_abs = max_abs.max(d);
    }
    let n = got.len().min(6);
    assert!(
        worst <= tol,
        "{label}: max abs diff {max_abs:.3e} (scaled {worst:.3e} > tol {tol:.0e}) at flat index {at} \
         (got {}, want {}); first values got {:?} want {:?}",
        got[at],
        want[at],
        &got[..n],
        &want[..n]
    );
    worst
}

struct Fixture {
    name: String,
    meta: HashMap<String, String>,
    tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

fn read_fixture(name: &str) -> Fixture {
    let path = fixtures_dir().join(format!("{name}.fixture.safetensors"));
    let bytes = std::fs::read(&path)
        .unwrap_or_else(|e| panic!("{}: {e}; run `python -m training.fixtures`", path.display()));
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).expect("fixture header");
    let meta = header.metadata().clone().unwrap_or_default();
    assert_eq!(
        meta.get("format").map(String::as_str),
        Some("headmotion-fixture"),
        "{name}: not a fixture"
    );
    assert_eq!(
        meta.get("version").map(String::as_str),
        Some("1"),
        "{name}: fixture version changed; regenerate with `python -m training.fixtures` and update this test"
    );
    // the weights version is checked by the loader (1 or 2)
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("fixture tensors");
    let mut tensors = BTreeMap::new();
    for (n, t) in st.tensors() {
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}: {n} is not F32");
        let v = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        tensors.insert(n, (t.shape().to_vec(), v));
    }
    Fixture {
        name: name.to_string(),
        meta,
        tensors,
    }
}

/// What a replay produced.
struct Replay {
    /// Taps by `step{t}.{stage}` (and `encode.*` unprefixed).
    taps: HashMap<String, Vec<f32>>,
    /// `(2, K-1, 136)` one-step predictions of the observed frames.
    recon: Vec<Vec<f32>>,
    /// `(2, 120, 136)` free-running landmark frames.
    frames: Vec<Vec<f32>>,
    /// `(2, 120, D)` free-running states.
    states: Vec<Vec<f32>>,
    /// Steps with the bound engaged, per row, over the whole run.
    engaged: [u64; 2],
}

/// Replays a fixture through the generator: the pair starts at `input.frames[:, 0]` with `input.vel0`
/// and (semantic) the reference faces `input.ref`; observed frames 1..K-1 are teacher-forced.
fn replay(model: Arc<Model>, fx: &Fixture) -> Replay {
    let k: usize = fx.meta["observed"].parse().expect("observed");
    let (fshape, frames) = &fx.tensors["input.frames"];
    assert_eq!(fshape, &vec![2, k, FRAME]);
    let vel0 = &fx.tensors["input.vel0"].1;
    let frame = |row: usize, t: usize| -> [f32; FRAME] {
        frames[(row * k + t) * FRAME..(row * k + t + 1) * FRAME]
            .try_into()
            .unwrap()
    };
    let vel =
        |row: usize| -> [f32; FRAME] { vel0[row * FRAME..(row + 1) * FRAME].try_into().unwrap() };
    let refs: [[f32; FRAME]; 2] = match fx.tensors.get("input.ref") {
        Some((shape, r)) => {
            assert_eq!(shape, &vec![2, FRAME], "{}: input.ref", fx.name);
            [
                r[..FRAME].try_into().unwrap(),
                r[FRAME..].try_into().unwrap(),
            ]
        }
        None => [frame(0, 0), frame(0, 0)],
    };
    let mut taps: HashMap<String, Vec<f32>> = HashMap::new();
    let mut gen = Generator::new(model, 1).unwrap();
    // latent fixtures (SPEC 9.7): the rows' keys and amplitude come with the fixture
    let latent = fx.meta.get("latent_keys").map(|k| {
        let keys: Vec<String> = serde_json::from_str(k).expect("latent_keys: a JSON list");
        let keys: [u64; 2] = [keys[0].parse().unwrap(), keys[1].parse().unwrap()];
        // a slow fixture without a latent has keys (they key the slow layer, SPEC 9.8) but no amplitude
        let scale: f32 = fx
            .meta
            .get("latent_scale")
            .map_or(1.0, |s| s.parse().expect("latent_scale"));
        (keys, scale)
    });
    let slow_scale: Option<f32> = fx
        .meta
        .get("slow_scale")
        .map(|s| s.parse().expect("slow_scale"));
    let activity_scale: Option<f32> = fx
        .meta
        .get("activity_scale")
        .map(|s| s.parse().expect("activity_scale"));
    // mode-origin fixtures (SPEC 9.5): `mode_origin` is the m the run used. The generator starts with
    // the model's own (its config key), so a keyed model replays with no setting at all; only another
    // m (an override) is set, before the start it applies at
    if let Some(m) = fx.meta.get("mode_origin") {
        let m: f32 = m.parse().expect("mode_origin");
        if m != gen.mode_origin(0) {
            gen.set_mode_origin(0, m);
        }
    }
    {
        let mut tap = |stage: &str, v: &[f32]| {
            let key = if stage.starts_with("encode.") {
                stage.to_string()
            } else {
                format!("step0.{stage}")
            };
            taps.insert(key, v.to_vec());
        };
        gen.start_pair(
            0,
            [&frame(0, 0), &frame(1, 0)],
            [&vel(0), &vel(1)],
            [&refs[0], &refs[1]],
            Some(&mut tap),
        );
    }
    if let Some((keys, scale)) = latent {
        gen.set_latent(0, keys, scale);
    }
    if let Some(a) = slow_scale {
        gen.set_slow(0, a);
    }
    if let Some(a) = activity_scale {
        gen.set_activity(0, a);
    }
    let step = |gen: &mut Generator, t: usize, taps: &mut HashMap<String, Vec<f32>>| {
        if t < 2 {
            let mut tap = |stage: &str, v: &[f32]| {
                taps.insert(format!("step{t}.{stage}"), v.to_vec());
            };
            gen.step_tapped(Some(&mut tap));
        } else {
            gen.step();
        }
    };
    let mut recon = vec![Vec::new(), Vec::new()];
    for t in 0..k - 1 {
        step(&mut gen, t, &mut taps);
        for (r, rec) in recon.iter_mut().enumerate() {
            rec.extend_from_slice(gen.position(r));
        }
        let mut real = Vec::with_capacity(2 * FRAME);
        real.extend_from_slice(&frame(0, t + 1));
        real.extend_from_slice(&frame(1, t + 1));
        gen.teacher_force(&real).unwrap();
    }
    let mut out = vec![Vec::new(), Vec::new()];
    let mut states = vec![Vec::new(), Vec::new()];
    for i in 0..120 {
        step(&mut gen, k - 1 + i, &mut taps);
        for r in 0..2 {
            out[r].extend_from_slice(gen.position(r));
            states[r].extend_from_slice(gen.state(r));
        }
    }
    Replay {
        taps,
        recon,
        frames: out,
        states,
        engaged: [gen.bound_engaged(0), gen.bound_engaged(1)],
    }
}

/// Every fixture runs through every kernel path this CPU has ([`KernelPath::supported`]: AVX-512,
/// AVX2 + FMA, portable), each forced for the whole model; the worst error per path is printed
/// (`cargo test --test parity -- --nocapture`).
fn check_fixture(name: &str) {
    let fx = read_fixture(name);
    let model = Model::load(fixtures_dir().join(&fx.meta["weights"]))
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    for path in KernelPath::supported() {
        let m = model.with_kernel_path(path);
        assert_eq!(m.kernel_path(), path);
        check_fixture_with(&format!("{name} ({path} kernels)"), &fx, Arc::new(m));
    }
}

fn check_fixture_with(name: &str, fx: &Fixture, model: Arc<Model>) {
    let semantic = model.face_model().is_some();
    let probe = model.face_model().cloned();
    let Replay {
        taps,
        recon,
        frames,
        states,
        engaged,
    } = replay(model, fx);
    let stages: Vec<String> = serde_json::from_str(&fx.meta["stages"]).expect("stages JSON");
    assert!(stages.len() >= 10, "{name}: only {} stages", stages.len());
    let mut worst = 0.0f32;
    for s in &stages {
        let want = &fx
            .tensors
            .get(s)
            .unwrap_or_else(|| panic!("{name}: stage {s} listed but absent"))
            .1;
        let got = taps
            .get(s)
            .unwrap_or_else(|| panic!("{name}: the Rust generator has no stage `{s}`"));
        worst = worst.max(assert_close(&format!("{name} {s}"), got, want, STAGE_TOL));
    }
    let k: usize = fx.meta["observed"].parse().unwrap();
    if k > 1 {
        let want = &fx.tensors["output.recon"].1;
        let got: Vec<f32> = recon.concat();
        worst = worst.max(assert_close(
            &format!("{name} output.recon"),
            &got,
            want,
            STAGE_TOL,
        ));
    }
    let want = &fx.tensors["output.frames"].1;
    let got: Vec<f32> = frames.concat();
    // per-frame check so a failure names the first frame that drifts
    for t in [0usize, 1, 9, 39, 119] {
        for r in 0..2 {
            let o = (r * 120 + t) * FRAME;
            assert_close(
                &format!("{name} output.frames row {r} frame {t}"),
                &got[o..o + FRAME],
                &want[o..o + FRAME],
                FRAMES_TOL,
            );
        }
    }
    let w = assert_close(&format!("{name} output.frames"), &got, want, FRAMES_TOL);
    let mut extra = String::new();
    if semantic {
        for s in [
            "encode.ref_pose",
            "encode.state0",
            "encode.vel0",
            "encode.identity",
        ] {
            assert!(
                stages.iter().any(|x| x == s),
                "{name}: a semantic fixture must list stage {s}"
            );
        }
        let (shape, want) = &fx.tensors["output.states"];
        let d = shape[2];
        assert_eq!(shape, &vec![2, 120, d], "{name}: output.states");
        let ws = assert_close(
            &format!("{name} output.states"),
            &states.concat(),
            want,
            FRAMES_TOL,
        );
        let want_engaged = &fx.tensors["output.engaged"].1;
        assert_eq!(
            engaged.map(|e| e as f32).to_vec(),
            *want_engaged,
            "{name}: steps with the bound engaged per row"
        );
        let fm = probe.expect("semantic model");
        let (pshape, pin) = &fx.tensors["bound.probe_in"];
        let pout = &fx.tensors["bound.probe_out"].1;
        assert_eq!(pshape[1], fm.width(), "{name}: bound probes are D wide");
        let mut got = pin.clone();
        let mut n_engaged = 0;
        for row in got.chunks_exact_mut(fm.width()) {
            n_engaged += fm.bound(row) as usize;
        }
        let wb = assert_close(&format!("{name} bound.probe_out"), &got, pout, STAGE_TOL);
        assert!(
            n_engaged > 0 && n_engaged < pshape[0],
            "{name}: the probes should be partly inside ({n_engaged} of {} engaged)",
            pshape[0]
        );
        extra =
            format!(", 120-state error {ws:.2e}, bound probe error {wb:.2e}, engaged {engaged:?}");
    }
    eprintln!(
        "{name}: {} stages, worst stage error {worst:.2e}, 120-frame error {w:.2e}{extra}",
        stages.len()
    );
}

#[test]
fn rnn_gan() {
    check_fixture("rnn-gan");
}

#[test]
fn rnn_gan_teacher_forced_k3() {
    check_fixture("rnn-gan-k3");
}

#[test]
fn rnn_delta() {
    check_fixture("rnn-delta");
}

#[test]
fn rnn_without_pair_mixing() {
    check_fixture("rnn-nomix");
}

#[test]
fn rnn_f16_weights() {
    check_fixture("rnn-f16");
}

#[test]
fn transformer_gan() {
    check_fixture("transformer-gan");
}

#[test]
fn transformer_bounded_window() {
    check_fixture("transformer-window");
}

#[test]
fn transformer_window_teacher_forced_k3() {
    check_fixture("transformer-window-k3");
}

#[test]
fn transformer_delta() {
    check_fixture("transformer-delta");
}

#[test]
fn rnn_semantic() {
    check_fixture("rnn-semantic");
}

#[test]
fn rnn_semantic_teacher_forced_k3() {
    check_fixture("rnn-semantic-k3");
}

#[test]
fn rnn_semantic_delta() {
    check_fixture("rnn-semantic-delta");
}

#[test]
fn rnn_semantic_f16_weights() {
    check_fixture("rnn-semantic-f16");
}

#[test]
fn rnn_semantic_mean_reversion() {
    // config `leak` 0.9 (SPEC 9.5): S' = S_ref + 0.9 (S - S_ref) + g
    check_fixture("rnn-semantic-leak");
}

#[test]
fn rnn_semantic_latent() {
    // config `latent` 3, `latent_hold` 7 (SPEC 9.7): [S, V, z] step tokens, knots every 7 frames
    check_fixture("rnn-semantic-latent");
}

#[test]
fn rnn_semantic_latent_teacher_forced_k3() {
    check_fixture("rnn-semantic-latent-k3");
}

#[test]
fn transformer_semantic_latent() {
    check_fixture("transformer-semantic-latent");
}

#[test]
fn latent_keys_match_python() {
    // the fixture's keys are training.models.latent_key(seed, row): the crate derives the same
    for name in ["rnn-semantic-latent", "transformer-semantic-latent"] {
        let fx = read_fixture(name);
        let seed: u64 = fx.meta["seed"].parse().unwrap();
        let keys: Vec<String> = serde_json::from_str(&fx.meta["latent_keys"]).unwrap();
        for (r, k) in keys.iter().enumerate() {
            assert_eq!(
                headmotion::latent::latent_key(seed, r as u64).to_string(),
                *k,
                "{name} row {r}"
            );
        }
    }
}

#[test]
fn transformer_semantic() {
    check_fixture("transformer-semantic");
}

#[test]
fn transformer_semantic_teacher_forced_k3() {
    check_fixture("transformer-semantic-k3");
}

#[test]
fn transformer_semantic_delta() {
    check_fixture("transformer-semantic-delta");
}

/// The shipped head sizes (E 64 in 4 heads of 16): the blocked AVX-512 / AVX2 attention kernels against
/// PyTorch, a context of 20 (two key blocks, the second partly used) that wraps within the 120 frames.
#[test]
fn transformer_e64() {
    check_fixture("transformer-e64");
}

#[test]
fn transformer_semantic_e64_latent() {
    check_fixture("transformer-semantic-e64");
}

#[test]
fn transformer_semantic_e64_latent_teacher_forced_k3() {
    check_fixture("transformer-semantic-e64-k3");
}

/// A slow-layer fixture (SPEC 9.8): its weights hold the layer, it traces `slow` and `shown` for
/// both steps, and then it replays like every semantic fixture (every kernel path).
fn check_slow_fixture(name: &str) {
    let fx = read_fixture(name);
    let model = Model::load(fixtures_dir().join(&fx.meta["weights"])).unwrap();
    let w = model
        .slow_layer()
        .expect("a slow fixture's weights hold the slow layer");
    assert!(w.width() <= model.config().width() && (1..=4).contains(&w.order()));
    let stages: Vec<String> = serde_json::from_str(&fx.meta["stages"]).unwrap();
    for t in 0..2 {
        for s in ["slow", "shown", "state"] {
            assert!(
                stages.contains(&format!("step{t}.{s}")),
                "{name}: stage step{t}.{s} missing"
            );
        }
    }
    assert!(fx.meta.contains_key("slow_scale"), "{name}: slow_scale");
    // the layer moves the face: the first traced offsets are not all zero
    let o = &fx.tensors["step1.slow"].1;
    assert!(o.iter().any(|v| *v != 0.0), "{name}: o_2 is zero");
    check_fixture(name);
}

#[test]
fn rnn_semantic_slow() {
    // a VAR(2) on 12 coordinates, a knot every 3 frames, gain 1.5, and a latent (keys shared)
    check_slow_fixture("rnn-semantic-slow");
}

#[test]
fn rnn_semantic_slow_teacher_forced_k3() {
    check_slow_fixture("rnn-semantic-slow-k3");
}

#[test]
fn transformer_semantic_slow() {
    // no latent: the slow layer is keyed by the rows' latent keys all the same
    check_slow_fixture("transformer-semantic-slow");
}

#[test]
fn rnn_semantic_mode_origin() {
    // m = 0.5 on a leaky RNN: the tokens are measured from half the start's coefficients. The weights
    // carry m as their config key `mode_origin`, so the replay runs with the default (no setting). The
    // log-scale coordinate has its own leak (config key `leak_scale` 0.8 beside `leak` 0.9, SPEC 9.5)
    let fx = read_fixture("rnn-semantic-origin");
    let m: f32 = fx.meta["mode_origin"].parse().unwrap();
    assert!(m > 0.0 && m <= 1.0, "mode_origin {m}");
    let model = Arc::new(Model::load(fixtures_dir().join(&fx.meta["weights"])).unwrap());
    assert_eq!(model.info().mode_origin, m, "the weights' own mode origin");
    assert_eq!(
        (model.info().leak, model.info().leak_scale),
        (0.9, Some(0.8)),
        "the log-scale's own leak"
    );
    let gen = Generator::new(model, 1).unwrap();
    assert_eq!(
        [gen.mode_origin(0), gen.mode_origin(1)],
        [m, m],
        "the default is the model's"
    );
    let stages: Vec<String> = serde_json::from_str(&fx.meta["stages"]).unwrap();
    for t in 0..2 {
        for s in ["shown", "state"] {
            assert!(stages.contains(&format!("step{t}.{s}")), "step{t}.{s}");
        }
    }
    // the first token's modes are (1 - m) a_0, the traced start state a_0 itself
    let s0 = &fx.tensors["encode.state0"].1;
    let x = &fx.tensors["step0.x"].1;
    let d = s0.len() / 2;
    for i in 4..d {
        assert!((x[i] - (s0[i] - m * s0[i])).abs() < 1e-6, "mode {i}");
    }
    check_fixture("rnn-semantic-origin");
}

/// The activity-envelope fixture (SPEC 9.9): its weights carry the three config keys, it traces
/// `activity` for both steps, and Python's gains are what [`headmotion::activity::ActivityState`]
/// computes from the fixture's keys (bit for bit); then it replays like every semantic fixture.
#[test]
fn rnn_semantic_activity() {
    use headmotion::activity::ActivityState;
    let name = "rnn-semantic-activity";
    let fx = read_fixture(name);
    let model = Model::load(fixtures_dir().join(&fx.meta["weights"])).unwrap();
    let cfg = model.info().activity;
    assert!(cfg.is_on(), "{name}: the weights carry the envelope");
    assert_eq!(
        (cfg.between, cfg.within, cfg.tau),
        (0.5, 0.7, 0.3),
        "the config keys as Python wrote them"
    );
    let a: f32 = fx.meta["activity_scale"].parse().unwrap();
    let keys: Vec<String> = serde_json::from_str(&fx.meta["latent_keys"]).unwrap();
    let mut st = ActivityState::new(cfg, 2);
    for (r, k) in keys.iter().enumerate() {
        st.start(r, k.parse().unwrap());
    }
    let stages: Vec<String> = serde_json::from_str(&fx.meta["stages"]).unwrap();
    for t in 0..2u64 {
        let stage = format!("step{t}.activity");
        assert!(stages.contains(&stage), "{name}: stage {stage} missing");
        let (shape, want) = &fx.tensors[&stage];
        assert_eq!(shape, &vec![2, 1], "{stage}");
        let got: Vec<f32> = (0..2).map(|r| st.gain(r, t + 1, a)).collect();
        assert_eq!(
            got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "{stage}: got {got:?}, Python {want:?}"
        );
        assert!(want.iter().all(|e| *e != 1.0), "{stage}: the gain is on");
    }
    check_fixture(name);
}

/// Every fixture whose weights are semantic is replayed, including ones added after this list was
/// written (so a new semantic fixture is compared stage by stage without editing this file).
#[test]
fn every_semantic_fixture_in_the_folder_matches() {
    let mut n = 0;
    for e in std::fs::read_dir(fixtures_dir()).unwrap() {
        let f = e.unwrap().file_name().to_string_lossy().to_string();
        let Some(stem) = f.strip_suffix(".fixture.safetensors") else {
            continue;
        };
        let fx = read_fixture(stem);
        let Some(w) = fx.meta.get("weights") else {
            continue;
        };
        let m = Model::load(fixtures_dir().join(w)).unwrap_or_else(|e| panic!("{stem}: {e}"));
        if m.state().is_semantic() {
            check_fixture(stem);
            n += 1;
        }
    }
    assert!(n >= 7, "only {n} semantic fixtures found");
}

/// `training.models.make_pair` for given draws vs [`headmotion::noise::Draws::from_draws`]: the partner
/// (mirror, rescale, translation with the room computed by each side) and the initial velocities.
#[test]
fn noise_pair_matches_python_make_pair() {
    use headmotion::noise::Draws;
    use headmotion::NoiseSettings;
    let fx = read_fixture("noise-pair");
    let t = |n: &str| &fx.tensors[n].1;
    let reference: [f32; FRAME] = t("ref").as_slice().try_into().expect("ref (136)");
    let cases = fx.tensors["draws.flip"].0[0];
    assert!(cases >= 4, "only {cases} cases");
    let mut flips = 0;
    for i in 0..cases {
        let st = &t("settings")[4 * i..4 * i + 4];
        let settings = NoiseSettings {
            flip_prob: st[0],
            rescale_min: st[1],
            translate: st[2],
            init_vel: st[3],
            latent: 1.0,
            slow: 1.0,
            activity: 1.0,
            mode_origin: None,
        };
        let flipped = t("draws.flip")[i] > 0.5;
        flips += flipped as usize;
        let vel = &t("draws.vel")[4 * i..4 * i + 4];
        let d = Draws::from_draws(
            &reference,
            settings,
            flipped,
            t("draws.rescale")[i],
            [t("draws.u")[2 * i], t("draws.u")[2 * i + 1]],
            [[vel[0], vel[1]], [vel[2], vel[3]]],
        );
        assert_close(
            &format!("noise-pair case {i} offset"),
            &d.shift,
            &t("draws.offset")[2 * i..2 * i + 2],
            1e-6,
        );
        assert_close(
            &format!("noise-pair case {i} partner"),
            &d.partner,
            &t("partner")[i * FRAME..(i + 1) * FRAME],
            1e-6,
        );
        let vel0: Vec<f32> = [d.vel_ref, d.vel_partner]
            .iter()
            .flat_map(|v| (0..FRAME).map(move |k| v[k % 2]))
            .collect();
        assert_close(
            &format!("noise-pair case {i} vel0"),
            &vel0,
            &t("vel0")[2 * i * FRAME..2 * (i + 1) * FRAME],
            0.0,
        );
    }
    assert!(
        flips > 0 && flips < cases,
        "the cases should cover flipped and unflipped partners"
    );
}

/// SPEC 2 normalisation: `training.data.fit_norm` / `normalise` vs [`headmotion::Face`].
#[test]
fn face_normalisation_matches_python() {
    use headmotion::Face;
    let fx = read_fixture("face-norm");
    let (shape, pixels) = &fx.tensors["pixels"];
    assert_eq!(&shape[1..], &[68, 2], "face-norm: pixels (N, 68, 2)");
    let normalised = &fx.tensors["normalised"].1;
    let mapping = &fx.tensors["mapping"].1;
    for i in 0..shape[0] {
        let pts: [[f32; 2]; 68] =
            std::array::from_fn(|k| [pixels[(i * 68 + k) * 2], pixels[(i * 68 + k) * 2 + 1]]);
        let face = Face::from_points(&pts).unwrap_or_else(|e| panic!("face-norm face {i}: {e}"));
        let (cx, cy, scale) = face.mapping();
        assert_close(
            &format!("face-norm face {i} mapping (cx, cy)"),
            &[cx, cy],
            &mapping[3 * i..3 * i + 2],
            1e-6,
        );
        // the scale is ~1e-3 per pixel: compare it relative to itself
        let want = mapping[3 * i + 2];
        assert!(
            ((scale - want) / want).abs() < 1e-6,
            "face-norm face {i} scale: {scale} vs {want}"
        );
        assert_close(
            &format!("face-norm face {i} normalised"),
            &face.model_frame(),
            &normalised[i * FRAME..(i + 1) * FRAME],
            1e-6,
        );
    }
}

#[test]
fn every_fixture_in_the_folder_is_tested() {
    let tested = [
        "rnn-gan",
        "rnn-gan-k3",
        "rnn-delta",
        "rnn-nomix",
        "rnn-f16",
        "transformer-gan",
        "transformer-window",
        "transformer-window-k3",
        "transformer-delta",
        "rnn-semantic",
        "rnn-semantic-k3",
        "rnn-semantic-delta",
        "rnn-semantic-f16",
        "rnn-semantic-leak",
        "rnn-semantic-latent",
        "rnn-semantic-latent-k3",
        "transformer-semantic-latent",
        "transformer-semantic",
        "transformer-semantic-k3",
        "transformer-semantic-delta",
        "transformer-e64",
        "transformer-semantic-e64",
        "transformer-semantic-e64-k3",
        "rnn-semantic-slow",
        "rnn-semantic-slow-k3",
        "transformer-semantic-slow",
        "rnn-semantic-origin",
        "rnn-semantic-activity",
        "noise-pair",
        "face-norm",
    ];
    for e in std::fs::read_dir(fixtures_dir()).unwrap() {
        let n = e.unwrap().file_name().to_string_lossy().to_string();
        if let Some(stem) = n.strip_suffix(".fixture.safetensors") {
            assert!(
                tested.contains(&stem),
                "fixture {stem} has no parity test: add it to tests/parity.rs"
            );
        }
    }
}

#[test]
fn model_info_matches_the_fixture_metadata() {
    let m = Model::load(fixtures_dir().join("rnn-f16.safetensors")).unwrap();
    assert_eq!(m.info().dtype, headmotion::Dtype::F16);
    assert_eq!(m.info().kind, headmotion::ModelKind::Rnn);
    let t = Model::load(fixtures_dir().join("transformer-window.safetensors")).unwrap();
    match t.config() {
        headmotion::ModelConfig::Transformer(c) => {
            assert_eq!((c.embed, c.layers, c.heads, c.context), (16, 2, 2, 8))
        }
        other => panic!("{other:?}"),
    }
    let nomix = Model::load(fixtures_dir().join("rnn-nomix.safetensors")).unwrap();
    assert!(!nomix.config().pair_mixing());
    let delta = Model::load(fixtures_dir().join("rnn-delta.safetensors")).unwrap();
    assert_eq!(delta.config().output(), headmotion::OutputHead::Delta);
    assert_eq!(delta.info().variant, headmotion::Variant::Delta);
}

#[test]
fn half_weight_storage_is_exact_for_f16_files_and_close_for_f32_files() {
    use headmotion::WeightStorage;
    let f16 = Model::load(fixtures_dir().join("rnn-f16.safetensors")).unwrap();
    if matches!(
        KernelPath::Auto.resolve(),
        KernelPath::Avx512 | KernelPath::Avx2
    ) {
        assert_eq!(
            f16.storage(),
            WeightStorage::F16,
            "f16 files stay half in memory"
        );
    }
    let as_f32 = f16.with_storage(WeightStorage::F32);
    let as_f16 = f16.with_storage(WeightStorage::F16);
    assert!(as_f16.weight_bytes() < as_f32.weight_bytes());
    let fx = read_fixture("rnn-f16");
    let a = replay(Arc::new(as_f32), &fx).frames;
    let b = replay(Arc::new(as_f16), &fx).frames;
    assert_eq!(a, b, "half storage of f16 weights must give the same bits");
    for name in ["rnn-gan", "transformer-gan"] {
        let m = Model::load(fixtures_dir().join(format!("{name}.safetensors"))).unwrap();
        assert_eq!(
            m.storage(),
            WeightStorage::F32,
            "f32 files stay f32 unless asked"
        );
        let fx = read_fixture(name);
        let want = replay(Arc::new(m.clone()), &fx).frames;
        let got = replay(Arc::new(m.with_storage(WeightStorage::F16)), &fx).frames;
        let worst = assert_close(&format!("{name} half storage"), &got[0], &want[0], 5e-3);
        assert!(
            worst > 0.0,
            "{name}: rounding f32 weights to half should change something"
        );
    }
}
