"""The slow layer's fit (training/slow.py, issue 27 item 3): known answers on synthetic processes."""
import numpy as np
import pytest

from training import slow


def _true(q=(1.0, 0.5)):
    a = np.array([[[1.2, 0.1], [0.0, 1.5]], [[-0.4, 0.0], [0.05, -0.6]]])
    return slow.VarModel(a, np.diag(q), ("u", "v"))


def test_fit_recovers_a_known_var2():
    m = _true()
    assert m.spectral_radius() < 1
    z = slow.simulate_slow(m, 3000, 8, seed=1)
    fit = slow.fit_var([(f"p{i}", z[i]) for i in range(8)], names=("u", "v"))
    np.testing.assert_allclose(fit.A, m.A, atol=0.04)
    np.testing.assert_allclose(np.diag(fit.Q), np.diag(m.Q), rtol=0.05)
    assert fit.info["people"] == 8 and fit.info["rows"] == 8 * 2998


def test_every_person_weighs_the_same():
    # person a: 10 pieces with innovation variance 1; person b: one piece with variance 4 (same dynamics):
    # weighted per person the fit's variance is the people's mean (2.5), per piece it would be (10 + 4) / 11
    za = slow.simulate_slow(_true((1.0, 1.0)), 600, 10, seed=2)
    zb = slow.simulate_slow(_true((4.0, 4.0)), 600, 1, seed=3)
    fit = slow.fit_var([("a", z) for z in za] + [("b", zb[0])])
    np.testing.assert_allclose(np.diag(fit.Q), 2.5, rtol=0.12)
    assert fit.info["people"] == 2 and fit.info["series"] == 11


def test_analytic_spectrum_matches_the_simulated_one():
    from scipy import signal as ssignal

    m = _true()
    z = slow.simulate_slow(m, 8000, 16, seed=4)
    f, p = ssignal.welch(z, fs=m.rate, nperseg=256, axis=1)
    sel = (f >= 0.1) & (f < 0.5)
    sim = p[:, sel].mean(0).sum(0)
    ana = slow.var_psd(m, f[sel]).sum(0)
    np.testing.assert_allclose(sim, ana, rtol=0.08)
    # and the total power is the stationary variance (Parseval)
    fa = np.linspace(0, m.rate / 2, 4001)
    tot = np.trapezoid(slow.var_psd(m, fa), fa, axis=0)
    np.testing.assert_allclose(tot, np.diag(m.stationary_cov()), rtol=0.01)


def test_band_limit_and_output_at_25_fps():
    t = np.arange(2000) / 25
    x = np.stack([np.sin(2 * np.pi * 0.2 * t), np.sin(2 * np.pi * 2.0 * t), np.full_like(t, 3.0)], 1)
    y = slow.band_limit(x)[200:-200]
    assert 0.85 < y[:, 0].std() / x[:, 0].std() < 1.1      # 0.2 Hz passes
    assert y[:, 1].std() < 0.05 * x[:, 1].std()              # 2 Hz is gone
    assert np.abs(y[:, 2]).max() < 1e-6                       # and the constant
    m = _true()
    a = slow.simulate(m, 500, 3, seed=5)
    assert a.shape == (3, 500, 2)
    np.testing.assert_allclose(slow.simulate(m, 500, 3, seed=5, gain=2.0), 2 * a)
    assert not slow.simulate(m, 500, 3, seed=5, gain=0.0).any()
    # linear interpolation of 5-fps knots: the 25-fps stream passes through them
    z = slow.simulate_slow(m, 500 // 5 + 2, 3, seed=5)
    np.testing.assert_allclose(a[:, ::5], z[:, :100])


def test_check_ranks_the_median_stream_among_people():
    m = _true()
    # people whose powers are 0.5x .. 2x the layer's own: the median stream sits in the middle
    own = slow.band_powers(slow.simulate(m, slow.SEGMENT, 64, seed=6)).mean(0)
    people = {f"p{i}": own * k for i, k in enumerate(np.geomspace(0.25, 4, 9))}
    c = slow.check(m, people, streams=64, seed=7)
    cell = c["cells"]["u_0.1_0.5"]
    assert cell["inside_iqr"] and 0.25 <= cell["rank"] <= 0.75
    loud = slow.check(m, people, streams=64, seed=7, gain=4.0)["cells"]["u_0.1_0.5"]
    assert not loud["inside_iqr"] and loud["rank"] > 0.75


def test_too_short_pieces_name_the_fix():
    with pytest.raises(slow.SlowError, match="10"):
        slow.fit_var([("a", np.zeros((2, 3)))])
