"""Long-horizon metrics (training/longeval.py) on streams whose answer is known, and `evaluate long`'s CLI."""
import numpy as np
import pytest

from training import data
from training import evaluate as EV
from training import long_report as LR
from training import longeval as L
from training import metrics as M

from test_metrics import faces, random_walk, synthetic_face


def _pose(base, tx, ty, ls, roll):
    """Apply per-frame pose (T,) arrays to one face (68, 2) about its head centre -> (T, 68, 2)."""
    c = base[27:48].mean(0)
    q = base - c
    cos, sin = np.cos(roll)[:, None], np.sin(roll)[:, None]
    rot = np.stack([cos * q[:, 0] - sin * q[:, 1], sin * q[:, 0] + cos * q[:, 1]], -1)
    return c + np.stack([tx, ty], -1)[:, None] + np.exp(ls)[:, None, None] * rot


def _ou(rng, t, tau_s, amp):
    """Mean-reverting (Ornstein-Uhlenbeck) signal of t frames with time constant tau_s and std amp."""
    a = np.exp(-1 / (25 * tau_s))
    x = np.zeros(t)
    x[0] = rng.normal(0, amp)
    e = rng.normal(0, amp * np.sqrt(1 - a * a), t)
    for i in range(1, t):
        x[i] = a * x[i - 1] + e[i]
    return x


def _talking(seed, t, jitter=0.0, walk=False):
    """A 'real-like' head: slow mean-reverting pose and a randomly opening mouth (one face)."""
    rng = np.random.default_rng(seed)
    base = synthetic_face(rng, 0.003)
    if walk:  # a random walk of the pose: no pull back, white-noise steps
        steps = [np.cumsum(rng.normal(0, s, t)) for s in (0.004, 0.004, 0.004, 0.006)]
        x = _pose(base, *steps)
    else:
        x = _pose(base, _ou(rng, t, 2.0, 0.01), _ou(rng, t, 2.0, 0.008), _ou(rng, t, 3.0, 0.02),
                  _ou(rng, t, 2.0, 0.03))
    mouth = 0.01 * np.maximum(0, _ou(rng, t, 0.1, 1.0))  # random opening, a few per second
    x[:, 55:60, 1] += mouth[:, None]
    x[:, 65:68, 1] += mouth[:, None]
    return x + jitter * rng.normal(size=x.shape)


def _pieces(seeds, t=600):
    return [data.Piece(f"p{s}#0", f"p{s}", f"p{s}", 0, (_talking(s, t) * 400).astype(np.float32)) for s in seeds]


@pytest.fixture(scope="module")
def ref():
    frozen = M.fit_frozen(random_walk(200, 41, seed=1, iod_jitter=0.002))
    real = L.real_stats(_pieces(range(12)), frozen, L.longest_lag(_pieces(range(12))))
    floor = L.real_stats(_pieces(range(100, 112)), frozen, real.info["lag_frames"])
    return frozen, real, floor


def _score(streams, ref):
    frozen, real, floor = ref
    n = len(streams)
    rng = np.random.default_rng(0)
    k = min(len(floor.shape_a), len(real.shape_a), 2000)
    ffd = M.frechet_distance(floor.shape_a[rng.choice(len(floor.shape_a), k, replace=False)],
                             real.shape_a[rng.choice(len(real.shape_a), k, replace=False)])
    # streams (N, T, 68, 2) in model units; segment = the last SEGMENT frames, reference = frame 0
    seg = streams[:, -L.SEGMENT:]
    s = L.segment_stats(seg, streams[:, 0], frozen)
    m = L.score(s, real, ffd, {8: n * 124, 20: n * 49}, 2000)
    return m, L.checks(m)


def _norm(x):
    return np.stack([data.normalise(s, data.fit_norm(s[0])) for s in x * 400]).astype(np.float64)


def test_same_process_passes_every_rule(ref):
    m, c = _score(_norm(np.stack([_talking(200 + i, 1200) for i in range(12)])), ref)
    for k in ("out_of_frame", "speed_ratio", "residual"):
        assert c[k]["pass"], (k, m)
    assert 0.8 < m["speed_ratio"] < 1.25 and m["pose_in_range"] > 0.93
    # the band rule is not asserted here: these 12 real people are one process, so their interquartile
    # range is only the estimation noise of one person's mean (e.g. pose 2-6 Hz 0.95-1.03); real people
    # differ by an order of magnitude (test_band_rule_typical_person_passes_still_and_lively_fail)
    # measured, not yet right: with 12 streams the shape FD of changes from ONE reference frame per stream
    # is ~5x the floor of many real frame pairs (few references dominate the FD); see the report notes


def test_random_walk_fails_pose_and_band_rules(ref):
    m, c = _score(_norm(np.stack([_talking(300 + i, 1500, walk=True) for i in range(12)])), ref)
    assert not c["pose_in_range"]["pass"] and m["pose_in_range"] < 0.9
    assert not c["bands"]["pass"]
    assert m["pose_0.1_0.5"] > 1.4 or m["pose_6_12.5"] > 1.4  # no pull back: power where real has none


def test_jitter_fails_speed_and_top_band(ref):
    m, c = _score(_norm(np.stack([_talking(200 + i, 1200, jitter=0.004) for i in range(12)])), ref)
    assert not c["speed_ratio"]["pass"] and m["speed_ratio"] > 1.4
    assert m["shape_6_12.5"] > 1.4 and m["pose_6_12.5"] > 1.4 and not c["bands"]["pass"]


def test_static_and_out_of_frame_and_nan(ref):
    x = _norm(np.stack([_talking(200 + i, 600) for i in range(6)]))
    static = np.repeat(x[:, :1], 600, 1)
    m, c = _score(static, ref)
    assert m["speed_ratio"] == 0 and not c["speed_ratio"]["pass"] and c["out_of_frame"]["pass"]
    assert m["pose_in_range"] == 1.0  # a frozen pose never leaves the real range
    gone = x.copy()
    gone[:, 100:] += 2.0
    m, c = _score(gone, ref)
    assert m["out_of_frame"] == 1.0 and not c["out_of_frame"]["pass"]
    bad = x.copy()
    bad[0, -5] = np.nan
    m, c = _score(bad, ref)
    assert 0 < m["out_of_frame"] < 1 and not m["finite"] and np.isfinite(m["speed_ratio"])
    allbad = np.full_like(x, np.nan)
    allbad[:, 0] = x[:, 0]
    m, c = _score(allbad, ref)
    assert not c["speed_ratio"]["pass"] and np.isnan(m["ftd_20"])


def test_growing_face_fails_pose_shape_and_frame(ref):
    x = _norm(np.stack([_talking(200 + i, 600) for i in range(6)]))
    grow = 0.5 + (x - 0.5) * np.linspace(1, 2.5, 600)[None, :, None, None]
    m, c = _score(grow, ref)
    assert m["logscale_p95"] > 0.6 and not c["pose_in_range"]["pass"] and not c["out_of_frame"]["pass"]


def test_band_powers_and_pose_change_known_answers():
    t = np.arange(1000) / 25
    f, p = L._welch(np.sin(2 * np.pi * 1.0 * t)[None, :, None])
    bp = L.band_powers(f, p[0])[:, 0]
    assert np.argmax(bp) == 1 and bp[1] > 0.95 * bp.sum()  # 1 Hz lies in 0.5-2 Hz
    f, p = L._welch(np.sin(2 * np.pi * 8.0 * t)[None, :, None])
    assert np.argmax(L.band_powers(f, p[0])[:, 0]) == 3
    base = synthetic_face()
    x = _pose(base, np.full(5, 0.02), np.zeros(5), np.full(5, np.log(1.2)), np.full(5, 0.1))
    ch = L.pose_change(x[None], base[None])
    assert np.allclose(ch["logscale"], np.log(1.2)) and np.allclose(ch["roll"], 0.1)
    assert np.allclose(ch["trans"], 0.02 / M.iod(base))


def test_growth_rule_and_margins():
    g = L.growth_check({1: {"ftd_20": 10.0}, 60: {"ftd_20": 12.0}})
    assert g["pass"] and g["margin"] == pytest.approx(0.05)
    assert not L.growth_check({1: {"ftd_20": 10.0}, 60: {"ftd_20": 13.0}})["pass"]
    assert not L.growth_check({1: {"ftd_20": np.nan}, 10: {"ftd_20": 1.0}})["pass"]
    ok, mg = L._inside(1.0, 0.7, 1.4)
    assert ok and mg == pytest.approx(0.3)
    ok, mg = L._inside(2.0, 0.7, 1.4)
    assert not ok and mg == pytest.approx(-0.6)


def test_too_few_pieces_names_the_fix():
    with pytest.raises(L.LongEvalError, match="--test-data"):
        L.longest_lag(_pieces(range(3)))


def _scaled_piece(seed, person, amp, t=300):
    """A real-like piece of one person whose motion about the first frame is scaled by ``amp``."""
    x = _talking(seed, t)
    x = x[:1] + amp * (x - x[:1])
    return data.Piece(f"{person}#{seed}", person, person, 0, (x * 400).astype(np.float32))


def test_band_reference_weights_people_equally_and_skips_short_pieces():
    # person a: 5 pieces of one motion, person b: 1 piece of 3x the motion (about 9x the power): the
    # reference is the mean of the two people, not of the 6 pieces.
    pa = [_scaled_piece(1, "a", 1.0) for _ in range(5)]
    pb = [_scaled_piece(1, "b", 3.0)]
    short = [data.Piece("c#0", "c", "c", 0, (_talking(2, L.NPERSEG - 1) * 400).astype(np.float32))]
    ref = L.band_reference(pa + pb + short)
    assert ref.info["band_people"] == 2 and ref.info["band_pieces"] == 6
    one_a, one_b = L.band_reference(pa[:1]), L.band_reference(pb)
    np.testing.assert_allclose(ref.shape, (one_a.shape + one_b.shape) / 2, rtol=1e-9)
    np.testing.assert_allclose(ref.pose, (one_a.pose + one_b.pose) / 2, rtol=1e-9)
    assert (one_b.shape > 5 * one_a.shape).all()  # so a per-piece mean would differ by far
    assert "b" not in L.band_reference(pa + pb, exclude_people={"b"}).people
    with pytest.raises(L.LongEvalError, match="10 s"):
        L.band_reference(short)


def test_band_spread_of_identical_people_passes_and_of_mixed_people_does_not():
    same = L.band_reference([_scaled_piece(3, f"p{i}", 1.0) for i in range(8)])
    sp = L.band_spread(same, n_splits=50)
    assert sp["pass_rate"] == 1.0
    for lo, md, hi in sp["bands"].values():
        assert lo == pytest.approx(1.0) and hi == pytest.approx(1.0)
    # half the people move 1x, half 4x (about 16x the power): only splits with two of each kind per half
    # pass, C(4,2)^2 / C(8,4) = 36/70 of them; a 3:1 split gives a ratio near (3*16+1)/(16+3) = 2.6
    mixed = L.band_reference([_scaled_piece(3, f"q{i}", 1.0 if i % 2 else 4.0) for i in range(8)])
    sm = L.band_spread(mixed, n_splits=400, seed=1)
    assert sm["pass_rate"] == pytest.approx(36 / 70, abs=0.08)
    assert sm["bands"]["shape_0.5_2"][2] > 1.4 and sm["bands"]["shape_0.5_2"][0] < 0.7
    i, t = LR.inside_spread({k: 1.0 for k in sm["bands"]}, sm)
    assert (i, t) == (8, 8)
    assert LR.inside_spread({k: 100.0 for k in sm["bands"]}, sm) == (0, 8)


def test_floor_band_metrics_never_puts_a_person_on_both_sides():
    a = [_scaled_piece(4, "a", 1.0)]
    others = [_scaled_piece(5, f"o{i}", 2.0) for i in range(3)]
    m = L.floor_band_metrics(a, a + others)           # a (1x motion) against the others only (2x)
    ra, ro = L.band_reference(a), L.band_reference(others)
    want = L.band_ratios(ra.pose, ra.shape, ro.pose, ro.shape)
    np.testing.assert_allclose([m[k] for k in L.BAND_KEYS], want, rtol=1e-12)
    assert (want < 0.7).all()                          # 2x the motion: every band well above a's
    assert L.floor_band_metrics([data.Piece("s#0", "s", "s", 0, a[0].landmarks[:100])], others) == {}


def _hand_reference(ks, n_modes=L.LEAD_MODES):
    """A BandReference whose person i has power ks[i] x a fixed base in every band and signal."""
    base = np.arange(1, 4 * (5 + n_modes) + 1, dtype=float).reshape(4, 5 + n_modes)
    raw = {f"p{i}": k * base for i, k in enumerate(ks)}
    people = {n: (r[:, :4], r[:, 4], 10.0) for n, r in raw.items()}
    return L.BandReference(np.mean([v[0] for v in people.values()], 0), np.mean([v[1] for v in people.values()], 0),
                           people, {}, raw, n_modes), base


def test_band_rule_known_quartiles():
    # people at 1..8 x a base: in units of the mean person (4.5) the quartiles are 2.75/4.5 and 6.25/4.5
    ref, base = _hand_reference(np.arange(1, 9))
    rule = L.band_rule(ref)
    assert rule.groups == ("pose", "nonrigid", "x", "y", "logscale", "roll", "mode1", "mode2", "mode3", "mode4")
    np.testing.assert_allclose(rule.q25, 2.75 / 4.5)
    np.testing.assert_allclose(rule.q75, 6.25 / 4.5)
    # streams at 3, 4, 5 and 100 x the base: the median (4.5 x) is the mean person: every cell passes
    streams = np.array([k * base for k in (3, 4, 5, 100)])
    cells = rule.judge_streams(streams)
    assert len(cells) == 40 and all(c["pass"] for c in cells.values())
    np.testing.assert_allclose([c["value"] for c in cells.values()], 1.0)
    sm = L.rule_summary(cells)
    assert sm["pass"] and sm["margin"] == pytest.approx(np.log(6.25 / 4.5))
    # 2 x the base is stiller than three quarters of the people: fails, margin log(2/2.75)
    cells = rule.judge_streams(np.array([2 * base] * 3))
    assert not any(c["pass"] for c in cells.values())
    assert L.rule_summary(cells)["margin"] == pytest.approx(np.log(2 / 2.75))
    # only the slow x band too large: one cell (and the pooled pose, the mean of 4 signals: (7+3)/4 = 2.5 x) fails
    s = 4.5 * base.copy()
    s[0, 0] *= 7
    cells = rule.judge(L.group_values(s, rule.mean_raw))
    bad = sorted(k for k, c in cells.items() if not c["pass"])
    assert bad == ["pose_0.1_0.5", "x_0.1_0.5"] and cells["pose_0.1_0.5"]["value"] == pytest.approx(2.5)
    assert L.rule_summary(cells)["margin"] == -np.inf or L.rule_summary(cells)["margin"] < 0
    # a frozen stream (zero power) fails with margin -inf
    assert L.rule_summary(rule.judge_streams(np.zeros((2, 4, 9))))["margin"] == -np.inf
    # leave one out: the stillest and the liveliest person fall outside the others' quartiles everywhere,
    # the middle people inside everywhere (others 1..3, 5..8 -> quartiles 2.5 and 6.5 x base)
    loo = L.leave_one_out(ref)
    assert loo["p0"]["inside"] == 0 and loo["p7"]["inside"] == 0 and loo["p3"]["inside"] == 40


def test_stream_band_powers_known_answer():
    # a face whose head centre sways 0.3 Hz in x by A IOD: Welch (sum of the PSD bins, 0.1 Hz apart) puts
    # A^2 / 2 / 0.1 into x's 0.1-0.5 Hz band, nothing into y or roll; a 1 Hz mouth movement lands in the
    # non-rigid 0.5-2 Hz band only
    base = synthetic_face()
    t = np.arange(1000) / 25
    iod = M.iod(base)
    a = 0.05
    x = _pose(base, a * iod * np.sin(2 * np.pi * 0.3 * t), np.zeros(1000), np.zeros(1000), np.zeros(1000))
    x[:, 55:60, 1] += 0.02 * iod * (1 + np.sin(2 * np.pi * 1.0 * t))[:, None]
    raw = L.stream_band_powers(x[None], np.array([iod]))[0]
    assert raw.shape == (4, 5) and L.signal_names(0) == ("x", "y", "logscale", "roll", "nonrigid")
    assert raw[0, 0] == pytest.approx(a * a / 2 / 0.1, rel=0.05)
    assert raw[1:, 0].sum() < 0.01 * raw[0, 0] and raw[:, 3].sum() < 1e-3 * raw[0, 0]
    assert raw[1, 4] > 0.95 * raw[:, 4].sum()


def _hetero_pieces(amps, seed0, t=600):
    return [_scaled_piece(seed0 + i, f"h{seed0}-{i}", a, t) for i, a in enumerate(amps)]


@pytest.fixture(scope="module")
def hetero():
    # 16 people whose motion spans 0.3x to 3x (0.1x to 9x the power), like real people
    frozen = M.fit_frozen(random_walk(200, 41, seed=1, iod_jitter=0.002))
    pieces = _hetero_pieces(np.geomspace(0.3, 3.0, 16), 1000)
    real = L.real_stats(pieces, frozen, L.longest_lag(pieces))
    return frozen, real, pieces


def test_band_rule_typical_person_passes_still_and_lively_fail(hetero):
    frozen, real, pieces = hetero

    def rule_of(amp):
        x = np.stack([_scaled_piece(2000 + i, "m", amp, 600).landmarks for i in range(12)]).astype(np.float64)
        x = np.stack([data.normalise(s, data.fit_norm(s[0])) for s in x])
        s = L.segment_stats(x[:, -L.SEGMENT:], x[:, 0], frozen)
        m = L.score(s, real, 1.0, {8: 100, 20: 100}, 500)
        return m, L.checks(m)["bands"]
    m, c = rule_of(np.sqrt(0.3 * 3.0))          # the typical (median) person
    assert c["pass"], {k: v for k, v in m["band_rule"].items() if not v["pass"]}
    assert m["band_rule_summary"]["people"] == 16
    m, c = rule_of(0.3)                          # as still as the stillest person: below the 25th percentile
    assert not c["pass"] and not m["band_rule"]["pose_0.1_0.5"]["pass"]
    assert m["band_rule"]["pose_0.1_0.5"]["value"] < m["band_rule"]["pose_0.1_0.5"]["q25"]
    m, c = rule_of(3.0)
    assert not c["pass"] and m["band_rule"]["nonrigid_0.5_2"]["value"] > m["band_rule"]["nonrigid_0.5_2"]["q75"]


def test_floor_row_band_rule_and_people_outside_train(hetero):
    frozen, real, pieces = hetero
    # the floor people: 5 typical people (0.7x..1.4x, 60-s pieces): their median person is typical
    floor = _hetero_pieces(np.geomspace(0.7, 1.4, 5), 3000, t=1500)
    out_people = {p.person for p in pieces[::2]} | {p.person for p in floor}
    fm = L.floor_band_metrics(floor, pieces + floor, frozen, out_people)
    assert fm["band_rule_summary"]["pass"] and fm["band_rule_summary"]["floor_people"] == 5
    assert fm["band_rule_summary"]["people"] == 16                 # the floor people are not in the reference
    assert fm["band_rule_outside_train_summary"]["people"] == 8
    # a floor of still people fails
    still = L.floor_band_metrics(_hetero_pieces([0.3] * 3, 4000), pieces, frozen)
    assert not still["band_rule_summary"]["pass"]
    # a model judged against all people and against the people outside train
    oref = L.band_reference(pieces, frozen=frozen, only_people=out_people)
    L.use_band_reference(real, L.band_reference(pieces, frozen=frozen), oref)
    x = np.stack([data.normalise(p.landmarks, data.fit_norm(p.landmarks[0])) for p in floor]).astype(np.float64)
    m = L.score(L.segment_stats(x[:, -L.SEGMENT:], x[:, 0], frozen), real, 1.0, {8: 100, 20: 100}, 500)
    assert m["band_rule_summary"]["people"] == 16 and m["band_rule_outside_train_summary"]["people"] == 8
    assert set(m["band_rule_outside_train"]) == set(m["band_rule"])


# ------------------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def real_ref():
    from conftest import SHARED_DATA

    if not (SHARED_DATA / "clips.tsv").is_file():
        pytest.skip(f"shared data not found at {SHARED_DATA} (set HEADMOTION_DATA to a folder with clips.tsv)")
    test, val = data.load_pieces(SHARED_DATA, split="test"), data.load_pieces(SHARED_DATA, split="val")
    frozen = M.FrozenTierA.load(EV.FROZEN_PATH)
    real = L.real_stats(test, frozen, L.longest_lag(test), seed=11)
    floor = L.real_stats(val, frozen, min(real.info["lag_frames"], L.longest_lag(val)), seed=12)
    # the band reference of the reports: every split's people, here without the held-back (val) people
    train = data.load_pieces(SHARED_DATA, split="train")
    bref = L.band_reference(train + test, exclude_people={p.person for p in val})
    L.use_band_reference(real, bref)
    held = [p for p in val if len(p) >= L.SEGMENT]
    x = np.stack([data.normalise(p.landmarks[:L.SEGMENT], data.fit_norm(p.landmarks[0])) for p in held]).astype(np.float64)
    return frozen, real, floor, x, bref


def test_real_held_back_clips_pass_and_jittered_fail(real_ref):
    frozen, real, floor, x, bref = real_ref
    n = len(x)
    k = min(len(floor.shape_a), len(real.shape_a), n * 100)
    rng = np.random.default_rng(0)
    ffd = M.frechet_distance(floor.shape_a[rng.choice(len(floor.shape_a), k, replace=False)],
                             real.shape_a[rng.choice(len(real.shape_a), k, replace=False)])
    sizes = {8: n * 124, 20: n * 49}
    m = L.score(L.segment_stats(x, x[:, 0], frozen), real, ffd, sizes, n * 100)
    c = L.checks(m)
    # real_val clips of >= 20 s (one person) against real_test: every rule but the band rule passes (one
    # person's slow band is 1.7x the others' mean: person-to-person spread, which the report measures)
    # (shape FD: 5 clips = 5 reference frames give an FD far above the floor of many pairs; not asserted)
    for k_ in ("out_of_frame", "pose_in_range", "speed_ratio", "residual"):
        assert c[k_]["pass"], (k_, m)
    # one held-back person's band ratios lie inside the range of the reference people's own ratios
    people = list(bref.people.values())
    per = np.array([L.band_ratios(p[0], p[1], bref.pose, bref.shape) for p in people])
    got = np.array([m[k] for k in L.BAND_KEYS])
    assert ((got >= per.min(0)) & (got <= per.max(0))).all(), (got, per.min(0), per.max(0))
    jit = x + np.random.default_rng(1).normal(0, 0.01, x.shape) * M.iod(x[:, :1])[:, :, None, None]
    mj = L.score(L.segment_stats(jit, x[:, 0], frozen), real, ffd, sizes, n * 100)
    cj = L.checks(mj)
    assert not cj["speed_ratio"]["pass"] and mj["speed_ratio"] > 1.4
    assert mj["shape_6_12.5"] > 1.4 and not cj["bands"]["pass"]


# -------------------------------------------------------------------------------------------- CLI
def test_long_cli_bad_arguments_name_the_fix(tmp_path, shared_data, capsys):
    base = ["long", "--data", str(shared_data), "--out", str(tmp_path / "o"), "--baselines", "static"]
    assert EV.main(base + ["--minutes", "0"]) == 2
    assert EV.main(base + ["--minutes", "1", "--references", "1"]) == 2
    assert EV.main(base + ["--minutes", "600", "--seeds", "2"]) == 2
    assert EV.main(base + ["--models", str(tmp_path / "missing.safetensors")]) == 2
    (tmp_path / "junk.safetensors").write_bytes(b"\x00" * 20)
    assert EV.main(base + ["--models", str(tmp_path / "junk.safetensors")]) == 2
    assert EV.main(base + ["--cli", str(tmp_path / "no-such-binary")]) == 2
    assert EV.main(base + ["--python-minutes", "0"]) == 2
    err = capsys.readouterr().err
    for s in ("--minutes", "--references", "fewer --seeds", "not found", "cannot read model weights",
              "cargo build --release -p headmotion-cli", "--python-minutes"):
        assert s in err, s


def test_long_settings_quick_and_explicit():
    ap = EV.build_parser()
    st = EV.long_settings(ap.parse_args(["long", "--quick"]))
    assert st.minutes == (1, 10) and st.references == 8 and st.seeds == 2 and st.quick
    st = EV.long_settings(ap.parse_args(["long", "--quick", "--minutes", "30", "1", "--references", "4"]))
    assert st.minutes == (1, 30) and st.references == 4
    st = EV.long_settings(ap.parse_args(["long"]))
    assert st.minutes == (1, 10, 30, 60) and st.references == 16 and st.seeds == 2


def test_long_cli_end_to_end_baselines(tmp_path, shared_data):
    out = tmp_path / "long"
    rc = EV.main(["long", "--data", str(shared_data), "--models", "--baselines", "static,procedural",
                  "--minutes", "1", "--references", "2", "--seeds", "1", "--out", str(out)])
    assert rc == 0
    import json

    js = json.loads((out / "long.json").read_text())
    assert set(js["rows"]) == {EV.REAL_FLOOR, "static", "procedural"}
    st = js["rows"]["static"]
    assert st["minutes"]["1"]["speed_ratio"] == 0 and not st["checks"]["1"]["speed_ratio"]["pass"]
    assert st["minutes"]["1"]["bound_engaged"] is None
    md = (out / "long.md").read_text()
    assert "python -m training.evaluate long" in md and "n/a" in md and "Minute 1" in md
    assert (out / "long_metrics.png").stat().st_size > 1000
    # the band rule: a static face has no power in any band, so every one of the 40 cells fails; the rule's
    # people and the people outside train are reported, and the floor row has its own verdict
    br = st["minutes"]["1"]["band_rule_summary"]
    assert br["inside"] == 0 and br["total"] == 40 and not st["checks"]["1"]["bands"]["pass"]
    assert st["minutes"]["1"]["band_rule_outside_train_summary"]["people"] < br["people"]
    assert set(js["band_rules"]) == {"all", "outside_train"} and len(js["band_rules"]["all"]["people"]) == br["people"]
    assert "band_rule_summary" in js["rows"][EV.REAL_FLOOR]["minutes"]["1"]
    assert "interquartile range" in md and "real IQR" in md


def test_long_cli_python_runs_a_crate_model_in_pytorch(tmp_path, shared_data):
    # --python: a crate model free-runs through training.models.generate (no headmotion CLI needed)
    out = tmp_path / "long"
    model = EV.ROOT / "assets" / "models" / "suhmo-rnn.safetensors"
    rc = EV.main(["long", "--python", "--models", f"rnn={model}", "--baselines", "", "--minutes", "1",
                  "--references", "2", "--seeds", "1", "--out", str(out)])
    assert rc == 0
    import json

    js = json.loads((out / "long.json").read_text())
    row = js["rows"]["rnn"]
    assert row["meta"]["runs_in"].startswith("PyTorch") and row["minutes"]["1"]["bound_engaged"] is None
    assert 0.3 < row["minutes"]["1"]["speed_ratio"] < 3 and row["minutes"]["1"]["band_rule_summary"]["total"] == 40
    assert "run in PyTorch" in (out / "long.md").read_text()
