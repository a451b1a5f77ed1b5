"""Issue 27 item 5 (faces unlike the mean face): the stream options ``mode_origin`` / ``bound_origin`` of
``training.models`` (default 0 = SPEC 9.5) and the reference-set helpers of scripts/issue27_unusual_refs.py,
with known answers on tiny generators."""
import dataclasses
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from training import export, fixtures, models, state
from tiny_models import tiny_semantic

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def refs_script():
    spec = importlib.util.spec_from_file_location("issue27_unusual_refs", ROOT / "scripts" / "issue27_unusual_refs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod




def _shifted(fm, ref, mode, sigmas, refs_script):
    return refs_script.shift_mode(fm, ref.astype(np.float64), mode, sigmas).astype(np.float32)


def test_defaults_are_spec_9_5(fm, ref):
    g = tiny_semantic(fm)
    r = ref[None]
    a = models.generate(g, r, 30, seed=4)
    assert np.array_equal(a, models.generate(g, r, 30, seed=4, mode_origin=0.0, bound_origin=0.0))
    s, _ = g.begin(torch.from_numpy(np.stack([ref, ref]))[:, None], torch.zeros(2, 136))
    assert s.origin is None and not s.centre[:, state.POSE:].any()


def test_options_are_validated(fm, ref):
    g = tiny_semantic(fm)
    for bad in (-0.1, 1.5, True, "1"):
        with pytest.raises(models.ModelConfigError, match="mode_origin"):
            models.generate(g, ref[None], 2, mode_origin=bad)
        with pytest.raises(models.ModelConfigError, match="bound_origin"):
            models.generate(g, ref[None], 2, bound_origin=bad)
    lm = models.build_generator(models.GenConfig.preset("suhmo-rnn", "tiny")).eval()
    with pytest.raises(models.ModelConfigError, match="semantic"):
        models.generate(lm, ref[None], 2, mode_origin=1.0)
    assert models.generate(lm, ref[None], 2).shape == (1, 2, 136)


def test_mode_origin_feeds_the_generator_relative_modes(fm, ref, refs_script):
    """With mode_origin = 1 the generator's first token holds modes a_0 - a_0 = 0 whatever the face; with
    m = 0.5 half of a_0; the pose part and the shown state are unchanged."""
    turned = _shifted(fm, ref, 0, 2.0, refs_script)
    g = tiny_semantic(fm)
    fr = torch.from_numpy(np.stack([turned, turned]))[:, None]
    out = {}
    for m in (0.0, 0.5, 1.0):
        tr = {}
        s, _ = g.begin(fr, torch.zeros(2, 136), trace=tr, trace_steps=1, mode_origin=m)
        a0 = tr["encode.state0"][:, state.POSE:]
        with torch.no_grad():
            s.advance()
        x = tr["step0.x"]                                           # [S, V] the generator read
        torch.testing.assert_close(x[:, state.POSE:g.cfg.width], (1 - m) * a0, atol=1e-6, rtol=0)
        torch.testing.assert_close(x[:, :state.POSE], tr["encode.state0"][:, :state.POSE])
        out[m] = x
    assert float(out[0.0][0, state.POSE] / float(np.sqrt(fm.lam[0]))) == pytest.approx(2.0 + float(
        fm.encode_seq(ref[None, None].astype(np.float64))[0, 0, state.POSE] / np.sqrt(fm.lam[0])), abs=1e-3)


@pytest.mark.parametrize("leak", [1.0, 0.9])
def test_mode_origin_is_a_change_of_coordinates_for_a_constant_head(fm, ref, refs_script, leak):
    """A head that ignores its input (constant velocity c): the stream is the same in either coordinate
    system (the leak reverts to the start in both), so the frames agree; only what G reads differs."""
    c = np.zeros(fm.modes + state.POSE, np.float32)
    c[state.POSE + 1] = 0.0005                                      # pitch
    c[0] = 0.0002
    g = tiny_semantic(fm, leak=leak, head=c)
    turned = _shifted(fm, ref, 0, 2.0, refs_script)
    none = models.NoiseSettings(flip_prob=0, rescale_min=1, translate=0, init_vel=0)
    a = models.generate(g, turned[None], 200, none, seed=1)
    b = models.generate(g, turned[None], 200, none, seed=1, mode_origin=1.0)
    assert np.abs(a - b).max() < 1e-5
    # and the known answer: mode 2 moved by c (1 - leak^t) / (1 - leak) (t steps, no leak: t c)
    t = 200
    want = c[state.POSE + 1] * (t if leak == 1.0 else (1 - leak ** t) / (1 - leak))
    got = fm.encode_seq(b[0][None].astype(np.float64), ref=turned[None].astype(np.float64))[0, -1, state.POSE + 1] \
        - fm.encode_seq(turned[None, None].astype(np.float64))[0, 0, state.POSE + 1]
    assert got == pytest.approx(want, rel=1e-3)


def test_bound_origin_centres_the_mode_knees_on_the_start(fm, ref, refs_script):
    """A face beyond a mode knee and a still head (zero velocity): today's bound (centre 0 on the modes)
    pulls it back and engages on every step; centred on a_0 it stays the reference, never engaged."""
    beyond = (fm.hi[state.POSE] + 0.5 * fm.margin[state.POSE]) / np.sqrt(fm.lam[0])     # sigmas past the knee
    a_ref = fm.encode_seq(ref[None, None].astype(np.float64))[0, 0, state.POSE] / np.sqrt(fm.lam[0])
    face = _shifted(fm, ref, 0, float(beyond - a_ref), refs_script)
    assert fm.encode_seq(face[None, None].astype(np.float64))[0, 0, state.POSE] > fm.hi[state.POSE]
    g = tiny_semantic(fm, head=np.zeros(fm.modes + state.POSE, np.float32))
    fr = torch.from_numpy(np.stack([face, face]))[:, None]
    for b, engaged, moved in ((0.0, 20, True), (1.0, 0, False)):
        with torch.no_grad():
            s, _ = g.begin(fr, torch.zeros(2, 136), bound_origin=b)
            for _ in range(20):
                p = s.advance()
        assert int(s.engaged[0]) == engaged
        d = float((p[0] - fr[0, 0]).abs().max())
        assert (d > 1e-3) if moved else (d < 1e-5)
    # the bound itself: u = v - C, with C's modes = a_0
    with torch.no_grad():
        s, _ = g.begin(fr, torch.zeros(2, 136), bound_origin=1.0)
    torch.testing.assert_close(s.centre[0, state.POSE:], s.s_ref[0, state.POSE:])


def test_mode_origin_with_a_slow_layer_keeps_the_shown_state(fm, ref, refs_script):
    """Slow layer (SPEC 9.8) and mode origin together: the token is shown - o - origin, frames finite, the
    identity unchanged."""
    from training import slow

    g = tiny_semantic(fm, head=np.zeros(fm.modes + state.POSE, np.float32))
    s_dim = 6
    var = slow.VarModel(0.9 * np.eye(s_dim)[None], 1e-6 * np.eye(s_dim), tuple(f"c{i}" for i in range(s_dim)))
    g.set_slow_layer(slow.SlowLayer.from_var(var, 1.0))
    turned = _shifted(fm, ref, 1, -2.0, refs_script)
    fr = torch.from_numpy(np.stack([turned, turned]))[:, None]
    with torch.no_grad():
        s, _ = g.begin(fr, torch.zeros(2, 136), mode_origin=1.0)
        for _ in range(30):
            s.advance()
            o = s.slow.at(s.t)
            torch.testing.assert_close(s.s, s.shown - o - s.origin, atol=1e-6, rtol=0)


def _keyed(fm, m=0.5, leak=0.9):
    """A tiny semantic generator trained (config) with mode origin ``m`` and the same weights with the
    config's 0 (no key)."""
    cfg = models.GenConfig.preset("suhmo-rnn", "tiny", state="semantic", modes=fm.modes, leak=leak, mode_origin=m)
    torch.manual_seed(3)
    g = models.build_generator(cfg, spectral_norm=False).eval()
    g.set_face_model(fm)
    with torch.no_grad():                                           # a visibly moving head
        g.out.fc3.weight.mul_(0.01)
        g.out.fc3.bias.mul_(0.01)
    plain = models.build_generator(dataclasses.replace(cfg, mode_origin=0.0), spectral_norm=False).eval()
    plain.load_state_dict(g.state_dict())
    plain.set_face_model(fm)
    return g, plain


def test_mode_origin_config_round_trips_through_the_file(fm, tmp_path):
    """GenConfig.mode_origin is the file config key ``mode_origin`` (absent = 0, SPEC 9.5)."""
    g, plain = _keyed(fm)
    meta = g.cfg.to_meta()
    assert meta["mode_origin"] == 0.5 and "mode_origin" not in plain.cfg.to_meta()
    assert models.GenConfig.from_meta(meta, kind=g.cfg.kind) == g.cfg
    assert models.GenConfig.from_meta(plain.cfg.to_meta(), kind=g.cfg.kind).mode_origin == 0.0
    for gen, want in ((g, 0.5), (plain, None)):
        path = tmp_path / f"m{want}.safetensors"
        export.save(gen, path)
        back, file_meta = export.load_with_meta(path)
        assert json.loads(file_meta["config"]).get("mode_origin") == want
        assert back.cfg.mode_origin == (want or 0.0) and back.cfg.to_meta() == gen.cfg.to_meta()


def test_a_keyed_model_streams_with_its_own_origin(fm, ref, refs_script):
    """Every stream of a model trained with m = 0.5 uses it by default: the same as the weights at config 0
    with ``mode_origin=0.5`` passed; an explicit 0 is the key-less model's default."""
    g, plain = _keyed(fm)
    turned = _shifted(fm, ref, 0, 2.0, refs_script)
    refs = np.stack([ref, turned])
    own = models.generate(g, refs, 40, seed=2)
    assert np.array_equal(own, models.generate(plain, refs, 40, seed=2, mode_origin=0.5))
    assert np.array_equal(models.generate(g, refs, 40, seed=2, mode_origin=0.0), models.generate(plain, refs, 40, seed=2))
    assert not np.array_equal(own, models.generate(plain, refs, 40, seed=2))
    fr = torch.from_numpy(np.stack([turned, turned]))[:, None]
    with torch.no_grad():
        s, _ = g.begin(fr, torch.zeros(2, 136))
    assert s.origin is not None
    torch.testing.assert_close(s.origin[:, state.POSE:], 0.5 * s.shown[:, state.POSE:], atol=1e-7, rtol=0)


def test_mode_origin_on_a_landmark_config_is_refused():
    with pytest.raises(models.ModelConfigError, match="semantic"):
        models.GenConfig.preset("suhmo-rnn", "tiny", mode_origin=0.5)
    meta = {**models.GenConfig.preset("suhmo-rnn", "tiny").to_meta(), "mode_origin": 0.5}
    with pytest.raises(models.ModelConfigError, match="semantic"):
        models.GenConfig.from_meta(meta, kind="suhmo-rnn")
    assert models.GenConfig.preset("suhmo-rnn", "tiny", mode_origin=0.0).mode_origin == 0.0
    for bad in (-0.1, 1.5, True, "0.5"):
        with pytest.raises(models.ModelConfigError, match="mode_origin"):
            models.GenConfig.preset("suhmo-rnn", "tiny", state="semantic", modes=8, mode_origin=bad)


def test_shift_mode_adds_two_sigma_to_one_mode(fm, ref, refs_script):
    a0 = refs_script.coefficients(fm, ref[None])[0]
    for j in range(3):
        x = refs_script.shift_mode(fm, ref.astype(np.float64), j, 2.0)
        d = refs_script.coefficients(fm, x[None])[0] - a0
        want = np.zeros(fm.modes)
        want[j] = 2.0 * np.sqrt(fm.lam[j])
        np.testing.assert_allclose(d, want, atol=1e-7)
        p0 = state.pose(torch.from_numpy(ref.astype(np.float64)), fm.torch()["mean"])
        p1 = state.pose(torch.from_numpy(x), fm.torch()["mean"])
        np.testing.assert_allclose(p1.numpy(), p0.numpy(), atol=1e-9)          # the pose is re-applied
    # the mean shape itself is at distance 0
    m = (fm.mean.reshape(68, 2) * 1.5 + 0.5).reshape(-1)
    assert refs_script.mahalanobis(fm, refs_script.coefficients(fm, m[None]))[0] == pytest.approx(0.0, abs=1e-9)
    assert refs_script.mahalanobis(fm, np.sqrt(fm.lam)[None] * 3.0)[0] == pytest.approx(3.0 * np.sqrt(fm.modes))


def test_measure_helpers_known_answers(fm, ref, refs_script):
    spec = importlib.util.spec_from_file_location("issue27_unusual_faces", ROOT / "scripts" / "issue27_unusual_faces.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rng = np.random.default_rng(0)
    a0 = rng.normal(size=(50, 3))
    np.testing.assert_allclose(mod.slope(a0, -a0), [-1, -1, -1])           # every face goes to one face
    np.testing.assert_allclose(mod.slope(a0, np.zeros_like(a0)), [0, 0, 0], atol=1e-12)   # keeps its face
    np.testing.assert_allclose(mod.slope(a0, -0.5 * a0 + 0.3), [-0.5] * 3)  # an offset does not change it
    faces = np.stack([_shifted(fm, ref, j, s, refs_script) for j in range(3) for s in (-2.0, 2.0)])
    cands = faces.reshape(-1, 68, 2).astype(np.float64)
    assert mod.nearest_is_own(cands, cands, np.arange(len(cands))).all()
    assert not mod.nearest_is_own(cands, cands, (np.arange(len(cands)) + 1) % len(cands)).any()
