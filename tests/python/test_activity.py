"""Issue 27 item 6 (bursts): the activity envelope of ``training.models`` (SPEC 9.9), a per-row, slowly
varying gain on the generator's velocity increment; known answers on tiny generators."""
import math

import numpy as np
import pytest
import torch

from training import export, fixtures, models, state
from tiny_models import tiny_semantic




ACT = dict(activity_between=0.45, activity_within=0.6, activity_tau=1.0)


def test_config_is_validated_and_round_trips(tmp_path, fm, ref):
    with pytest.raises(models.ModelConfigError, match="activity"):
        models.GenConfig(activity_between=0.3)                        # landmark state: no envelope
    with pytest.raises(models.ModelConfigError, match="activity_within"):
        models.GenConfig(state="semantic", modes=4, activity_within=-0.1)
    with pytest.raises(models.ModelConfigError, match="activity_tau"):
        models.GenConfig(state="semantic", modes=4, activity_within=0.5, activity_tau=0.0)
    with pytest.raises(models.ModelConfigError, match="velocity"):
        models.GenConfig(state="semantic", modes=4, variant="delta", activity_within=0.5)
    with pytest.raises(models.ModelConfigError, match="activity"):
        models.NoiseSettings(activity=5.0)
    g = tiny_semantic(fm, **ACT)
    export.save(g, tmp_path / "act.safetensors")
    back, meta = export.load_with_meta(tmp_path / "act.safetensors")
    assert (back.cfg.activity_between, back.cfg.activity_within, back.cfg.activity_tau) == (0.45, 0.6, 1.0)
    assert '"activity_within": 0.6' in meta["config"]
    r = ref[None]
    assert np.abs(models.generate(g, r, 30, seed=2) - models.generate(back, r, 30, seed=2)).max() < 1e-5
    plain = tiny_semantic(fm)
    export.save(plain, tmp_path / "plain.safetensors")
    assert "activity" not in export.load_with_meta(tmp_path / "plain.safetensors")[1]["config"]


def test_amplitude_zero_is_the_model_without_an_envelope(fm, ref):
    g = tiny_semantic(fm, **ACT)
    plain = tiny_semantic(fm)
    plain.load_state_dict(g.state_dict())
    r = np.stack([ref, ref[::-1].copy()])
    off = models.generate(g, r, 40, models.NoiseSettings(activity=0.0), seed=3)
    assert np.array_equal(off, models.generate(plain, r, 40, seed=3))
    on = models.generate(g, r, 40, seed=3)
    assert np.abs(on - off).max() > 1e-6
    assert np.array_equal(on, models.generate(g, r, 40, seed=3))        # a seed replays
    # the reference animator follows the same setting
    quiet = models.ReferenceAnimator(g, ref, models.NoiseSettings(activity=0.0), seed=3)
    plain_anim = models.ReferenceAnimator(plain, ref, models.NoiseSettings(), seed=3)
    for _ in range(10):
        assert np.array_equal(quiet.step(), plain_anim.step())


def test_gain_statistics_match_the_process():
    """The per-row level's log-sd = activity_between, the within part an AR(1) with rho = exp(-1 / (25 tau)),
    every row on its own (counter-based), inside the clamp; without a between part the mean squared gain is 1."""
    cfg = models.GenConfig.preset("suhmo-rnn", "tiny", state="semantic", modes=4, activity_between=0.4,
                                  activity_within=0.3, activity_tau=0.5)
    keys = np.array([models.latent_key(9, r) for r in range(400)], np.uint64)
    act = models.Activity(cfg, 400, "cpu", keys)
    e = torch.cat([act.at(t) for t in range(1, 501)], 1).double().numpy()   # (rows, frames)
    lo, hi = models.ACTIVITY_GAIN_RANGE
    assert e.min() >= lo and e.max() <= hi
    flat = models.Activity(models.GenConfig.preset("suhmo-rnn", "tiny", state="semantic", modes=4,
                                                   activity_within=0.3, activity_tau=0.5), 400, "cpu", keys)
    e2 = torch.cat([flat.at(t) for t in range(1, 501)], 1).double().numpy() ** 2
    assert abs(e2.mean() - 1.0) < 0.05
    le = np.log(e)
    assert abs(le.mean(1).std() - math.hypot(0.4, 0.3 * math.sqrt(2 * 0.5 * 25 / 500))) < 0.06
    w = le - le.mean(1, keepdims=True)
    rho = float((w[:, 1:] * w[:, :-1]).sum() / (w[:, :-1] ** 2).sum())
    assert abs(rho - math.exp(-1 / (25 * 0.5))) < 0.02
    one = models.Activity(cfg, 1, "cpu", keys[7:8])
    again = torch.cat([one.at(t) for t in range(1, 501)], 1).double().numpy()
    assert np.array_equal(again[0], e[7])


def test_a_constant_head_moves_by_the_gain_times_the_head(fm, ref):
    """Zero weights and a small constant head: each step's state increment is e_t x head (leak 1, bound
    far away), e_t the stream's own gain."""
    head = np.zeros(4 + fm.modes, np.float32)
    head[0] = 2e-4
    g = tiny_semantic(fm, head=head, **ACT)
    s, _ = g.begin(torch.from_numpy(np.stack([ref, ref]))[:, None], torch.zeros(2, 136),
                   latent_keys=np.array([models.latent_key(1, r) for r in range(2)], np.uint64))
    gains = models.Activity(g.cfg, 2, "cpu", np.array([models.latent_key(1, r) for r in range(2)], np.uint64))
    with torch.no_grad():
        for t in range(1, 30):
            before = s.s.clone()
            s.advance()
            inc = (s.s - before)[:, 0]
            assert torch.allclose(inc, gains.at(t)[:, 0] * 2e-4, rtol=1e-4, atol=1e-9)
