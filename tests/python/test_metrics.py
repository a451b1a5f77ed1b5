"""Tier A metrics on synthetic inputs with known answers (training/metrics.py, training/procedural.py)."""
import numpy as np
import pytest

from training import metrics as M
from training import procedural as P


def synthetic_face(rng=None, jitter=0.0):
    """A plausible 68-point face in model space (centre ~(0.5, 0.5), IOD ~0.18), iBUG order."""
    rng = rng or np.random.default_rng(0)
    pts = np.zeros((68, 2))
    a = np.linspace(np.pi * 0.95, np.pi * 0.05, 17)
    pts[0:17] = np.stack([0.5 + 0.2 * np.cos(a), 0.45 + 0.22 * np.sin(a)], -1)  # jaw (y down: sin > 0 is lower)
    pts[17:22] = np.stack([np.linspace(0.33, 0.46, 5), 0.37 - 0.02 * np.sin(np.linspace(0, np.pi, 5))], -1)
    pts[22:27] = np.stack([np.linspace(0.54, 0.67, 5), 0.37 - 0.02 * np.sin(np.linspace(0, np.pi, 5))], -1)
    pts[27:31] = np.stack([np.full(4, 0.5), np.linspace(0.42, 0.53, 4)], -1)
    pts[31:36] = np.stack([np.linspace(0.46, 0.54, 5), np.full(5, 0.56)], -1)
    e = np.linspace(0, 2 * np.pi, 7)[:-1]
    pts[36:42] = np.stack([0.41 - 0.035 * np.cos(e), 0.43 + 0.012 * np.sin(e)], -1)
    pts[42:48] = np.stack([0.59 - 0.035 * np.cos(e), 0.43 + 0.012 * np.sin(e)], -1)
    m = np.linspace(0, 2 * np.pi, 13)[:-1]
    pts[48:60] = np.stack([0.5 - 0.07 * np.cos(m), 0.63 + 0.025 * np.sin(m)], -1)
    m = np.linspace(0, 2 * np.pi, 9)[:-1]
    pts[60:68] = np.stack([0.5 - 0.05 * np.cos(m), 0.63 + 0.01 * np.sin(m)], -1)
    return pts + jitter * rng.normal(size=pts.shape)


def faces(n, seed=0, jitter=0.004):
    rng = np.random.default_rng(seed)
    return np.stack([synthetic_face(rng, jitter) for _ in range(n)])


def random_walk(n, t, seed=0, step=0.002, iod_jitter=0.0):
    """n sequences of t frames: rigid random-walk translation of varied synthetic faces."""
    rng = np.random.default_rng(seed)
    base = faces(n, seed)
    tr = np.cumsum(rng.normal(0, step, (n, t, 1, 2)), axis=1)
    return base[:, None] + tr + iod_jitter * rng.normal(size=(n, t, 68, 2))


@pytest.fixture(scope="module")
def frozen():
    return M.fit_frozen(random_walk(200, 41, seed=1, iod_jitter=0.002))


def test_fd_identical_is_zero_and_grows_with_mean_shift():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(2000, 8))
    assert M.frechet_distance(a, a) == pytest.approx(0.0, abs=1e-6)
    prev = 0.0
    for shift in (0.5, 1.0, 2.0):
        fd = M.frechet_distance(a, a + shift)
        assert fd == pytest.approx(8 * shift ** 2, rel=1e-6)  # same covariance: FD = |shift|^2
        assert fd > prev
        prev = fd


def test_fd_known_gaussians():
    # N(0, 1) vs N(0, 4) in 1-D: FD = 1 + 4 - 2 * sqrt(4) = 1
    assert M.frechet_from_stats([0.0], [[1.0]], [0.0], [[4.0]]) == pytest.approx(1.0, abs=1e-6)
    # diagonal covariances: sum of per-dim terms (sqrt s1 - sqrt s2)^2
    s1, s2 = np.diag([1.0, 9.0, 0.25]), np.diag([4.0, 1.0, 0.25])
    assert M.frechet_from_stats(np.zeros(3), s1, np.ones(3), s2) == pytest.approx(3 + 1 + 4 + 0, abs=1e-6)


def test_fd_nonfinite_is_nan_not_crash():
    a = np.ones((10, 3))
    b = a.copy()
    b[0, 0] = np.nan
    assert np.isnan(M.frechet_distance(a, b))
    with pytest.raises(M.MetricsError):
        M.frechet_distance(np.ones((5, 3)), np.ones((5, 4)))


def test_canonical_shape_is_invariant_to_similarity():
    f = synthetic_face()
    c, d, roll, y = M.rigid_canonical(f)
    th, s, t = 0.3, 1.7, np.array([0.1, -0.05])
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    g = (f - 0.5) @ R.T * s + 0.5 + t
    c2, d2, roll2, y2 = M.rigid_canonical(g)
    assert np.allclose(y, y2, atol=1e-9)
    assert roll2 - roll == pytest.approx(th)
    assert d2 / d == pytest.approx(s)
    assert abs(roll) < 1e-9  # the synthetic face is upright


def test_static_sequence_speed_ratio_zero_and_frac_static_one(frozen):
    real = random_walk(120, 40, seed=2)
    refs = real[:, 0]
    rs = M.real_stats(real, refs, frozen)
    static = np.repeat(refs[:, None], 40, axis=1)
    m = M.tier_a(static, refs, rs, frozen)
    assert m["speed_ratio"] == 0.0
    assert m["frac_static"] == 1.0
    assert m["accel_ratio"] == 0.0 and m["jerk_ratio"] == 0.0
    assert m["identity_residual"] == pytest.approx(0.0, abs=1e-6)
    assert m["spectrum_lsd_db"] > 50  # no power at all: pinned to the -80 dB floor
    # the real set against itself sits at ideal values
    same = M.tier_a(real, refs, rs, frozen)
    for k in ("fld_frame", "t_fld", "ftd_8", "ftd_20", "ftd_40", "fvmd_lm", "spectrum_lsd_db"):
        assert same[k] == pytest.approx(0.0, abs=1e-6), k
    for k in ("speed_ratio", "accel_ratio", "jerk_ratio", "sf_ratio_1", "sf_ratio_16", "band_2_6_ratio"):
        assert same[k] == pytest.approx(1.0, rel=1e-9), k
    assert m["ftd_8"] > 1.0 and m["fvmd_lm"] > 1.0


def test_apd_deterministic_is_zero_and_scales():
    seq = random_walk(5, 40, seed=3)
    gens = np.stack([seq] * 4)
    assert M.apd(gens) == 0.0
    shifted = np.stack([seq + np.array([k * 0.01, 0.0]) for k in range(3)])  # pairs differ by 0.01, 0.01, 0.02 in x
    iod = np.median(M.iod(seq), axis=1)
    expect = np.mean((0.01 + 0.01 + 0.02) / 3 / iod)
    assert M.apd(shifted) == pytest.approx(expect, rel=1e-6)
    gen = P.ProceduralHeadBob(P.ProceduralConfig())
    refs = faces(6).reshape(6, 136)
    g = np.stack([gen.generate(refs, 40, seed=s) for s in range(3)]).reshape(3, 6, 40, 68, 2)
    assert M.apd(g) > 0
    st = np.stack([P.StaticBaseline().generate(refs, 40, seed=s) for s in range(3)]).reshape(3, 6, 40, 68, 2)
    assert M.apd(st) == 0.0


def test_fvmd_known_histogram():
    f = synthetic_face()
    # constant velocity to the right of 2% of the IOD per frame: weight ceil(log2(2 + 1)) / 8 = 2/8,
    # direction angle 0 -> bin floor((0 + pi) / (pi / 4)) = 4; acceleration 0 -> no votes.
    iod = M.iod(f)
    seq = f[None] + (np.arange(41)[:, None, None] * np.array([0.02 * iod, 0.0]))[:, None, :].reshape(41, 1, 2)
    d = M.fvmd_descriptors(seq[None])
    assert d.shape == (1, 80)
    sizes = [17, 10, 9, 12, 20]
    for r, s in enumerate(sizes):
        assert d[0, r * 8 + 4] == pytest.approx(4 * s * 2 / 8)  # 4 frames per cube x points x weight
        assert d[0, r * 8:(r + 1) * 8].sum() == pytest.approx(4 * s * 2 / 8)
    assert d[0, 40:].sum() == pytest.approx(0.0, abs=1e-9)
    assert np.all(M.fvmd_descriptors(np.repeat(f[None, None], 20, axis=1)) == 0)


def test_structure_function_slopes_and_kurtosis():
    t = np.arange(64.0)
    lin = np.stack([0.001 * t, 0 * t], -1)[None]
    assert M.sf_slope(M.structure_function(lin)) == pytest.approx(2.0, abs=1e-9)
    rng = np.random.default_rng(0)
    white = rng.normal(size=(200, 64, 2))
    assert abs(M.sf_slope(M.structure_function(white))) < 0.05
    walk = np.cumsum(white, axis=1)
    assert M.sf_slope(M.structure_function(walk)) == pytest.approx(1.0, abs=0.1)
    assert abs(M.excess_kurtosis(rng.normal(size=200000))) < 0.05
    assert M.excess_kurtosis(rng.laplace(size=200000)) == pytest.approx(3.0, abs=0.2)
    assert np.isnan(M.excess_kurtosis(np.zeros(100)))


def test_spectrum_identical_and_band_ratio():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(100, 40, 4))
    m, _ = M.spectrum_metrics(a, a)
    assert m["spectrum_lsd_db"] == pytest.approx(0.0, abs=1e-9)
    m2, _ = M.spectrum_metrics(2 * a, a)  # 4x the power in every band, 6 dB everywhere
    assert m2["band_2_6_ratio"] == pytest.approx(4.0, rel=1e-9)
    assert m2["spectrum_lsd_db"] == pytest.approx(10 * np.log10(4), rel=1e-3)


def test_identity_procrustes_and_retrieval():
    fs = faces(30, seed=4, jitter=0.01)
    th = 0.2
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    moved = (fs - 0.5) @ R.T * 1.2 + 0.52
    assert np.allclose(M.procrustes_residual(moved, fs), 0, atol=1e-6)
    assert M.retrieval_top1(moved, fs) == 1.0
    shuffled = fs[np.roll(np.arange(30), 1)]
    assert M.retrieval_top1(moved, shuffled) == 0.0
    assert M.procrustes_residual(moved, shuffled).mean() > 0.01


def test_nonfinite_generation_scores_nan(frozen):
    real = random_walk(60, 40, seed=7)
    rs = M.real_stats(real, real[:, 0], frozen)
    bad = real.copy()
    bad[3, 10] = np.inf
    m = M.tier_a(bad, real[:, 0], rs, frozen)
    assert m["nonfinite_share"] == pytest.approx(1 / 60)
    assert np.isnan(m["fld_frame"])


def test_mean_ci():
    r = M.mean_ci([1.0, 2.0, 3.0, np.nan])
    assert r["n"] == 3 and r["mean"] == 2.0
    assert r["ci95"] == pytest.approx(1.96 * 1.0 / np.sqrt(3))
    assert M.mean_ci([np.nan])["n"] == 0


def test_frozen_roundtrip(tmp_path, frozen):
    p = tmp_path / "f.npz"
    sha = frozen.save(p)
    assert sha == M.sha256_file(p)
    back = M.FrozenTierA.load(p)
    x = random_walk(3, 41, seed=8)
    assert np.allclose(back.features(x), frozen.features(x))
    with pytest.raises(M.MetricsError, match="freeze"):
        M.FrozenTierA.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(M.MetricsError):
        M.FrozenTierA.load(tmp_path / "junk.npz")


def test_procedural_amplitude_matching_and_bad_input():
    real = random_walk(300, 41, seed=9, step=0.003)
    amp = P.fit_amplitudes(real)
    gen = P.make_variant("procedural", amp)
    refs = real[:, 0].reshape(300, 136)
    g = gen.generate(refs, 40, seed=0).reshape(300, 40, 68, 2)
    sig = M.rigid_signals(np.concatenate([real[:, :1], g], 1))
    rms = np.sqrt(np.mean((sig[:, 1:, :2] - sig[:, :1, :2]) ** 2, axis=(0, 1)))
    assert rms == pytest.approx([amp["amp_tx"], amp["amp_ty"]], rel=0.25)
    assert np.allclose(g[:, 0], refs.reshape(300, 68, 2), atol=0.05)  # starts near the reference
    with pytest.raises(P.ProceduralError):
        gen.generate(np.full((2, 136), np.nan), 10)
    with pytest.raises(P.ProceduralError):
        gen.generate(refs, -1)
    with pytest.raises(P.ProceduralError):
        P.make_variant("nope", amp)
    with pytest.raises(P.ProceduralError):
        P.ProceduralHeadBob(P.ProceduralConfig(amp_tx=float("inf")))
    mouth = P.make_variant("procedural+mouth", amp).generate(refs[:20], 40, seed=1).reshape(20, 40, 68, 2)
    op = P.mouth_opening(mouth)
    assert op.max() > P.mouth_opening(real[:20, :1]).max()
