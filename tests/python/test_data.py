"""Tests of training/data.py: normalisation, flip, derivatives, cleaning, folders, windows, extraction."""
import json
import math
import warnings

import numpy as np
import pytest

from training import data, extract


def synthetic_face(rng, t=100, cx=120.0, cy=100.0, size=80.0, speed=0.5):
    """A smooth moving face (T, 68, 2) in pixels: the mean shape of a random-ish layout plus a drift."""
    base = np.stack([np.linspace(-0.5, 0.5, 68), np.sin(np.linspace(0, 6, 68)) * 0.5], axis=-1)
    base[:, 1] = (base[:, 1] - base[:, 1].min()) / np.ptp(base[:, 1]) - 0.5   # bbox exactly 1 x 1
    tt = np.arange(t)[:, None]
    centre = np.stack([cx + speed * tt[:, 0] + 3 * np.sin(tt[:, 0] / 7), cy + 2 * np.cos(tt[:, 0] / 5)], -1)
    lm = centre[:, None, :] + size * base[None] + rng.normal(0, 0.2, (t, 68, 2))
    return lm.astype(np.float32)


def write_npz(path, lm, fps=25.0, detected=None, size=(256, 256)):
    path.parent.mkdir(parents=True, exist_ok=True)
    t = lm.shape[0]
    det = detected if detected is not None else np.where(np.isfinite(lm).all(axis=(1, 2)), 1, -1)
    np.savez(path, landmarks=lm.astype(np.float32), detected=det.astype(np.int8),
             det_score=np.ones(t, np.float32), fps=np.float64(fps), size=np.array(size, np.int64),
             repo=np.str_(""), path=np.str_(path.name), blob=np.str_(""))


# ---------------------------------------------------------------------------------------------- constants
def test_mirror_is_involution_and_regions_swap():
    m = data.MIRROR
    assert m.shape == (68,) and sorted(m.tolist()) == list(range(68))
    assert (m[m] == np.arange(68)).all()
    for a, b in [("right_eye", "left_eye"), ("right_brow", "left_brow")]:
        assert set(m[data.REGIONS[a]].tolist()) == set(data.REGIONS[b].tolist())
    for r in ("jaw", "nose_bridge", "nose_base", "outer_lips", "inner_lips"):
        assert set(m[data.REGIONS[r]].tolist()) == set(data.REGIONS[r].tolist())
    assert m[8] == 8 and m[30] == 30 and m[33] == 33 and m[0] == 16 and m[36] == 45 and m[48] == 54
    assert sum(len(v) for v in data.REGIONS.values()) == 68


# ---------------------------------------------------------------------------------------------- normalisation
def test_normalise_round_trip_and_spec_values():
    rng = np.random.default_rng(0)
    lm = synthetic_face(rng, t=30)
    p = data.fit_norm(lm[:3])
    n = data.normalise(lm, p)
    back = data.denormalise(n, p)
    assert np.abs(back - lm).max() < 1e-3
    # SPEC section 2: the observed faces are centred at 0.5 with mean size face_size
    obs = n[:3]
    centres = (obs.min(axis=1) + obs.max(axis=1)) / 2
    assert np.allclose(centres.mean(axis=0), 0.5, atol=1e-5)
    assert math.isclose(float(data.face_size_px(obs).mean()), 0.45, rel_tol=1e-5)
    assert set(p.to_dict()) == {"cx", "cy", "scale", "face_size"}
    # single reference face, (68, 2) accepted
    p1 = data.fit_norm(lm[0])
    assert math.isclose(float(data.face_size_px(data.normalise(lm[0], p1))), 0.45, rel_tol=1e-5)


def test_normalisation_is_causal():
    rng = np.random.default_rng(1)
    lm = synthetic_face(rng, t=40)
    p = data.fit_norm(lm[:5])
    other = lm.copy()
    other[5:] = rng.normal(500, 100, other[5:].shape)      # a completely different future
    assert data.fit_norm(other[:5]) == p
    assert np.array_equal(data.normalise(other, p)[:5], data.normalise(lm, p)[:5])


def test_fit_norm_rejects_bad_input():
    with pytest.raises(data.DataError):
        data.fit_norm(np.full((2, 68, 2), np.nan))
    with pytest.raises(data.DataError):
        data.fit_norm(np.zeros((1, 68, 2)))
    with pytest.raises(data.DataError):
        data.fit_norm(np.zeros((0, 68, 2)))
    with pytest.raises(data.DataError):
        data.fit_norm(np.zeros((3, 10, 2)))


# ---------------------------------------------------------------------------------------------- flip
def test_flip_twice_is_identity_and_reindexes():
    rng = np.random.default_rng(2)
    seq = rng.random((5, 68, 2)).astype(np.float32)
    f = data.flip(seq)
    assert np.allclose(data.flip(f), seq)
    # the flipped face's left eye is the original's right eye, mirrored
    re, le = data.REGIONS["right_eye"], data.REGIONS["left_eye"]
    assert np.allclose(f[:, le, 0].mean(axis=1), 1 - seq[:, re, 0].mean(axis=1))
    assert np.allclose(f[:, le, 1].mean(axis=1), seq[:, re, 1].mean(axis=1))
    # a real face (right eye image-left): after flipping the right eye is still image-left
    face = synthetic_face(rng, t=1)[0]
    face_n = data.normalise(face, data.fit_norm(face))
    face_n[36:42, 0] -= 0.1          # make sure right eye is left of the left eye
    face_n[42:48, 0] += 0.1
    ff = data.flip(face_n)
    assert ff[36:42, 0].mean() < ff[42:48, 0].mean()
    # flat layout and torch give the same
    flat = seq.reshape(5, 136)
    assert np.allclose(data.flip(flat), f.reshape(5, 136))
    torch = pytest.importorskip("torch")
    assert np.allclose(data.flip(torch.from_numpy(flat)).numpy(), f.reshape(5, 136))


# ---------------------------------------------------------------------------------------------- derivatives
def test_derivatives_numpy_equals_torch_and_definition():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(3)
    pos = rng.random((3, 7, 136)).astype(np.float32)
    vel0 = rng.random((3, 136)).astype(np.float32)
    v, a = data.derivatives(pos, vel0)
    vt, at = data.derivatives(torch.from_numpy(pos), torch.from_numpy(vel0))
    assert isinstance(vt, torch.Tensor) and isinstance(v, np.ndarray)
    assert np.allclose(vt.numpy(), v, atol=1e-7) and np.allclose(at.numpy(), a, atol=1e-7)
    assert v.shape == a.shape == pos.shape
    assert np.array_equal(v[:, 0], vel0) and np.all(a[:, 0] == 0)
    assert np.allclose(v[:, 3], pos[:, 3] - pos[:, 2]) and np.allclose(a[:, 3], v[:, 3] - v[:, 2])
    # gradients flow (the generator is trained through it)
    pt = torch.from_numpy(pos).requires_grad_()
    vt, at = data.derivatives(pt, torch.from_numpy(vel0))
    (vt.sum() + at.sum()).backward()
    assert pt.grad is not None


# ---------------------------------------------------------------------------------------------- cleaning
def test_cleaning_glitch_gap_and_discontinuity():
    rng = np.random.default_rng(4)
    lm = synthetic_face(rng, t=300)
    det = np.ones(300, np.int8)
    lm[50:52] += 60.0                  # a 2-frame detector glitch (jumps away and back)
    lm[100:103] = np.nan               # a short missing run: interpolated
    det[100:103] = -1
    lm[150:170] = np.nan               # a long missing run: split
    det[150:170] = -1
    lm[230:] += np.array([150.0, 40.0], np.float32)  # a scene cut: discontinuity, split
    lm[290:] = np.nan                  # a trailing missing run: trimmed, leaves a short piece
    det[290:] = -1
    clip = data.Clip("synth", lm, det, np.ones(300, np.float32), 25.0, (256, 256))
    pieces, rep = data.clean_clip(clip, person="p", cfg=data.CleanConfig(min_frames=46))
    assert rep.frames_glitch == 2 and rep.frames_interpolated == 5
    assert rep.splits_gap == 1 and rep.splits_discontinuity == 1
    assert rep.frames_missing == 3 + 20 + 10
    # pieces: 0..149, 170..229, 230..289 (60 frames, kept)
    assert [(p.start, len(p)) for p in pieces] == [(0, 150), (170, 60), (230, 60)]
    assert all(np.isfinite(p.landmarks).all() for p in pieces)
    # the glitch was replaced by the interpolation of its neighbours (no 60 px jump left)
    fixed = pieces[0].landmarks
    assert np.abs(fixed[50] - (lm[49] + lm[52]) / 2).max() < 2.0
    # a higher min_frames drops the short pieces and says so
    pieces, rep = data.clean_clip(clip, cfg=data.CleanConfig(min_frames=61))
    assert len(pieces) == 1 and rep.pieces_dropped == 2 and rep.frames_dropped_short == 120
    assert any("dropped" in d for d in rep.dropped)


def test_cleaning_resamples_to_25fps():
    rng = np.random.default_rng(5)
    lm = synthetic_face(rng, t=120, speed=1.0)          # 4 s at 30 fps
    clip = data.Clip("c30", lm, np.ones(120, np.int8), np.ones(120, np.float32), 30.0, (256, 256))
    (piece,), rep = data.clean_clip(clip)
    assert len(piece) == 100 and piece.start == 0       # 0 .. 119/30 s -> 0 .. 99/25 s
    # frame k of the piece is at t = k/25 s = source index 1.2 k
    k = 10
    src = 1.2 * k
    expect = lm[12] + (src - 12) * (lm[13] - lm[12])
    assert np.abs(piece.landmarks[k] - expect).max() < 1e-3


# ---------------------------------------------------------------------------------------------- folders
def test_load_pieces_on_folder_without_tsv(tmp_path):
    rng = np.random.default_rng(6)
    write_npz(tmp_path / "alice.mp4.npz", synthetic_face(rng, t=80))
    write_npz(tmp_path / "sub" / "bob.npz", synthetic_face(rng, t=120, cx=60), fps=30.0)
    write_npz(tmp_path / "tiny.npz", synthetic_face(rng, t=20))      # too short: dropped
    (tmp_path / "broken.npz").write_bytes(b"not an npz")
    rep = data.CleanReport()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        pieces = data.load_pieces(tmp_path, report=rep)
    assert any("broken" in str(x.message) for x in w)
    assert sorted((p.person, len(p)) for p in pieces) == [("alice", 80), ("bob", 100)]
    assert {p.clip for p in pieces} == {"alice.mp4", "sub/bob"}
    assert rep.pieces_dropped == 1
    # splits work for any folder: disjoint by person, all persons covered
    got = {s: {p.person for p in data.load_pieces(tmp_path, split=s)} for s in data.SPLIT_NAMES}
    assert set().union(*got.values()) == {"alice", "bob"}
    assert sum(len(v) for v in got.values()) == 2


def test_load_pieces_errors(tmp_path):
    with pytest.raises(data.DataError, match="does not exist"):
        data.load_pieces(tmp_path / "nope")
    with pytest.raises(data.DataError, match="no clips"):
        data.load_pieces(tmp_path)
    with pytest.raises(data.DataError, match="split"):
        data.load_pieces(tmp_path, split="training")
    bad = tmp_path / "bad.npz"
    np.savez(bad, landmarks=np.zeros((5, 10, 2), np.float32), fps=np.float64(25))
    with pytest.raises(data.DataError, match="68"):
        data.load_clip(bad)
    np.savez(bad, landmarks=np.zeros((5, 68, 2), np.float32), fps=np.float64(0))
    with pytest.raises(data.DataError, match="fps"):
        data.load_clip(bad)


def test_splits_deterministic_and_disjoint(tmp_path):
    entries = [data.ClipEntry(f"c{i}", tmp_path / f"c{i}.npz", f"p{i % 23}", 10.0 + i) for i in range(60)]
    a = data.make_splits(entries)
    b = data.make_splits(list(reversed(entries)))
    assert a == b
    ps = [set(a["persons"][s]) for s in data.SPLIT_NAMES]
    assert not (ps[0] & ps[1]) and not (ps[0] & ps[2]) and not (ps[1] & ps[2])
    total = sum(a["seconds"].values())
    for s, f in data.SPLIT_FRACTIONS.items():
        assert abs(a["seconds"][s] / total - f) < 0.05


def test_extend_splits_keeps_every_assignment_and_adds_to_train(tmp_path):
    old = [data.ClipEntry(f"c{i}", tmp_path / f"c{i}.npz", f"p{i % 23}", 10.0 + i) for i in range(60)]
    sp = data.make_splits(old)
    new = [data.ClipEntry(f"n{i}", tmp_path / f"n{i}.npz", f"q{i}", 40.0) for i in range(3)]
    ext = data.extend_splits(sp, old + new)
    for s in data.SPLIT_NAMES:
        assert set(sp["persons"][s]) <= set(ext["persons"][s])
    assert set(ext["persons"]["train"]) - set(sp["persons"]["train"]) == {"q0", "q1", "q2"}
    assert ext["seconds"]["train"] == pytest.approx(sp["seconds"]["train"] + 120.0)
    assert ext["seconds"]["val"] == sp["seconds"]["val"] and {"n0", "n1", "n2"} <= set(ext["clips"]["train"])
    assert ext["added"][0]["persons"] == ["q0", "q1", "q2"]
    assert data.extend_splits(ext, old + new)["persons"] == ext["persons"]   # idempotent


def test_data_folders_default_both_explicit_one_and_lists(tmp_path, monkeypatch):
    a, b = tmp_path / "a", tmp_path / "b"
    for d, clips in ((a, ["x", "y"]), (b, ["z"])):
        d.mkdir()
        (d / "clips.tsv").write_text("clip\tperson\tsec\n" + "".join(f"{c}\tP{c}\t10\n" for c in clips))
    monkeypatch.setattr(data, "DEFAULT_DATA_DIR", a)
    monkeypatch.setattr(data, "DEFAULT_LONG_DIR", b)
    assert data.data_folders(None) == [a, b] and data.data_folders("") == [a, b]
    assert data.data_folders(str(a)) == [a] and data.data_folders(f"{a}:{b}") == [a, b]
    assert [e.clip for e in data.list_clips()] == ["x", "y", "z"]
    assert [e.clip for e in data.list_clips(a)] == ["x", "y"]
    monkeypatch.setattr(data, "DEFAULT_LONG_DIR", tmp_path / "missing")
    assert data.data_folders(None) == [a]
    with pytest.raises(data.DataError, match="two data folders"):
        data.list_clips([a, a])


def test_committed_split_file_matches_shared_data(shared_data_both):
    """The committed split, pinned over both folders: the people of ../shared/data keep the assignment a
    fresh make_splits of that folder gives (the one the shipped models were trained and tested on); the
    people of ../shared/data-long are all in train; every person is in exactly one split."""
    old_dir, long_dir = shared_data_both
    sp = json.loads(data.SPLITS_FILE.read_text())
    old = data.list_clips(old_dir)
    fresh = data.make_splits(old)
    long_people = {e.person for e in data.list_clips(long_dir)}
    assert len(long_people) == 6
    for s in data.SPLIT_NAMES:
        mine = set(sp["persons"][s]) - (long_people if s == "train" else set())
        assert mine == set(fresh["persons"][s]), f"{s}: an existing assignment moved"
    assert long_people <= set(sp["persons"]["train"])
    people = [set(v) for v in sp["persons"].values()]
    assert sum(map(len, people)) == len(set().union(*people))       # nobody in two splits
    both = data.list_clips(None)
    assert set().union(*people) == {e.person for e in both}
    secs = {s: sum(e.seconds for e in both if e.person in sp["persons"][s]) for s in data.SPLIT_NAMES}
    for s in data.SPLIT_NAMES:
        assert sp["seconds"][s] == pytest.approx(secs[s], abs=0.05)
    # the old folder's own fractions are what make_splits aimed at
    total = sum(fresh["seconds"].values())
    for s, f in data.SPLIT_FRACTIONS.items():
        assert abs(fresh["seconds"][s] / total - f) < 0.03


def test_load_pieces_shared(shared_data_both):
    old_dir, long_dir = shared_data_both
    rep = data.CleanReport()
    allp = data.load_pieces(None, report=rep)                       # the default: both folders
    assert rep.clips == 138 + 6 and len(allp) > 100
    assert rep.seconds_kept > 0.95 * rep.seconds_in
    assert len(data.load_pieces(old_dir)) < len(allp)               # an explicit folder is that folder alone
    per = {s: data.load_pieces(None, split=s) for s in data.SPLIT_NAMES}
    people = [{p.person for p in v} for v in per.values()]
    assert not (people[0] & people[1]) and not (people[0] & people[2]) and not (people[1] & people[2])
    assert sum(len(v) for v in per.values()) == len(allp)
    long_people = {e.person for e in data.list_clips(long_dir)}
    assert long_people <= people[0]                                  # the long clips' people train
    long_pieces = [p for p in per["train"] if p.person in long_people]
    assert max(len(p) for p in long_pieces) >= 55 * data.FPS        # two of them are over 55 s
    # val and test are what they were before the long clips came
    for s in ("val", "test"):
        assert [p.name for p in per[s]] == [p.name for p in data.load_pieces(old_dir, split=s)]
    for p in allp:
        assert len(p) >= 46 and np.isfinite(p.landmarks).all() and p.landmarks.dtype == np.float32


# ---------------------------------------------------------------------------------------------- windows
def synthetic_pieces(rng, n=4):
    return [data.Piece(f"s{i}#0", f"p{i}", f"s{i}", 0, synthetic_face(rng, t=90 + 10 * i, cx=100 + 20 * i))
            for i in range(n)]


def test_sampler_shapes_determinism_offsets_and_bounds():
    rng = np.random.default_rng(7)
    pieces = synthetic_pieces(rng)
    s1 = data.WindowSampler(pieces, horizon=40, seed=3)
    s2 = data.WindowSampler(pieces, horizon=40, seed=3)
    ks = set()
    for _ in range(30):
        b1, b2 = s1.sample(8), s2.sample(8)
        k = b1["observed"]
        ks.add(k)
        assert 1 <= k <= 5
        assert b1["pos"].shape == (16, k + 40, 136) and b1["vel0"].shape == (16, 136)
        assert b1["pos"].dtype == np.float32 and b1["vel0"].dtype == np.float32
        for key in ("pos", "vel0"):
            assert np.array_equal(b1[key], b2[key])
        assert (b1["offset"] >= 1).all()
        assert b1["pos"].min() >= 0.0 and b1["pos"].max() <= 0.99
    assert ks == {1, 2, 3, 4, 5}
    assert not np.array_equal(data.WindowSampler(pieces, seed=4).sample(8)["pos"], s1.sample(8)["pos"])
    b = s1.sample(2, observed=2)
    assert b["observed"] == 2 and b["pos"].shape == (4, 42, 136)


def test_sampler_without_augmentation_is_causal_normalisation_of_real_frames():
    rng = np.random.default_rng(8)
    pieces = synthetic_pieces(rng)
    s = data.WindowSampler(pieces, horizon=10, augment=False, seed=0)
    b = s.sample(3, observed=3)
    for r in range(6):
        lm = pieces[b["piece"][r]].landmarks
        o = b["offset"][r]
        p = data.fit_norm(lm[o:o + 3])
        assert np.allclose(b["pos"][r], data.normalise(lm[o:o + 13], p).reshape(13, 136), atol=1e-6)
        assert np.allclose(b["vel0"][r], (data.normalise(lm[o], p) - data.normalise(lm[o - 1], p)).ravel(),
                           atol=1e-6)
        # velocity from derivatives of the window matches the raw differences
        v, _ = data.derivatives(b["pos"][r], b["vel0"][r])
        assert np.allclose(v[1:], np.diff(b["pos"][r], axis=0))


def test_augment_keeps_vel0_consistent_and_flips():
    rng = np.random.default_rng(9)
    pieces = synthetic_pieces(rng)
    s = data.WindowSampler(pieces, horizon=10, seed=1)
    flipped_seen = False
    for _ in range(10):
        b = s.sample(4)
        pos = b["pos"].reshape(8, -1, 68, 2)
        # synthetic faces have point 0 above point 16 (y down); the re-indexed mirror swaps them
        flipped_seen |= bool((pos[:, 0, 0, 1] > pos[:, 0, 16, 1]).any())
        assert (pos[:, 0, 0, 0] < pos[:, 0, 16, 0]).all()     # re-indexing keeps jaw 0 image-left
        for r in range(8):
            lm = pieces[b["piece"][r]].landmarks
            o, k = b["offset"][r], b["observed"]
            # the augmentation is affine per sequence: vel0 scales like the frame differences
            raw = data.normalise(lm[o - 1:o + 2], data.fit_norm(lm[o:o + k]))
            d_raw = np.linalg.norm(raw[1] - raw[0]) / np.linalg.norm(raw[2] - raw[1])
            d_aug = np.linalg.norm(b["vel0"][r]) / np.linalg.norm(b["pos"][r, 1] - b["pos"][r, 0])
            assert math.isclose(d_raw, d_aug, rel_tol=1e-3)
    assert flipped_seen


def test_augment_rescale_range():
    rng = np.random.default_rng(10)
    face = synthetic_face(rng, t=5)
    seq = data.normalise(face, data.fit_norm(face))
    sizes = [float(data.face_size_px(data.augment(seq, rng, flip_prob=0.0, translate=False)).mean())
             for _ in range(200)]
    base = float(data.face_size_px(seq).mean())
    assert 0.7 * base - 1e-5 <= min(sizes) and max(sizes) <= base + 1e-5
    assert max(sizes) - min(sizes) > 0.2 * base


def test_sampler_errors():
    rng = np.random.default_rng(11)
    pieces = synthetic_pieces(rng)
    with pytest.raises(data.DataError, match="frames"):
        data.WindowSampler(pieces, horizon=500)
    s = data.WindowSampler(pieces, horizon=10)
    with pytest.raises(data.DataError):
        s.sample(0)
    with pytest.raises(data.DataError):
        s.sample(2, observed=9)


def test_eval_windows_deterministic():
    rng = np.random.default_rng(12)
    pieces = synthetic_pieces(rng)
    w1, v1 = data.eval_windows(pieces, 40, 10, seed=5)
    w2, v2 = data.eval_windows(pieces, 40, 10, seed=5)
    assert w1.shape == (10, 40, 68, 2) and v1.shape == (10, 136)
    assert np.array_equal(w1, w2) and np.array_equal(v1, v2)
    size0 = data.face_size_px(w1[:, 0])
    assert np.allclose(size0, 0.45, atol=1e-5)
    centre0 = (w1[:, 0].min(axis=1) + w1[:, 0].max(axis=1)) / 2
    assert np.allclose(centre0, 0.5, atol=1e-5)
    with pytest.raises(data.DataError):
        data.eval_windows(pieces, 1000, 3)


# ---------------------------------------------------------------------------------------------- extraction
# Two short shared clips with faces large enough that dlib's integer landmarks resolve 1% of the IOD.
EXTRACT_CLIPS = ["tencent-ailab+V-Express/scripts/prepare_dataset/RD_Radio10_0_clip_0.mp4",   # 61 frames
                 "KwaiVGI+LivePortrait/assets/examples/driving/d0.mp4"]                         # 78 frames


def iod(lm):
    return np.linalg.norm(lm[..., 36:42, :].mean(-2) - lm[..., 42:48, :].mean(-2), axis=-1)


def test_extraction_matches_shared_reference(shared_data, tmp_path):
    pytest.importorskip("dlib")
    pytest.importorskip("av")
    # the reference was made at each clip's own frame rate: compare like with like (fps=0)
    cfg = extract.ExtractConfig(fps=0)
    rep = extract.extract_folder(shared_data / "videos", tmp_path, cfg, videos=EXTRACT_CLIPS, progress=False)
    assert rep.written == EXTRACT_CLIPS and not rep.failed
    errs = []
    for c in EXTRACT_CLIPS:
        got = data.load_clip(tmp_path / (c + ".npz"))
        ref = data.load_clip(shared_data / "landmarks" / (c + ".npz"))
        assert got.landmarks.shape == ref.landmarks.shape
        assert math.isclose(got.fps, ref.fps, rel_tol=1e-6) and got.size == ref.size
        assert got.blob == ref.blob                 # git blob id of the video
        assert np.array_equal(got.detected, ref.detected)
        err = np.linalg.norm(got.landmarks - ref.landmarks, axis=-1).mean(-1) / iod(ref.landmarks)
        errs.append(float(np.nanmean(err)))
    print("mean error / IOD per clip:", errs)
    assert max(errs) < 0.01


def test_extraction_resamples_and_flags_bad_videos(shared_data, tmp_path):
    pytest.importorskip("dlib")
    pytest.importorskip("av")
    vids = tmp_path / "videos"
    vids.mkdir()
    (vids / "broken.mp4").write_bytes(b"\x00" * 1000)      # unreadable: flagged, never aborts
    src = shared_data / "videos" / EXTRACT_CLIPS[0]         # 29.97 fps, 61 frames (2.035 s)
    (vids / "radio.mp4").write_bytes(src.read_bytes())
    rep = extract.extract_folder(vids, tmp_path / "out", extract.ExtractConfig(fps=25), progress=False)
    assert "broken.mp4" in rep.failed and rep.written == ["radio.mp4"]
    assert json.loads((tmp_path / "out" / "extract_report.json").read_text())["failed"]
    clip = data.load_clip(tmp_path / "out" / "radio.mp4.npz")
    assert clip.fps == 25.0 and abs(clip.landmarks.shape[0] - 51) <= 1
    assert (clip.detected[::4] == 1).all()
    # the resampled clip loads like any folder of npz
    pieces = data.load_pieces(tmp_path / "out")
    assert len(pieces) == 1 and pieces[0].person == "radio"


def test_stats_report_on_synthetic_folder(tmp_path):
    rng = np.random.default_rng(13)
    for i in range(6):
        write_npz(tmp_path / "in" / f"person{i}.npz", synthetic_face(rng, t=60 + 10 * i))
    res = data.write_stats(tmp_path / "in", tmp_path / "out")
    assert res["splits"]["all"]["people"] == 6 and res["splits"]["all"]["frames"] == sum(60 + 10 * i for i in range(6))
    assert sum(res["splits"][s]["people"] for s in data.SPLIT_NAMES) == 6
    for name in ("stats.md", "stats.json", "hist_speed.png", "hist_roll.png", "hist_yaw.png", "hist_pitch.png"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    assert json.loads((tmp_path / "out" / "stats.json").read_text())["splits"]["all"]["speed"]["p50"] > 0


def test_extraction_picks_faces_by_size_or_id(shared_data, tmp_path):
    """Two faces side by side (a big one left, a small one right): largest / id 0 -> left, id 1 -> right."""
    pytest.importorskip("dlib")
    av = pytest.importorskip("av")
    from PIL import Image

    def frames(c, n=12):
        with av.open(str(shared_data / "videos" / c)) as f:
            return [fr.to_ndarray(format="rgb24") for _, fr in zip(range(n), f.decode(video=0))]

    big, small = frames(EXTRACT_CLIPS[0]), frames(EXTRACT_CLIPS[1])
    path = tmp_path / "two.mp4"
    try:
        out = av.open(str(path), "w")
        st = out.add_stream("mpeg4", rate=25)
    except Exception as e:  # pragma: no cover - encoder missing from this ffmpeg build
        pytest.skip(f"no mpeg4 encoder: {e}")
    st.width, st.height, st.pix_fmt, st.bit_rate = 768, 512, "yuv420p", 4_000_000
    for a, b in zip(big, small):
        canvas = np.zeros((512, 768, 3), np.uint8)
        canvas[:, :512] = a
        canvas[128:384, 512:] = np.asarray(Image.fromarray(b).resize((256, 256)))
        for p in st.encode(av.VideoFrame.from_ndarray(canvas, format="rgb24")):
            out.mux(p)
    for p in st.encode():
        out.mux(p)
    out.close()
    xs = {}
    for face in ("largest", "0", "1"):
        r = extract.extract_video(path, extract.ExtractConfig(face=face, detect_width=640))
        assert (r["detected"] >= 1).all()
        xs[face] = float(r["landmarks"][..., 0].mean())
    assert xs["largest"] == xs["0"] and xs["0"] < 512 < xs["1"]
    with pytest.raises(data.DataError, match="face"):
        extract.extract_video(path, extract.ExtractConfig(face="left"))
