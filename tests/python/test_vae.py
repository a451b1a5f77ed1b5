"""The comparison VAEs (training/vae.py): shapes, losses, sampling, KV cache, weights file, evaluation dispatch."""
import json

import numpy as np
import pytest
import torch

from training import data, export, models
from training import vae as V
from training import vae_models as VM


def tiny(kind, seed=0):
    torch.manual_seed(seed)
    return V.build(V.VaeConfig.preset(kind, "tiny"))


def face(seed=0) -> np.ndarray:
    """A plausible normalised face: the shipped reference (or a val-like synthetic face), jittered."""
    rng = np.random.default_rng(seed)
    ang = np.linspace(0, 2 * np.pi, 68, endpoint=False)
    pts = 0.5 + 0.22 * np.stack([np.cos(ang), np.sin(ang)], 1) + rng.normal(0, 0.01, (68, 2))
    return pts.reshape(-1).astype(np.float32)


def batch(b=6, t=12, seed=0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    base = torch.from_numpy(face(seed))
    walk = torch.cumsum(0.003 * torch.randn(b, t, 2, generator=g), 1).repeat(1, 1, 68)
    return base + walk + 0.001 * torch.randn(b, t, 136, generator=g)


@pytest.mark.parametrize("kind", V.KINDS)
def test_loss_is_finite_and_has_gradients(kind):
    m = tiny(kind)
    for k in (1, 3):
        parts = m.loss(batch(), k)
        assert all(torch.isfinite(v) for v in parts.values()), parts
        assert parts["loss"] > 0 and parts["mse"] > 0
        m.zero_grad()
        parts["loss"].backward()
        grads = [p.grad for p in m.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads)


@pytest.mark.parametrize("kind", V.KINDS)
def test_a_few_steps_reduce_the_loss_on_one_batch(kind):
    m = tiny(kind)
    x = batch(8, 10, seed=1)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    torch.manual_seed(0)
    m.eval()  # no dropout: a deterministic objective apart from the latent draws
    first = float(m.loss(x, 2)["loss"].detach())
    for _ in range(40):
        opt.zero_grad()
        m.loss(x, 2)["loss"].backward()
        opt.step()
    assert float(m.loss(x, 2)["loss"].detach()) < 0.7 * first


@pytest.mark.parametrize("kind", V.KINDS)
@pytest.mark.parametrize("n", [0, 1, 7, 95])
def test_generate_shapes_and_finite(kind, n):
    m = tiny(kind)
    refs = np.stack([face(0), face(1), face(2)])
    out = V.generate(m, refs, n, seed=0)
    assert out.shape == (3, n, 136) and out.dtype == np.float32
    assert np.isfinite(out).all()
    assert m.training  # generate restores the mode


@pytest.mark.parametrize("kind", V.KINDS)
def test_sampling_varies_with_seed_and_repeats_with_same_seed(kind):
    m = tiny(kind)
    refs = np.stack([face(0)] * 4)
    a = V.generate(m, refs, 20, seed=0)
    b = V.generate(m, refs, 20, seed=0)
    c = V.generate(m, refs, 20, seed=1)
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > 1e-4
    # rows with the same reference get different latents: varied outputs for one reference
    assert np.abs(a[0] - a[1]).max() > 1e-4


def test_actor_chunks_continue_from_the_last_frames():
    m = tiny("actor")
    h = m.cfg.horizon
    out = V.generate(m, face(0)[None], 2 * h + 3, seed=0)
    # the chunk seam is no bigger a jump than the model makes anyway: positions stay near the face
    steps = np.abs(np.diff(out[0], axis=0)).max(1)
    assert steps[h - 1] < 10 * np.median(steps) + 0.05
    assert np.abs(out - face(0)).max() < 1.0


def test_renorm_round_trip_and_identity_on_a_normalised_face():
    x = batch(3, 5).reshape(3, 5, 136)
    c, s = VM.renorm_params(x)
    assert torch.allclose(VM._unapply(VM._apply(x, c, s), c, s), x, atol=1e-6)
    win, _ = data.eval_windows([data.Piece("p#0", "p", "p", 0, _pixels(60))], 1, 1, seed=0)
    ref = torch.from_numpy(win.reshape(1, 1, 136))
    c, s = VM.renorm_params(ref)
    assert torch.allclose(VM._apply(ref, c, s), ref, atol=1e-5)


def test_kv_cache_equals_full_recomputation():
    m = tiny("hitdvae").eval()
    x = torch.randn(3, 3 * m.cfg.context, m.cfg.embed)  # longer than the window: the cache slides
    full = m.trunk(x)
    caches = [dict() for _ in m.trunk.blocks]
    inc = torch.stack([m.trunk.step(x[:, t], caches) for t in range(x.shape[1])], 1)
    assert torch.allclose(full, inc, atol=1e-5)
    assert caches[0]["k"].shape[2] == m.cfg.context


def test_hitdvae_sample_matches_the_teacher_forced_graph():
    """The cached sampler feeds the same tokens the training graph would: recomputing the trunk on the
    sampled sequence (with the sampled latents) reproduces the sampled velocities."""
    m = tiny("hitdvae").eval()
    obs = batch(2, 3).reshape(2, 3, 136)
    torch.manual_seed(0)
    g1 = torch.Generator().manual_seed(5)
    out = m.sample(obs, 6, g1)
    assert out.shape == (2, 6, 136)
    # re-run with the generator replayed and record latents by monkeypatching the prior draw
    zs = []
    orig = m._decode

    def rec(g, z):
        zs.append(z)
        return orig(g, z)

    m._decode = rec
    out2 = m.sample(obs, 6, torch.Generator().manual_seed(5))
    m._decode = orig
    assert torch.equal(out, out2)
    g2 = torch.Generator().manual_seed(5)
    w = torch.randn(2, m.cfg.latent_w, generator=g2)
    seq = torch.cat([obs, out], 1)
    u = m.features(seq)
    mu_q, lv_q = m.encode_z(u[:, :3], w)
    z_obs = mu_q + (0.5 * lv_q).exp() * torch.randn(mu_q.shape, generator=g2)
    z = torch.cat([z_obs, torch.stack(zs, 1)], 1)
    with torch.no_grad():
        gfull = m.trunk(m._token(u[:, :-1], z[:, :-1], w[:, None]))
        v = m._decode(gfull[:, 2:], z[:, 3:])
    assert torch.allclose(v, seq[:, 3:] - seq[:, 2:-1], atol=1e-5)


@pytest.mark.parametrize("kind", V.KINDS)
def test_weights_round_trip(tmp_path, kind):
    m = tiny(kind)
    p = tmp_path / f"{kind}.safetensors"
    meta = V.save(m, p, train_info={"iterations": 3})
    back, meta2 = V.load_with_meta(p)
    assert meta2 == meta and meta["kind"] == kind and meta["format"] == "headmotion-weights"
    assert meta["version"] == "1" and meta["variant"] == "vae" and json.loads(meta["train"]) == {"iterations": 3}
    assert back.cfg == m.cfg and not back.training
    refs = np.stack([face(0), face(3)])
    assert np.allclose(V.generate(back, refs, 50, seed=2), V.generate(m, refs, 50, seed=2), atol=1e-6)
    # the SUHMo loader refuses the kind with a clear error instead of building something wrong
    with pytest.raises(export.ExportError, match="kind"):
        export.load(p)


def test_bad_files_and_inputs_raise_clear_errors(tmp_path):
    with pytest.raises(V.VaeError, match="not found"):
        V.load(tmp_path / "nope.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"junk" * 10)
    with pytest.raises(V.VaeError, match="readable"):
        V.load(tmp_path / "junk.safetensors")
    suhmo = models.build_generator(models.GenConfig.preset("suhmo-rnn", "tiny"))
    export.save(suhmo, tmp_path / "rnn.safetensors")
    with pytest.raises(V.VaeError, match="not a VAE"):
        V.load(tmp_path / "rnn.safetensors")
    m = tiny("actor")
    meta = V.save(m, tmp_path / "a.safetensors")
    cfg = json.loads(meta["config"])
    cfg["embed"] = 32
    from training.export import write_safetensors

    write_safetensors(tmp_path / "bad.safetensors", dict(m.state_dict()), {**meta, "config": json.dumps(cfg)})
    with pytest.raises(V.VaeError, match="shape"):
        V.load(tmp_path / "bad.safetensors")
    with pytest.raises(V.VaeError, match="136"):
        V.generate(m, np.zeros((2, 10)), 5)
    with pytest.raises(V.VaeError, match="NaN"):
        V.generate(m, np.full((1, 136), np.nan), 5)
    with pytest.raises(V.VaeError, match="normalised"):
        V.generate(m, np.full((1, 136), 300.0), 5)
    with pytest.raises(V.VaeError, match="n_frames"):
        V.generate(m, face(0)[None], -1)
    with pytest.raises(V.VaeError, match="observed"):
        m.loss(batch(), 0)
    with pytest.raises(V.VaeError, match="multiple"):
        V.VaeConfig(kind="actor", embed=10, heads=4)
    with pytest.raises(V.VaeError, match="kind"):
        V.VaeConfig(kind="gan")
    with pytest.raises(V.VaeError, match="beta"):
        V.TrainConfig(beta=-1.0)


def test_evaluation_loader_dispatches_on_kind(tmp_path):
    from training import evaluate as EV

    for kind in V.KINDS:
        p = tmp_path / f"{kind}.safetensors"
        V.save(tiny(kind), p)
        row = EV.model_row(f"my{kind}={p}")
        assert row.name == f"my{kind}" and row.meta["kind"] == kind
        refs = np.stack([face(0), face(1)])
        out = EV.safe_generate(row, refs, 45, seed=0, log=lambda *_: None)
        assert out.shape == (2, 45, 68, 2) and np.isfinite(out).all()


def _pixels(t, seed=0):
    """A pixel-space piece: a face of ~200 px drifting around (640, 360)."""
    rng = np.random.default_rng(seed)
    f = (face(seed).reshape(68, 2) - 0.5) * 450 + np.array([640.0, 360.0])
    return (f[None] + np.cumsum(rng.normal(0, 0.8, (t, 1, 2)), 0)).astype(np.float32)


def test_trainer_runs_checkpoints_logs_and_exports(tmp_path):
    pieces = [data.Piece(f"p{i}#0", f"p{i}", f"p{i}", 0, _pixels(120, i)) for i in range(3)]
    for kind in V.KINDS:
        out = tmp_path / kind
        cfg = V.TrainConfig(kind=kind, preset="tiny", minutes=1.0, max_iters=4, batch=4, val_every=2, val_n=4,
                            val_frames=12, log_every=2, out=str(out), progress=False)
        tr = V.Trainer(cfg, train_pieces=pieces, val_pieces=pieces)
        val = tr.run()
        assert tr.it == 4 and np.isfinite(val["speed_ratio"])
        recs = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
        assert {r["type"] for r in recs} >= {"start", "train", "val", "end"}
        assert (out / "last.pt").is_file() and (out / "best.pt").is_file() and (out / "losses.png").is_file()
        meta = tr.export(str(out / "w.safetensors"))
        assert json.loads(meta["train"])["iterations"] == 4
        assert V.load(out / "w.safetensors").cfg.kind == kind
        # resume continues the iteration count
        cfg2 = V.TrainConfig(**{**cfg.__dict__, "max_iters": 6, "resume": True})
        tr2 = V.Trainer(cfg2, train_pieces=pieces, val_pieces=pieces)
        assert tr2.it == 4
        tr2.run()
        assert tr2.it == 6
