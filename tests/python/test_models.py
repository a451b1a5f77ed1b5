"""Generators, discriminators and the reference inference of training.models (SPEC.md sections 4-6)."""
import numpy as np
import pytest
import torch

from training import data, models

KINDS = models.KINDS


def tiny(kind, **kw):
    return models.GenConfig.preset(kind, "tiny", **kw)


def pair_batch(b=4, k=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    frames = 0.5 + 0.1 * torch.randn(b, k, 136, generator=g)
    vel0 = 0.01 * torch.randn(b, 136, generator=g)
    return frames, vel0


def built(cfg, seed=0):
    torch.manual_seed(seed)
    return models.build_generator(cfg).eval()


def features(pos, vel0):
    vel, acc = data.derivatives(pos, vel0)
    return torch.cat([pos, vel, acc], -1)


# --------------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("preset", ["paper", "cpu", "tiny"])
def test_config_meta_round_trip(kind, preset):
    cfg = models.GenConfig.preset(kind, preset, variant="delta", pair_mixing=False)
    meta = cfg.to_meta()
    assert meta["output"] == "delta" and meta["pair_mixing"] is False
    assert set(meta) == set(cfg.sizes()) | {"output", "pair_mixing"}
    back = models.GenConfig.from_meta(meta, kind=kind)
    assert back.to_meta() == meta and back.variant == "delta"
    # checkpoint form: kind/variant/ablation inside the dict
    back2 = models.GenConfig.from_meta({**meta, "kind": kind, "variant": "delta", "ablation": "no-pair-g"})
    assert back2 == back


def test_paper_sizes():
    p = models.PRESETS
    assert p["suhmo-rnn"]["paper"] == {"hidden": 1024, "mlp": 1024}
    t = p["suhmo-transformer"]["paper"]
    assert (t["embed"], t["layers"], t["heads"], t["ff"], t["head_hidden"]) == (272, 6, 8, 1024, 1024)


@pytest.mark.parametrize("bad", [
    dict(kind="lstm"), dict(variant="vae"), dict(hidden=0), dict(mlp=-3), dict(hidden=2.5),
    dict(kind="suhmo-transformer", embed=10, heads=4), dict(pair_mixing="yes"),
])
def test_bad_config_raises(bad):
    with pytest.raises(models.ModelConfigError):
        models.GenConfig(**bad)


def test_from_meta_errors():
    with pytest.raises(models.ModelConfigError, match="lacks"):
        models.GenConfig.from_meta({"hidden": 4}, kind="suhmo-rnn")
    with pytest.raises(models.ModelConfigError, match="kind"):
        models.GenConfig.from_meta({"hidden": 4, "mlp": 4})
    with pytest.raises(models.ModelConfigError, match="output"):
        models.GenConfig.from_meta({"hidden": 4, "mlp": 4, "output": "delta"}, kind="suhmo-rnn", variant="gan")


# --------------------------------------------------------------------------------------------------
# generators
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("variant", models.VARIANTS)
@pytest.mark.parametrize("k", [1, 3])
def test_generator_shapes_and_teacher_forcing(kind, variant, k):
    gen = built(tiny(kind, variant=variant))
    frames, vel0 = pair_batch(4, k)
    out = gen(frames, vel0, 7)
    assert out["pos"].shape == (4, k + 7, 136)
    assert out["recon"].shape == (4, k - 1, 136)
    assert torch.equal(out["pos"][:, :k], frames)
    assert torch.isfinite(out["pos"]).all()
    assert gen(frames, vel0, 0)["pos"].shape == (4, k, 136)


@pytest.mark.parametrize("kind", KINDS)
def test_generator_is_differentiable(kind):
    torch.manual_seed(0)
    gen = models.build_generator(tiny(kind))              # train mode, spectral norm on for the RNN
    frames, vel0 = pair_batch(4, 2)
    out = gen(frames, vel0, 5)
    (out["pos"].square().mean() + out["recon"].square().mean()).backward()
    grads = [p.grad for p in gen.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0


@pytest.mark.parametrize("kind", KINDS)
def test_velocity_head_integrates_and_delta_head_offsets(kind):
    frames, vel0 = pair_batch(2, 1)
    for variant in ("gan", "delta"):
        gen = built(tiny(kind, variant=variant))
        trace = {}
        with torch.no_grad():
            s, _ = gen.begin(frames, vel0, trace, trace_steps=2)
            p1, p2 = s.advance(), s.advance()
        if variant == "gan":
            assert torch.allclose(p1, frames[:, 0] + trace["step0.head"])
            assert torch.allclose(p2, p1 + trace["step1.head"])
            assert torch.equal(trace["step1.x"][:, 136:], trace["step0.head"])   # V_{t+1} = G
        else:
            assert torch.allclose(p1, frames[:, 0] + trace["step0.head"])
            assert torch.allclose(p2, frames[:, 0] + trace["step1.head"])        # P_ref + D
            assert torch.allclose(trace["step1.x"][:, 136:], p1 - frames[:, 0])


@pytest.mark.parametrize("kind", KINDS)
def test_pair_mixing_changes_partner_output(kind):
    gen = built(tiny(kind))
    frames, vel0 = pair_batch(4, 2)
    other = frames.clone()
    other[1] += 0.05                                        # change row 0's partner only
    other[3] += 0.05                                        # and row 2's partner
    with torch.no_grad():
        a, b = gen(frames, vel0, 10)["pos"], gen(other, vel0, 10)["pos"]
    assert (a[0, 2:] - b[0, 2:]).abs().max() > 1e-4, "row 0 must see its partner"
    assert (a[2, 2:] - b[2, 2:]).abs().max() > 1e-4


@pytest.mark.parametrize("kind", KINDS)
def test_no_pair_g_does_not_mix(kind):
    gen = built(tiny(kind, pair_mixing=False))
    frames, vel0 = pair_batch(4, 2)
    other = frames.clone()
    other[1] += 0.05
    with torch.no_grad():
        a, b = gen(frames, vel0, 10)["pos"], gen(other, vel0, 10)["pos"]
    assert torch.equal(a[0], b[0]) and torch.equal(a[2:], b[2:])
    assert (a[1] - b[1]).abs().max() > 1e-3
    # one row on its own gives the same output (an odd batch is fine without mixing)
    with torch.no_grad():
        single = gen(frames[:1], vel0[:1], 10)["pos"]
    assert torch.allclose(single[0], a[0], atol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_pair_mixing_needs_even_batch(kind):
    gen = built(tiny(kind))
    frames, vel0 = pair_batch(3, 1)
    with pytest.raises(models.ModelConfigError, match="even batch"):
        gen(frames, vel0, 2)


@pytest.mark.parametrize("kind", KINDS)
def test_bad_inputs_raise(kind):
    gen = built(tiny(kind))
    frames, vel0 = pair_batch(2, 2)
    with pytest.raises(models.ModelConfigError):
        gen(frames[..., :100], vel0, 2)
    with pytest.raises(models.ModelConfigError):
        gen(frames, vel0[:1], 2)
    with pytest.raises(models.ModelConfigError):
        gen(frames, vel0, -1)
    with pytest.raises(models.ModelConfigError):
        gen(frames[:, :0], vel0, 2)


@pytest.mark.parametrize("kind", KINDS)
def test_causal_teacher_forcing(kind):
    """Changing observed frame 2 leaves the predictions of frames 1 and 2 unchanged."""
    gen = built(tiny(kind))
    frames, vel0 = pair_batch(4, 4)
    later = frames.clone()
    later[:, 2] += 0.1
    with torch.no_grad():
        a, b = gen(frames, vel0, 3), gen(later, vel0, 3)
    assert torch.equal(a["recon"][:, :2], b["recon"][:, :2])
    assert (a["recon"][:, 2] - b["recon"][:, 2]).abs().max() > 1e-4


def test_transformer_full_is_causal():
    gen = built(tiny("suhmo-transformer", context=64))
    xs = torch.randn(4, 12, 272)
    ys = xs.clone()
    ys[:, 7:] += torch.randn(4, 5, 272)
    with torch.no_grad():
        a, b = gen.full(xs), gen.full(ys)
    assert torch.allclose(a[:, :7], b[:, :7], atol=1e-6, rtol=0)
    assert (a[:, 7:] - b[:, 7:]).abs().max() > 1e-4


@pytest.mark.parametrize("context,t", [(64, 20), (8, 30), (1, 6)])
@pytest.mark.parametrize("mixing", [True, False])
def test_kv_cache_equals_full_recompute(context, t, mixing):
    gen = built(tiny("suhmo-transformer", context=context, pair_mixing=mixing))
    xs = torch.randn(4, t, 272)
    partner = models.partner_index(4, mixing)
    with torch.no_grad():
        full = gen.full(xs)
        state = gen.start(xs[:, 0], partner, None)
        steps = []
        for i in range(t):
            y, state = gen.step(xs[:, i], state, partner, None)
            steps.append(y)
            assert all(c["sk"].shape[2] <= context for c in state)
    assert torch.allclose(torch.stack(steps, 1), full, atol=1e-5, rtol=0)


def test_transformer_rollout_equals_full_on_its_inputs():
    gen = built(tiny("suhmo-transformer", context=5))
    frames, vel0 = pair_batch(2, 2)
    trace = {}
    with torch.no_grad():
        s, _ = gen.begin(frames, vel0, trace, trace_steps=40)
        for _ in range(15):
            s.advance()
    n = s.t
    xs = torch.stack([trace[f"step{i}.x"] for i in range(n)], 1)
    heads = torch.stack([trace[f"step{i}.head"] for i in range(n)], 1)
    with torch.no_grad():
        assert torch.allclose(gen.full(xs), heads, atol=1e-5, rtol=0)


def test_band_mask():
    m = models.band_mask(4, 4, 2)
    want = torch.tensor([[1, 0, 0, 0], [1, 1, 0, 0], [0, 1, 1, 0], [0, 0, 1, 1]], dtype=torch.bool)
    assert torch.equal(m, want)
    assert torch.equal(models.band_mask(1, 4, 2), want[3:])


def test_tensor_names_are_the_spec_names():
    rnn = models.build_generator(tiny("suhmo-rnn"), spectral_norm=False)
    # the standardisation buffers are training state, folded at export (not SPEC tensors)
    assert set(rnn.state_dict()) == set(rnn.tensor_names()) | set(models.IO_BUFFERS)
    assert "out.fc1.weight" in rnn.tensor_names() and "lstm.weight_ih" in rnn.tensor_names()
    sn = models.build_generator(tiny("suhmo-rnn"))
    assert set(sn.export_tensors()) == set(rnn.tensor_names())
    tf = models.build_generator(tiny("suhmo-transformer"))
    assert set(tf.state_dict()) == set(tf.tensor_names()) | set(models.IO_BUFFERS)
    assert "blocks.1.cross_attn.out.weight" in tf.tensor_names()
    assert tf.state_dict()["blocks.0.self_attn.q.weight"].shape == (16, 16)


# --------------------------------------------------------------------------------------------------
# discriminators
# --------------------------------------------------------------------------------------------------
D_SWITCHES = [dict(), dict(exhaustive=True), dict(single_scale=True), dict(n_windows=1)]


@pytest.mark.parametrize("switch", D_SWITCHES)
@pytest.mark.parametrize("t,k", [(45, 5), (12, 1), (3, 2)])
def test_discriminators_finite_scores(switch, t, k):
    torch.manual_seed(0)
    cfg = models.DConfig.preset("tiny", **switch)
    pos = 0.5 + 0.1 * torch.randn(6, t, 136)
    feats = features(pos, 0.01 * torch.randn(6, 136)).requires_grad_(True)
    fd, wd, jd = models.FrameD(cfg), models.WindowD(cfg), models.JointWindowD(cfg)
    sf, sw, sj = fd(feats, k), wd(feats, k), jd(feats, k)
    assert sf.shape == (6, t) and sw.shape == (6,) and sj.shape == (3,)
    for s in (sf, sw, sj):
        assert torch.isfinite(s).all()
    (sf.mean() + sw.mean() + sj.mean()).backward()
    assert torch.isfinite(feats.grad).all() and feats.grad.abs().sum() > 0
    assert all(torch.isfinite(p.grad).all() for d in (fd, wd, jd) for p in d.parameters() if p.grad is not None)


def test_sample_windows():
    cfg = models.DConfig()
    g = torch.Generator().manual_seed(0)
    for t in (1, 4, 7, 45, 100):
        ws = models.sample_windows(t, cfg, g)
        assert len(ws) == cfg.n_windows
        assert all(0 <= s and s + w <= t for s, w in ws)
        assert all(w in cfg.scales or w == t for _, w in ws)
    ex = models.sample_windows(45, models.DConfig(exhaustive=True))
    want = sum(len(range(0, 45 - w + 1, w // 2)) for w in (5, 10, 20, 40))
    assert len(ex) == want and (0, 40) in ex and (40, 5) in ex
    assert models.sample_windows(45, models.DConfig(single_scale=True)) == [(0, 45)]
    widths = {w for _ in range(50) for _, w in models.sample_windows(45, cfg, g)}
    assert widths == {5, 10, 20, 40}, "all scales must be drawn"


def test_window_d_explicit_windows_and_projection():
    torch.manual_seed(0)
    cfg = models.DConfig.preset("tiny")
    wd = models.WindowD(cfg)
    feats = features(0.5 + 0.1 * torch.randn(4, 20, 136), torch.zeros(4, 136))
    a = wd(feats, 3, windows=[(0, 5), (10, 10)])
    b = wd(feats, 3, windows=[(10, 10), (0, 5)])
    assert torch.allclose(a, b, atol=1e-6)
    # the projection term makes the score depend on the observed frames
    other = feats.clone()
    other[:, :3] += 0.1
    c = wd(other, 3, windows=[(10, 10)])
    assert (c - wd(feats, 3, windows=[(10, 10)])).abs().max() > 1e-6
    with pytest.raises(models.ModelConfigError):
        wd(feats, 3, windows=[(15, 10)])


def test_joint_d_pools_pairs():
    torch.manual_seed(0)
    jd = models.JointWindowD(models.DConfig.preset("tiny")).requires_grad_(False)
    feats = features(0.5 + 0.1 * torch.randn(4, 10, 136), torch.zeros(4, 136))
    a = jd(feats, 1, windows=[(0, 10)])
    swapped = feats[[1, 0, 2, 3]]
    assert torch.allclose(jd(swapped, 1, windows=[(0, 10)]), a, atol=1e-6), "max-pool is symmetric"
    other = feats.clone()
    other[1] += 0.2
    b = jd(other, 1, windows=[(0, 10)])
    assert abs(float(b[0] - a[0])) > 1e-6 and float(b[1] - a[1]) == 0.0
    with pytest.raises(models.ModelConfigError, match="pairs"):
        jd(feats[:3], 1)


@pytest.mark.parametrize("bad", [lambda f: f[..., :100], lambda f: f[:, :0]])
def test_discriminator_bad_input(bad):
    feats = torch.zeros(2, 10, 408)
    with pytest.raises(models.ModelConfigError):
        models.WindowD(models.DConfig.preset("tiny"))(bad(feats), 1)
    with pytest.raises(models.ModelConfigError):
        models.FrameD(models.DConfig.preset("tiny"))(feats, 11)


def test_gan_step_every_kind_and_switch():
    """One D step and one G step (hinge) per generator kind, variant and ablation switch: finite losses."""
    dcfg_base = models.DConfig.preset("tiny")
    frames, vel0 = pair_batch(4, 3)
    real = torch.cat([frames, frames[:, -1:] + 0.01 * torch.randn(4, 6, 136)], 1)
    for kind in KINDS:
        for variant in models.VARIANTS:
            for abl in ("none", "no-window-d", "no-joint-d", "no-pair-g"):
                torch.manual_seed(0)
                gen = models.build_generator(tiny(kind, variant=variant, pair_mixing=abl != "no-pair-g"))
                dcfg = models.DConfig(**{**dcfg_base.__dict__, "single_scale": abl == "no-window-d"})
                ds = [models.FrameD(dcfg), models.WindowD(dcfg)] + ([] if abl == "no-joint-d" else
                                                                    [models.JointWindowD(dcfg)])
                out = gen(frames, vel0, 6)
                fr, ff = features(real, vel0), features(out["pos"], vel0)
                d_loss = sum(torch.relu(1 - d(fr, 3)).mean() + torch.relu(1 + d(ff.detach(), 3)).mean() for d in ds)
                g_loss = -sum(d(ff, 3).mean() for d in ds) + 0.01 * (out["pos"] - real).square().mean()
                (d_loss + g_loss).backward()
                assert torch.isfinite(d_loss) and torch.isfinite(g_loss), (kind, variant, abl)


# --------------------------------------------------------------------------------------------------
# reference inference
# --------------------------------------------------------------------------------------------------
def ref_face():
    torch.manual_seed(1)
    return (0.5 + 0.15 * torch.rand(136) - 0.075).numpy()


def test_make_pair_draws():
    ref = ref_face()
    frames, vel0, d = models.make_pair(ref, models.NoiseSettings(), np.random.default_rng(3))
    assert frames.shape == (2, 136) and vel0.shape == (2, 136) and frames.dtype == np.float32
    assert np.array_equal(frames[0], ref.astype(np.float32))
    assert np.abs(d["vel"]).max() <= 0.01
    assert np.array_equal(vel0[:, 0::2], np.repeat(d["vel"][:, :1], 68, 1))
    assert np.array_equal(vel0[:, 1::2], np.repeat(d["vel"][:, 1:], 68, 1))
    assert 0.8 <= d["rescale"] <= 1.0
    assert frames[1].min() >= -1e-6 and frames[1].max() <= 0.99 + 1e-6
    # identity settings: the partner is the reference
    ident = models.NoiseSettings(flip_prob=0.0, rescale_min=1.0, translate=0.0, init_vel=0.0)
    f2, v2, _ = models.make_pair(ref, ident, np.random.default_rng(3))
    assert np.allclose(f2[1], ref, atol=1e-7) and not v2.any()
    # always flip, no rescale/translation: the mirrored face
    flip = models.NoiseSettings(flip_prob=1.0, rescale_min=1.0, translate=0.0)
    f3, _, d3 = models.make_pair(ref, flip, np.random.default_rng(3))
    assert d3["flip"] and np.allclose(f3[1], data.flip(ref.reshape(68, 2)).reshape(-1), atol=1e-7)


@pytest.mark.parametrize("bad", [np.zeros(10), np.full(136, np.nan), np.full(136, 300.0)])
def test_make_pair_bad_reference(bad):
    with pytest.raises(models.ModelConfigError):
        models.make_pair(bad, models.NoiseSettings(), np.random.default_rng(0))


def test_bad_noise_settings():
    with pytest.raises(models.ModelConfigError):
        models.NoiseSettings(flip_prob=2.0)
    with pytest.raises(models.ModelConfigError):
        models.NoiseSettings(rescale_min=0.0)


@pytest.mark.parametrize("kind", KINDS)
def test_reference_animator_matches_generate_and_forward(kind):
    gen = built(tiny(kind, context=6) if kind == "suhmo-transformer" else tiny(kind))
    ref = ref_face()
    anim = models.ReferenceAnimator(gen, ref, seed=5)
    frames = np.stack([anim.step() for _ in range(15)])
    assert frames.shape == (15, 136) and np.isfinite(frames).all()
    assert np.array_equal(anim.draws["partner"], anim.frames[1, 0].numpy())
    batch = models.generate(gen, np.stack([ref, ref_face() * 0.9 + 0.05]), 15, seed=5)
    assert batch.shape == (2, 15, 136)
    # a batch of 2 runs other GEMM kernels than a batch of 1 (rounding differs, by CPU too: 1.9e-6 on an
    # AMD EPYC): positions integrate it, so the tolerance is a few ulps of the largest coordinate per step
    tol = 1e-6 * max(1.0, float(np.abs(frames).max()))
    assert np.allclose(batch[0], frames, atol=tol)
    with torch.no_grad():
        fwd = gen(anim.frames, anim.vel0, 15)["pos"][0, 1:].numpy()
    assert np.allclose(fwd, frames, atol=tol)
    # different seeds, different draws and motion
    other = models.generate(gen, ref[None], 15, seed=6)
    assert np.abs(other[0] - frames).max() > 1e-5


def test_generate_bad_arguments():
    gen = built(tiny("suhmo-rnn"))
    with pytest.raises(models.ModelConfigError):
        models.generate(gen, np.zeros((2, 10)), 5)
    with pytest.raises(models.ModelConfigError):
        models.generate(gen, ref_face()[None], -1)
    assert models.generate(gen, ref_face()[None], 0).shape == (1, 0, 136)


def test_endless_transformer_stays_bounded():
    gen = built(tiny("suhmo-transformer", context=4))
    anim = models.ReferenceAnimator(gen, ref_face(), seed=0)
    for _ in range(50):
        anim.step()
    assert all(c["sk"].shape[2] == 4 for c in anim.stream.state)
