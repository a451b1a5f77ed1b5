"""The semantic state (docs/SPEC.md section 9): face model fit, encode/decode round trips, bounds, export."""
import math

import numpy as np
import pytest
import torch

from training import data, export, fixtures, models, state, train


@pytest.fixture(scope="module")
def ref():
    return fixtures.reference_face(fixtures.DEFAULT_OUT).astype(np.float64)


def similarity(x: np.ndarray, scale: float, angle: float, shift) -> np.ndarray:
    p = x.reshape(-1, 68, 2) - 0.5
    c, s = math.cos(angle), math.sin(angle)
    p = p @ np.array([[c, s], [-s, c]]) * scale + 0.5 + np.asarray(shift)
    return p.reshape(x.shape)


def synthetic_pieces(fm: state.FaceModel, ref: np.ndarray, n: int = 6, t: int = 200, seed: int = 0):
    """Pieces in pixels: the reference face moved by a slow pose and the first 3 modes."""
    rng = np.random.default_rng(seed)
    out = []
    tt = np.arange(t) / 25.0
    for i in range(n):
        base = ref.reshape(68, 2) + rng.normal(0, 0.004, (68, 2))             # a different identity
        frames = []
        for k in range(t):
            a = np.zeros(fm.modes)
            a[:3] = 0.03 * np.sin(2 * np.pi * (0.2 + 0.1 * np.arange(3)) * tt[k] + i)
            y = base.reshape(-1) + fm.basis @ a
            frames.append(similarity(y, 1.0 + 0.05 * np.sin(tt[k]), 0.05 * np.sin(0.5 * tt[k]),
                                     (0.02 * np.sin(0.3 * tt[k]), 0.0)))
        px = np.stack(frames).reshape(t, 68, 2) * 300.0 + 50.0
        out.append(data.Piece(f"syn{i}#0", f"p{i}", f"syn{i}", 0, px.astype(np.float32)))
    return out


def tt(x):
    return torch.from_numpy(np.asarray(x, dtype=np.float64))


# ---------------------------------------------------------------------------------------------- kernels
def test_pose_recovers_a_similarity(fm, ref):
    t = fm.torch()
    p0 = state.pose(tt(ref), t["mean"])
    moved = similarity(ref, 1.3, 0.2, (0.05, -0.03))
    p1 = state.pose(tt(moved), t["mean"])
    assert float(p1[2] - p0[2]) == pytest.approx(math.log(1.3), abs=1e-9)
    assert float(p1[3] - p0[3]) == pytest.approx(0.2, abs=1e-9)
    # the aligned shape does not depend on the similarity
    _, y0 = state.align(tt(ref), t["mean"])
    _, y1 = state.align(tt(moved), t["mean"])
    assert torch.allclose(y0, y1, atol=1e-9)


def test_reference_decodes_to_itself_and_identity_is_fixed(fm, ref):
    t = fm.torch()
    x = tt(ref)
    rp = state.pose(x, t["mean"])
    s = state.encode(x, rp, t["mean"], t["basis"])
    assert torch.allclose(s[:4], torch.zeros(4, dtype=s.dtype), atol=1e-12)
    ident = state.identity(x, t["mean"], t["basis"])
    assert torch.allclose(state.decode(s, rp, ident, t["basis"]), x, atol=1e-12)
    # any state decodes to a face whose out-of-mode part is the identity's
    rng = np.random.default_rng(1)
    for _ in range(5):
        sr = tt(np.r_[rng.normal(0, 0.05, 4), rng.normal(0, 1, fm.modes) * np.sqrt(fm.lam)])
        xr = state.decode(sr, rp, ident, t["basis"])
        _, y = state.align(xr, t["mean"])
        perp = lambda v: v - (v @ t["basis"]) @ t["basis"].T  # noqa: E731
        assert torch.allclose(perp(y), perp(ident), atol=1e-9)


def test_encode_inverts_decode(fm, ref):
    t = fm.torch()
    x = tt(ref)
    rp = state.pose(x, t["mean"])
    ident = state.identity(x, t["mean"], t["basis"])
    rng = np.random.default_rng(2)
    s = tt(np.c_[rng.normal(0, 0.05, (50, 4)), rng.normal(0, 1, (50, fm.modes)) * np.sqrt(fm.lam)])
    back = state.encode(state.decode(s, rp, ident, t["basis"]), rp, t["mean"], t["basis"])
    # modes: exact; pose: the identity's own offset from the mean moves the centroid/scale only slightly
    assert torch.allclose(back, s, atol=1e-9)


def test_roll_is_wrapped():
    a = torch.tensor([3.0, -3.0, 7.0, math.pi])
    w = state.wrap(a)
    assert (w > -math.pi - 1e-9).all() and (w <= math.pi + 1e-9).all()
    assert float(w[2]) == pytest.approx(7.0 - 2 * math.pi)


def test_bound_is_identity_inside_smooth_and_saturating():
    lo, hi, w = torch.tensor([-1.0]), torch.tensor([2.0]), torch.tensor([0.5])
    v = torch.linspace(-10, 10, 20001)[:, None]
    b, eng = state.bound(v, lo, hi, w)
    inside = (v >= lo) & (v <= hi)
    assert torch.equal(b[inside], v[inside])
    assert torch.equal(eng, (~inside).any(-1))
    assert float(b.max()) <= 2.5 and float(b.min()) >= -1.5           # tanh saturates (to f32 rounding at v = 10)
    d = torch.diff(b[:, 0]) / torch.diff(v[:, 0])
    assert (d >= 0).all() and float(d.max()) <= 1 + 1e-4          # monotone, slope <= 1, no jump at the knee
    assert float((b[1:, 0] - b[:-1, 0]).abs().max()) < 2e-3


def test_bound_state_centres_on_the_rows_start():
    lo, hi, w = -torch.ones(5), torch.ones(5), 0.1 * torch.ones(5)
    centre = torch.tensor([[0.8, 0, 0, 0, 0.0]])
    s = torch.tensor([[1.5, 0, 0, 0, 0.5]])                        # pose change 0.7 from its start: inside
    out, eng = state.bound_state(s, centre, lo, hi, w)
    assert torch.equal(out, s) and not bool(eng)
    out, eng = state.bound_state(torch.tensor([[0.8, 0, 0, 0, 1.5]]), centre, lo, hi, w)
    assert bool(eng) and float(out[0, 4]) < 1.1


# ---------------------------------------------------------------------------------------------- the fit
def test_fit_on_synthetic_pieces_finds_the_planted_modes(fm, ref):
    pieces = synthetic_pieces(fm, ref)
    fit = state.fit(pieces, modes=6, max_modes=12)
    assert fit.modes == 6 and fit.width == 10
    assert np.allclose(fit.basis.T @ fit.basis, np.eye(6), atol=1e-9)
    # the planted 3-mode subspace (flipped copies add their mirror images) lies in the first 6 modes
    planted = fm.basis[:, :3]
    resid = planted - fit.basis @ (fit.basis.T @ planted)
    assert np.linalg.norm(resid) / np.linalg.norm(planted) < 0.15
    assert (fit.lo < 0).all() and (fit.hi > 0).all() and (fit.margin > 0).all()
    # every training frame is inside the knees (relative to its piece's first frame)
    for p in pieces:
        x = data.normalise(p.landmarks, data.fit_norm(p.landmarks[0])).reshape(len(p), -1)
        assert not fit.engaged(fit.encode_seq(x[None].astype(np.float64))[0]).any()


def test_face_model_validation_names_the_fix(fm):
    bad = state.FaceModel.from_tensors(fm.tensors())
    with pytest.raises(state.StateError, match="orthonormal"):
        state.FaceModel(bad.mean, bad.basis * 2, bad.lam, bad.lo, bad.hi, bad.margin)
    with pytest.raises(state.StateError, match="lo < hi"):
        state.FaceModel(bad.mean, bad.basis, bad.lam, bad.hi, bad.lo, bad.margin)
    with pytest.raises(state.StateError, match="shape"):
        state.FaceModel(bad.mean[:10], bad.basis, bad.lam, bad.lo, bad.hi, bad.margin)
    with pytest.raises(state.StateError, match="python -m training.state fit"):
        state.FaceModel.load("/nonexistent/face.safetensors")


def test_committed_face_model_reconstructs_the_reference(fm, ref):
    x = ref[None, None]                                            # one frame: exact
    assert np.allclose(fm.roundtrip(np.repeat(x, 2, 1))[0], x[0], atol=1e-6)
    assert fm.modes == state.DEFAULT_MODES


# ---------------------------------------------------------------------------------------------- generators, export
def _semantic_gen(fm, kind="suhmo-rnn", **kw):
    cfg = models.GenConfig.preset(kind, "tiny", state="semantic", modes=fm.modes, **kw)
    g = models.build_generator(cfg)
    g.set_face_model(fm)
    return g


def test_gen_config_validates_the_state():
    with pytest.raises(models.ModelConfigError, match="semantic state needs modes"):
        models.GenConfig(state="semantic", modes=0)
    with pytest.raises(models.ModelConfigError, match="unknown state"):
        models.GenConfig(state="pixels")
    with pytest.raises(models.ModelConfigError, match="basis 0"):
        models.GenConfig(state="semantic", modes=4, basis=8)
    cfg = models.GenConfig(state="semantic", modes=4)
    assert cfg.width == 8 and models.GenConfig.from_meta(cfg.to_meta(), kind=cfg.kind) == cfg


@pytest.mark.parametrize("kind", ["suhmo-rnn", "suhmo-transformer"])
@pytest.mark.parametrize("variant", ["gan", "delta"])
def test_semantic_rollout_keeps_the_identity(fm, ref, kind, variant):
    g = _semantic_gen(fm, kind, variant=variant).eval()
    seq = models.generate(g, ref[None].astype(np.float32), 60, seed=3)[0]
    assert np.isfinite(seq).all()
    t = fm.torch()
    _, y = state.align(tt(np.r_[ref[None], seq]), t["mean"])
    perp = y - (y @ t["basis"]) @ t["basis"].T
    assert float((perp - perp[0]).abs().max()) < 1e-5            # who the face is never changes


@pytest.mark.parametrize("kind", ["suhmo-rnn", "suhmo-transformer"])
@pytest.mark.parametrize("dtype", ["f32", "f16"])
def test_semantic_export_round_trip(tmp_path, fm, ref, kind, dtype):
    g = _semantic_gen(fm, kind)
    d = g.cfg.width
    g.set_io_vectors(torch.linspace(-0.1, 0.1, 2 * d), torch.linspace(0.5, 2, 2 * d), torch.linspace(1e-3, 1e-2, d))
    meta = export.save(g, tmp_path / "m.safetensors", dtype=dtype)
    assert meta["version"] == "2" and meta["state"] == "semantic"
    back, m2 = export.load_with_meta(tmp_path / "m.safetensors")
    assert back.cfg == g.cfg and m2["state"] == "semantic"
    from safetensors import safe_open
    with safe_open(str(tmp_path / "m.safetensors"), "pt") as f:
        assert f.get_tensor("face.basis").dtype == torch.float32      # the face model stays F32
    a = models.generate(g.eval(), ref[None].astype(np.float32), 40, seed=5)
    b = models.generate(back, ref[None].astype(np.float32), 40, seed=5)
    assert np.abs(a - b).max() < (1e-5 if dtype == "f32" else 2e-3)


def test_export_rejects_a_broken_face_model(tmp_path, fm):
    g = _semantic_gen(fm)
    path = tmp_path / "m.safetensors"
    export.save(g, path)
    tensors, meta = export._read(path)
    tensors["face.basis"] = tensors["face.basis"] * 3
    export.write_safetensors(path, tensors, meta)
    with pytest.raises(export.ExportError, match="orthonormal"):
        export.load(path)
    tensors["face.basis"] = tensors["face.basis"] / 3
    meta = dict(meta, version="1")
    export.write_safetensors(path, tensors, meta)
    with pytest.raises(export.ExportError, match="version"):
        export.load(path)


def test_noise_settings_change_the_motion(fm, ref):
    """Inference noise keeps its meaning: seeds differ under the default noise; with no noise at all the
    pair is the reference twice and seeds do not matter."""
    g = _semantic_gen(fm).eval()
    with torch.no_grad():
        g.out.fc3.weight.mul_(0.05)
    r = ref[None].astype(np.float32)
    a = models.generate(g, r, 30, models.NoiseSettings(), seed=1)
    b = models.generate(g, r, 30, models.NoiseSettings(), seed=2)
    none = models.NoiseSettings(flip_prob=0, rescale_min=1, translate=0, init_vel=0)
    c = models.generate(g, r, 30, none, seed=1)
    d = models.generate(g, r, 30, none, seed=2)
    assert np.abs(a - b).max() > 1e-3
    assert np.array_equal(c, d)


# ---------------------------------------------------------------------------------------------- training
@pytest.mark.parametrize("st", ["semantic", "landmarks"])
def test_trainer_runs_in_both_states(tmp_path, fm, ref, st):
    pieces = synthetic_pieces(fm, ref, n=4, t=120)
    cfg = train.TrainConfig(preset="tiny", batch_pairs=2, val_n=8, val_frames=10, out=str(tmp_path / "run"),
                            progress=False, val_every=1000, log_every=1, state=st, modes=6, max_iters=2,
                            horizon=10, export=str(tmp_path / "m.safetensors"))
    tr = train.Trainer(cfg, pieces, pieces)
    summary = tr.run()
    assert summary["iter"] == 2
    gen, meta = export.load_with_meta(tmp_path / "m.safetensors")
    assert meta["version"] == ("2" if st == "semantic" else "1")
    assert gen.cfg.state == st and gen.cfg.width == (10 if st == "semantic" else 136)


def test_mean_reversion_pulls_towards_the_start(tmp_path, fm, ref):
    with pytest.raises(models.ModelConfigError, match="leak"):
        models.GenConfig(leak=0.9)                                 # landmark state: no leak
    cfg = models.GenConfig.preset("suhmo-rnn", "tiny", state="semantic", modes=fm.modes, leak=0.9)
    g = models.build_generator(cfg, spectral_norm=False).eval()
    g.set_face_model(fm)
    with torch.no_grad():                                          # a constant velocity c on mode 1
        g.out.fc3.weight.zero_()
        g.out.fc3.bias.zero_()
        g.out.fc3.bias[4] = 0.001
    r = torch.from_numpy(ref.astype(np.float32))[None].repeat(2, 1)
    with torch.no_grad():
        s, _ = g.begin(r[:, None], torch.zeros(2, 136), ref=r)
        for _ in range(300):
            s.advance()
    # S = S_ref + 0.9 (S - S_ref) + c  ->  S_ref + c / (1 - 0.9)
    assert float(s.s[0, 4] - s.s_ref[0, 4]) == pytest.approx(0.01, rel=1e-3)
    export.save(g, tmp_path / "leak.safetensors")
    back, meta = export.load_with_meta(tmp_path / "leak.safetensors")
    assert back.cfg.leak == pytest.approx(0.9) and '"leak": 0.9' in meta["config"]


# ---------------------------------------------------------------------------------------------- latent (SPEC 9.7)
def test_latent_normals_are_standard_and_counter_based():
    keys = np.array([models.latent_key(3, r) for r in range(4)], np.uint64)
    z = np.concatenate([models.latent_normals(keys, j, 8) for j in range(500)])
    assert z.dtype == np.float32 and abs(float(z.mean())) < 0.05 and abs(float(z.std()) - 1) < 0.05
    again = models.latent_normals(keys[2:3], 17, 8)
    assert np.array_equal(again[0], models.latent_normals(keys, 17, 8)[2])   # any knot, any row, on its own
    assert models.latent_key(3, 0) != models.latent_key(3, 1) != models.latent_key(4, 1)


def test_latent_is_eased_between_knots_every_hold_frames():
    keys = np.array([models.latent_key(0, r) for r in range(2)], np.uint64)
    lat = models.Latent(2, 3, 5, "cpu", keys, scale=2.0)
    zs = torch.stack([lat.at(t) for t in range(21)])
    for j in range(4):                                             # at the knots: 2 x the knot values
        assert torch.allclose(zs[5 * j], 2 * torch.from_numpy(models.latent_normals(keys, j, 3)))
    steps = (zs[1:] - zs[:-1]).abs().max()
    assert float(steps) < 2 * 2 * 4.5 * 0.3                        # smooth: no jump bigger than a knot gap / 2.2


def test_latent_config_validation_and_round_trip(tmp_path, fm, ref):
    with pytest.raises(models.ModelConfigError, match="latent"):
        models.GenConfig(latent=2)                                 # landmark state: no latent
    with pytest.raises(models.ModelConfigError, match="latent_hold"):
        models.GenConfig(state="semantic", modes=4, latent=2, latent_hold=0)
    for kind in ("suhmo-rnn", "suhmo-transformer"):
        cfg = models.GenConfig.preset(kind, "tiny", state="semantic", modes=fm.modes, latent=3, latent_hold=7)
        g = models.build_generator(cfg, spectral_norm=False).eval()
        g.set_face_model(fm)
        export.save(g, tmp_path / "lat.safetensors")
        back, meta = export.load_with_meta(tmp_path / "lat.safetensors")
        assert back.cfg.latent == 3 and back.cfg.latent_hold == 7 and '"latent": 3' in meta["config"]
        r = ref[None].astype(np.float32)
        a = models.generate(g, r, 40, seed=5)
        assert np.abs(a - models.generate(back, r, 40, seed=5)).max() < 1e-5
        # the amplitude is a noise control: 0 changes the stream, the same settings replay it
        quiet = models.generate(g, r, 40, models.NoiseSettings(latent=0.0), seed=5)
        assert np.abs(a - quiet).max() > 1e-6
        assert np.array_equal(a, models.generate(g, r, 40, seed=5))


def test_init_from_grows_latent_columns_without_changing_the_generator(tmp_path, fm, ref):
    """``--init-from`` of a latent-free run: the new latent columns start at zero, so the grown generator
    makes the same frames as the old one until it learns to read the latent."""
    pieces = synthetic_pieces(fm, ref, n=4, t=120)
    base = dict(preset="tiny", batch_pairs=2, val_n=8, val_frames=10, progress=False, val_every=1000,
                log_every=1, modes=6, max_iters=1, horizon=10)
    tr = train.Trainer(train.TrainConfig(out=str(tmp_path / "a"), **base), pieces, pieces)
    tr.run()
    grown = train.Trainer(train.TrainConfig(out=str(tmp_path / "b"), latent=2, latent_hold=5,
                                            init_from=str(tmp_path / "a" / "last.pt"), **base), pieces, pieces)
    assert "latent columns added" in grown.init_note and grown.iter == 0
    r = ref[None].astype(np.float32)
    a = models.generate(tr.gen, r, 30, seed=2)
    b = models.generate(grown.gen, r, 30, seed=2)
    assert grown.gen.cfg.latent == 2 and np.abs(a - b).max() < 1e-6
    with pytest.raises(train.TrainError, match="init-from"):
        train.TrainConfig(init_from=str(tmp_path / "missing.pt"), **base)


def test_init_from_a_weights_file_keeps_the_shipped_generator(tmp_path, fm, ref):
    """``--init-from X.safetensors``: the folded weights go back into a training generator (identity
    standardisation, spectral norm settled), with latent columns at zero, so it makes the file's frames;
    the Ds start fresh and ``--d-warmup`` trains them alone first."""
    pieces = synthetic_pieces(fm, ref, n=4, t=120)
    base = dict(preset="tiny", batch_pairs=2, val_n=8, val_frames=10, progress=False, val_every=1000,
                log_every=1, modes=6, max_iters=1, horizon=10)
    tr = train.Trainer(train.TrainConfig(out=str(tmp_path / "a"), **base), pieces, pieces)
    tr.run()
    train.settle_spectral_norm(tr.gen)            # a long run's vectors have converged; one step's have not
    export.save(tr.gen, tmp_path / "w.safetensors")
    grown = train.Trainer(train.TrainConfig(out=str(tmp_path / "b"), latent=2, latent_hold=5,
                                            init_from=str(tmp_path / "w.safetensors"), **base), pieces, pieces)
    assert "weights file" in grown.init_note and "latent columns added" in grown.init_note
    r = ref[None].astype(np.float32)
    a = models.generate(export.load(tmp_path / "w.safetensors"), r, 30, seed=2)
    b = models.generate(grown.gen, r, 30, seed=2)
    c = models.generate(grown.ema.model if grown.ema is not None else grown.gen, r, 30, seed=2)
    assert np.abs(a - b).max() < 1e-4 and np.abs(a - c).max() < 1e-4
    with pytest.raises(train.TrainError, match="transformer"):
        train.Trainer(train.TrainConfig(out=str(tmp_path / "c"), kind="suhmo-transformer",
                                        init_from=str(tmp_path / "w.safetensors"), **base), pieces, pieces)
    with pytest.raises(train.TrainError, match="d-warmup"):
        train.TrainConfig(d_warmup=5, **base)         # the warm-up belongs to the long-horizon path
    # the warm-up freezes G: its weights do not move while the Ds learn
    warm = train.Trainer(train.TrainConfig(out=str(tmp_path / "d"), streams=1, d_warmup=2, slow_d=False,
                                           init_from=str(tmp_path / "w.safetensors"),
                                           **{**base, "max_iters": 2}), pieces, pieces)
    before = {k: v.clone() for k, v in warm.gen.state_dict().items() if "_u" not in k and "_v" not in k}
    dbefore = [p.clone() for p in warm.ds.parameters()]
    warm.run()
    after = warm.gen.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in before.items())
    assert any(not torch.equal(p, q) for p, q in zip(dbefore, warm.ds.parameters()))


def test_init_optim_branches_with_the_checkpoints_adam_states(tmp_path, fm, ref):
    """``--init-from CK --init-optim`` (issue 27's arms branched from one G+D checkpoint): networks and the
    Adam moments of G and D come from the checkpoint, the learning rates are the new run's; without the
    flag the optimisers start fresh."""
    pieces = synthetic_pieces(fm, ref, n=4, t=120)
    base = dict(preset="tiny", batch_pairs=2, val_n=8, val_frames=10, progress=False, val_every=1000,
                log_every=1, modes=6, max_iters=2, horizon=10, streams=1, slow_d=False)
    a = train.Trainer(train.TrainConfig(out=str(tmp_path / "a"), **base), pieces, pieces)
    a.run()
    ck = train.load_checkpoint(tmp_path / "a" / "last.pt")
    b = train.Trainer(train.TrainConfig(out=str(tmp_path / "b"), init_from=str(tmp_path / "a" / "last.pt"),
                                        init_optim=True, seed=1, lr_d=3e-4, **base), pieces, pieces)
    assert "optimiser states of G, D taken" in b.init_note and b.iter == 0
    for opt, saved in ((b.opt_g, ck["opt"]["g"]), (b.opt_d, ck["opt"]["d"])):
        st = opt.state_dict()["state"]
        assert st and all(torch.equal(st[k]["exp_avg"], saved["state"][k]["exp_avg"]) for k in saved["state"])
    assert all(g["lr"] == 3e-4 for g in b.opt_d.param_groups)
    c = train.Trainer(train.TrainConfig(out=str(tmp_path / "c"), init_from=str(tmp_path / "a" / "last.pt"),
                                        **base), pieces, pieces)
    assert "optimiser" not in c.init_note and not c.opt_d.state_dict()["state"]
    b.run()                                          # and it trains from there
    assert b.iter == 2


def test_init_fresh_d_takes_the_generator_and_builds_the_arms_own_discriminators(tmp_path, fm, ref):
    """``--init-from CK --init-fresh-d`` (the ablations' shared generator warm-up): G and its EMA come
    from the checkpoint, the Ds are new ones of the run's own structure (a single-scale or jointless D
    for the D ablations), so they need not match the checkpoint's; without the flag they must."""
    pieces = synthetic_pieces(fm, ref, n=4, t=120)
    base = dict(preset="tiny", batch_pairs=2, val_n=8, val_frames=10, progress=False, val_every=1000,
                log_every=1, modes=6, max_iters=2, horizon=10, streams=1, slow_d=False)
    a = train.Trainer(train.TrainConfig(out=str(tmp_path / "a"), **base), pieces, pieces)
    a.run()
    ck = str(tmp_path / "a" / "last.pt")
    with pytest.raises(train.TrainError, match="discriminators do not match"):
        train.Trainer(train.TrainConfig(out=str(tmp_path / "b"), init_from=ck, ablation="no-joint-d", **base),
                      pieces, pieces)
    for abl in ("no-joint-d", "no-window-d", "none"):
        fresh = train.Trainer(train.TrainConfig(out=str(tmp_path / abl), init_from=ck, init_fresh_d=True,
                                                init_optim=True, ablation=abl, seed=3, **base), pieces, pieces)
        assert "discriminators fresh" in fresh.init_note and "optimiser states of G taken" in fresh.init_note
        assert (fresh.ds.joint is None) == (abl == "no-joint-d")
        gen = a.gen.state_dict()
        assert all(torch.equal(v, gen[k]) for k, v in fresh.gen.state_dict().items())
        mine = fresh.ds.state_dict()
        theirs = a.ds.state_dict()
        assert any(k not in theirs or mine[k].shape != theirs[k].shape or not torch.equal(mine[k], theirs[k])
                   for k in mine)
        assert not fresh.opt_d.state_dict()["state"]
    fresh.run()
    assert fresh.iter == 2


def test_moment_loss_is_zero_on_real_statistics_and_pushes_towards_them():
    from training import losses

    g = torch.Generator().manual_seed(0)
    real = torch.cumsum(torch.randn(16, 41, 6, generator=g), 1) * 0.01
    slow = torch.cumsum(torch.randn(8, 200, 6, generator=g), 1) * 0.01
    mom = losses.Moments(decay=0.0)
    mom.update(real, slow)
    loss, parts = mom.loss(real, slow)
    assert float(loss) < 1e-10 and parts["ratio_speed"] == pytest.approx(1.0)
    slow_gen = (0.5 * real).requires_grad_(True)                   # half the speed and spread
    loss, parts = mom.loss(slow_gen, 0.5 * slow)
    assert parts["ratio_speed"] == pytest.approx(0.5, rel=1e-4) and float(loss) > 0.1
    loss.backward()
    gr = slow_gen.grad
    step = slow_gen - 0.01 * gr / gr.norm() * slow_gen.norm()     # a small gradient step grows the motion
    assert float(mom.loss(step.detach(), 0.5 * slow)[0]) < float(loss)


# ---------------------------------------------------------------------------------------------- slow layer (SPEC 9.8)
def _slow_layer(dims=6, gain=0.8, hold=5, seed=0):
    from training import slow
    rng = np.random.default_rng(seed)
    a = np.stack([0.9 * np.eye(dims) + 0.02 * rng.standard_normal((dims, dims)), -0.1 * np.eye(dims)])
    var = slow.VarModel(a, np.diag(np.linspace(1e-4, 4e-4, dims)), tuple(f"s{i}" for i in range(dims)),
                        rate=25 // hold)
    return slow.SlowLayer.from_var(var, gain)


def test_slow_layer_starts_stationary_and_at_zero_offset():
    """``slow.init`` is the Cholesky factor of the stacked stationary covariance: knots drawn from it stay
    at that covariance; the offset of frame 0 is exactly zero and keyed streams are reproducible."""
    from training import slow
    layer = _slow_layer()
    sig = layer.init.astype(np.float64) @ layer.init.T.astype(np.float64)
    st = layer.stream(4000, 10, keys=np.arange(4000, dtype=np.uint64))
    assert float(st.at(0).abs().max()) == 0.0
    z = torch.stack(st.hist, 1).reshape(4000, -1).double().numpy()
    np.testing.assert_allclose(np.cov(z.T), sig, atol=0.08 * np.abs(sig).max())
    for _ in range(60):                                              # 60 knots later: still stationary
        st.at(st.j * layer.hold + layer.hold)
    np.testing.assert_allclose(np.var(st.hist[0].double().numpy(), 0), np.diag(sig)[:6], rtol=0.1)
    a = layer.stream(2, 10, keys=np.array([7, 8], np.uint64))
    b = layer.stream(2, 10, keys=np.array([7, 8], np.uint64))
    oa = torch.stack([a.at(t) for t in range(40)])
    ob = torch.stack([b.at(t) for t in range(40)])
    assert torch.equal(oa, ob) and float((oa[:, 0] - oa[:, 1]).abs().max()) > 0
    assert float(oa[:, :, 6:].abs().max()) == 0.0                     # coordinates beyond S stay still
    # linear between knots: frame 2 of 5 is 40% of the way from z_0 to z_1
    np.testing.assert_allclose(oa[2].numpy(), 0.4 * oa[5].numpy(), rtol=1e-5, atol=1e-9)
    with pytest.raises(slow.SlowError, match="re-fit"):
        slow.SlowLayer(layer.a[:, :3], layer.chol, layer.init)
    with pytest.raises(slow.SlowError, match="fewer modes"):
        layer.validate(width=4)


def test_slow_layer_band_power_matches_the_fitted_spectrum():
    """The layer's offsets at 25 fps carry the VAR's analytic 0.1-0.5 Hz power (linear interpolation
    loses a little of it near 0.5 Hz), for a synthetic layer and the committed fit; the committed fit
    (band-limited data) keeps almost nothing above 1 Hz."""
    from scipy import signal as ssignal
    from training import slow
    for layer in (_slow_layer(gain=1.0), slow.SlowLayer.load(gain=1.0)):
        d = layer.dims
        st = layer.stream(32, d, keys=np.arange(32, dtype=np.uint64))
        o = torch.stack([st.at(t) for t in range(25 * 400)], 1).double().numpy()
        f, p = ssignal.welch(o, fs=25, nperseg=2000, axis=1)      # 80 s: little leakage from below 0.1 Hz
        sel = (f >= 0.1) & (f < 0.5)
        sim = p[:, sel].mean(0).sum(0) * (f[1] - f[0])
        ana = slow.var_psd(layer.var(), f[sel]).sum(0) * (f[1] - f[0])
        np.testing.assert_allclose(sim, ana, rtol=0.12)
    hi = p[:, f >= 1.0].mean(0).sum(0) / p.mean(0).sum(0)
    assert hi.max() < 0.02


def test_slow_layer_in_the_stream_export_and_gain_zero(tmp_path, fm, ref):
    """The offset is added before the bound and the token keeps G's own state; the frame shows the sum;
    amplitude 0 gives the model without the layer bit for bit; the layer round-trips through the weights
    file (F32, config keys) and through ``training.slow attach``."""
    from training import slow
    g = _semantic_gen(fm).eval()
    r = ref[None].astype(np.float32)
    plain = models.generate(g, r, 30, seed=2)
    layer = _slow_layer(gain=2.0)
    g.set_slow_layer(layer)
    off = models.generate(g, r, 30, models.NoiseSettings(slow=0.0), seed=2)
    on = models.generate(g, r, 30, seed=2)
    assert np.array_equal(plain, off) and np.abs(on - plain).max() > 1e-3
    with torch.no_grad():
        fr, v0 = torch.from_numpy(np.stack([r[0], r[0]]))[:, None], torch.zeros(2, 136)
        keys = np.array([models.latent_key(2, 0), models.latent_key(2, 1)], np.uint64)
        s, _ = g.begin(fr, v0, ref=fr[:, 0], latent_keys=keys)
        o_ref = layer.stream(2, g.cfg.width, keys=keys)
        for t in range(12):
            s.advance()
            o = o_ref.at(t + 1)
            assert torch.allclose(s.shown, s.s + o, atol=1e-6) or int(s.engaged.sum()) > 0
    path = tmp_path / "m.safetensors"
    meta = export.save(g, path)
    assert '"slow_hold": 5' in meta["config"] and '"slow_gain": 2.0' in meta["config"]
    back = export.load(path)
    assert back.slow_layer is not None and back.slow_layer.gain == 2.0
    np.testing.assert_array_equal(back.slow_layer.a, layer.a)
    np.testing.assert_allclose(models.generate(back, r, 30, seed=2), on, atol=1e-5)
    g.set_slow_layer(None)
    export.save(g, tmp_path / "plain.safetensors")
    assert export.load(tmp_path / "plain.safetensors").slow_layer is None
    slow.attach(tmp_path / "plain.safetensors", tmp_path / "att.safetensors", layer)
    np.testing.assert_allclose(models.generate(export.load(tmp_path / "att.safetensors"), r, 30, seed=2), on, atol=1e-5)
    slow.attach(tmp_path / "plain.safetensors", tmp_path / "static.safetensors", layer, static=True)
    st = export.load(tmp_path / "static.safetensors")                 # the slow layer alone on a still face
    still = models.generate(st, r, 30, models.NoiseSettings(slow=0.0), seed=2)
    assert np.array_equal(still, np.repeat(still[:, :1], 30, 1))
    assert np.abs(models.generate(st, r, 30, seed=2) - still).max() > 1e-3
    tensors, meta = export._read(path)
    tensors["slow.a"] = tensors["slow.a"] * 50
    export.write_safetensors(path, tensors, meta)
    with pytest.raises(export.ExportError, match="re-fit"):
        export.load(path)


def test_trainer_trains_with_the_slow_layer_and_exports_it(tmp_path, fm, ref):
    pieces = synthetic_pieces(fm, ref, n=4, t=220)
    _slow_layer(dims=6, gain=0.5).save(tmp_path / "slow.safetensors")
    cfg = train.TrainConfig(preset="tiny", batch_pairs=2, val_n=8, val_frames=10, out=str(tmp_path / "run"),
                            progress=False, val_every=1000, log_every=1, modes=6, max_iters=2, horizon=10,
                            streams=1, slow_d=True, slow_d_people=True, w_slow=2.0,
                            slow=str(tmp_path / "slow.safetensors"), export=str(tmp_path / "m.safetensors"))
    tr = train.Trainer(cfg, pieces, pieces)
    assert tr.gen.slow_layer is not None and tr.ema is None or tr.ema.model.slow_layer is not None
    tr.run()
    back = export.load(tmp_path / "m.safetensors")
    assert back.slow_layer is not None and back.slow_layer.gain == 0.5
    ck = train.load_checkpoint(tmp_path / "run" / "last.pt")
    assert ck["train_config"]["slow"].endswith("slow.safetensors") and "slow_layer" in ck
    with pytest.raises(train.TrainError, match="training.slow fit"):
        train.TrainConfig(slow=str(tmp_path / "nope.safetensors"))
