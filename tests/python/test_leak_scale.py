"""The log-scale coordinate's own mean reversion (config key ``leak_scale``, SPEC 9.5): validation, the
weights file's config round trip, and known answers on a tiny generator whose head is a constant."""
import numpy as np
import pytest
import torch

from training import export, models, state
from tiny_models import tiny_semantic




STILL = models.NoiseSettings(flip_prob=0, rescale_min=1, translate=0, init_vel=0)


def test_leak_scale_is_validated():
    for bad in (0.4, 1.2, True, "0.9"):
        with pytest.raises(models.ModelConfigError, match="leak_scale"):
            models.GenConfig.preset("suhmo-rnn", "tiny", state="semantic", modes=4, leak_scale=bad)
    with pytest.raises(models.ModelConfigError, match="leak_scale"):
        models.GenConfig.preset("suhmo-rnn", "tiny", leak_scale=0.9)             # landmark state
    with pytest.raises(models.ModelConfigError, match="leak_scale"):
        models.GenConfig.preset("suhmo-rnn", "tiny", state="semantic", modes=4, variant="delta", leak_scale=0.9)


def test_absent_key_is_the_plain_leak_bit_for_bit(fm, ref):
    """leak_scale None and leak_scale = leak give the same bytes (the vector path changes nothing)."""
    a = tiny_semantic(fm, leak=0.9)
    b = tiny_semantic(fm, leak=0.9, leak_scale=0.9)
    b.load_state_dict(a.state_dict())
    assert np.array_equal(models.generate(a, ref[None], 40, seed=3), models.generate(b, ref[None], 40, seed=3))
    assert a.cfg.leak_vector() is not None and "leak_scale" not in a.cfg.to_meta()


def test_log_scale_settles_at_its_own_leak(fm, ref):
    """A constant head c: coordinate i settles at c_i / (1 - r_i) (r_i its leak): the log-scale at
    c / (1 - leak_scale), the x offset still at c / (1 - leak)."""
    c = np.zeros(fm.modes + state.POSE, np.float32)
    c[0], c[2] = 0.0002, 0.001
    t = 300
    g = tiny_semantic(fm, leak=0.95, leak_scale=0.8, head=c)
    x = models.generate(g, ref[None], t, STILL, seed=1)
    s = fm.encode_seq(x.astype(np.float64), ref=ref[None].astype(np.float64))[0, -1]
    assert s[2] == pytest.approx(c[2] * (1 - 0.8 ** t) / (1 - 0.8), rel=1e-3)
    assert s[0] == pytest.approx(c[0] * (1 - 0.95 ** t) / (1 - 0.95), rel=2e-3)


def test_weights_file_round_trip(fm, tmp_path):
    g = tiny_semantic(fm, leak=0.99, leak_scale=0.96)
    p = tmp_path / "m.safetensors"
    export.save(g, p)
    back = export.load(p)
    assert back.cfg.leak_scale == pytest.approx(0.96) and back.cfg.leak == pytest.approx(0.99)
