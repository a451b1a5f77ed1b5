"""The evaluation CLI, the disturbance ladder and the Tier B encoder (training/evaluate.py, training/encoder.py)."""
import json

import numpy as np
import pytest

from training import encoder as E
from training import evaluate as EV
from training import ladder as LD
from training import metrics as M
from training import tier_c

from test_metrics import faces, random_walk


def test_disturb_level_zero_is_identity_and_levels_act():
    x = random_walk(6, 40, seed=0)
    rng = np.random.default_rng(0)
    for kind, lv in (("amplitude_shrink", 1.0), ("smoothing_sigma", 0.0), ("noise_iod", 0.0), ("shuffle_block", 40)):
        assert np.allclose(LD.disturb(x, kind, lv, rng), x), kind
    shrunk = LD.disturb(x, "amplitude_shrink", 0.0, rng)
    assert np.allclose(shrunk, x[:, :1].repeat(40, 1))
    sh = LD.disturb(x, "shuffle_block", 1, rng)
    assert np.allclose(np.sort(sh[..., 0], axis=1), np.sort(x[..., 0], axis=1))  # a permutation of frames
    assert not np.allclose(sh, x)
    sm = LD.disturb(x, "smoothing_sigma", 4.0, rng)
    assert np.abs(np.diff(sm, axis=1)).mean() < np.abs(np.diff(x, axis=1)).mean()
    with pytest.raises(EV.EvaluateError):
        LD.disturb(x, "nope", 1, rng)


def test_badness():
    assert LD.badness("ftd_8", 3.0, {}) == 3.0
    assert LD.badness("speed_ratio", 2.0, {}) == pytest.approx(np.log(2))
    assert LD.badness("speed_ratio", 0.5, {}) == pytest.approx(np.log(2))
    assert LD.badness("roll_kurtosis", 5.0, {"roll_kurtosis": {"mean": 12.0}}) == 7.0
    assert LD.badness("ftd_8", float("nan"), {}) == float("inf")


def test_corruptions_keep_shape_and_change_motion():
    x = random_walk(4, 40, seed=1, step=0.004, iod_jitter=0.002)  # rigid walk + expression noise
    long = random_walk(4, 80, seed=2, step=0.004)
    rng = np.random.default_rng(0)
    for k in E.CORRUPTIONS:
        y = E.corrupt(x, k, rng, long)
        assert y.shape == x.shape and np.isfinite(y).all(), k
        assert not np.allclose(y, x), k
    rig = E.corrupt(x, "rigid_only", rng)
    _, _, _, ys = M.rigid_canonical(rig)
    assert np.allclose(ys, ys[:, :1])  # the canonical shape no longer changes


def test_encoder_shapes_and_params():
    enc = E.MotionEncoder()
    n = sum(p.numel() for p in enc.parameters())
    assert 100_000 < n < 300_000
    import torch

    assert enc(torch.zeros(3, 40, 40)).shape == (3, 64)


def test_frozen_encoder_loads_with_sha_and_rejects_mismatch(tmp_path):
    if not E.ENCODER_PATH.is_file():
        pytest.skip("motion encoder not trained yet (python -m training.encoder train)")
    enc = E.load_frozen()
    assert enc.sha256 == M.sha256_file(E.ENCODER_PATH)
    emb = enc.embed(random_walk(5, 40, seed=3))
    assert emb.shape == (5, 64) and np.isfinite(emb).all()
    bad = random_walk(2, 40, seed=3)
    bad[0, 5] = np.nan
    assert np.isnan(enc.embed(bad)[0]).all() and np.isfinite(enc.embed(bad)[1]).all()
    with pytest.raises(E.EncoderError):
        enc.embed(random_walk(2, 30))
    other = tmp_path / "frozen.npz"
    M.fit_frozen(random_walk(200, 41, seed=4)).save(other)
    with pytest.raises(E.EncoderError, match="retrain"):
        E.load_frozen(frozen_path=other)
    (tmp_path / "junk.safetensors").write_bytes(b"junk")
    with pytest.raises(E.EncoderError):
        E.load_frozen(tmp_path / "junk.safetensors")


def _write_npz_folder(folder, n_clips=4, frames=160):
    """Clips in the shared npz format (pixel coordinates, 25 fps) from moving synthetic faces."""
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n_clips):
        seq = random_walk(1, frames, seed=10 + i, step=0.003)[0] * 256
        np.savez(folder / f"person{i}.mp4.npz", landmarks=seq.astype(np.float32),
                 detected=np.ones(frames, np.int8), det_score=np.ones(frames, np.float32), fps=np.float64(25.0),
                 size=np.array([256, 256]), repo=np.array("synthetic"), path=np.array(f"person{i}.mp4"),
                 blob=np.array("0" * 40))
    return folder


def _tiny_model(tmp_path):
    # the project's own modules must import: an ImportError fails the test (issue 17), it is no skip
    import torch

    from training import export, models

    torch.manual_seed(0)
    gen = models.build_generator(models.GenConfig(kind="suhmo-rnn", hidden=16, mlp=16))
    with torch.no_grad():
        for p in gen.parameters():
            p.mul_(0.1)  # small velocities so the untrained model moves a little instead of exploding
    path = tmp_path / "tiny.safetensors"
    export.save(gen, path, ablation="none")
    return path


def test_cli_end_to_end_on_npz_folder(tmp_path, shared_data):
    test_dir = _write_npz_folder(tmp_path / "test_npz")
    model = _tiny_model(tmp_path)
    out = tmp_path / "rep"
    rc = EV.main(["--quick", "--no-encoder", "--data", str(shared_data), "--test-data", str(test_dir),
                  "--models", f"tiny={model}", "--frames", "40", "--n", "60", "--replicates", "2",
                  "--drift-refs", "3", "--drift-frames", "300", "--out", str(out)])
    assert rc == 0
    js = json.loads((out / "report.json").read_text())
    rows = js["rows"]
    assert set(rows) >= {EV.REAL_FLOOR, "static", "procedural", "procedural+mouth", "procedural+mouth+jitter", "tiny"}
    st = rows["static"]["frames"]["40"]
    assert st["speed_ratio"]["mean"] == 0.0 and st["frac_static"]["mean"] == 1.0
    assert st["fld_frame"]["n"] == 2 and np.isfinite(st["fld_frame"]["ci95"])
    assert rows["static"]["apd"]["mean"] == 0.0
    assert rows["procedural"]["apd"]["mean"] > 0
    assert js["meta"]["frozen_sha256"] == M.sha256_file(EV.FROZEN_PATH)
    md = (out / "report.md").read_text()
    assert "Table 1" in md and "Table 2" in md and "± " in md and js["meta"]["frozen_sha256"] in md
    for png in ("head_speed_hist.png", "spectra.png", "frames_strip.png"):
        assert (out / png).stat().st_size > 1000


def test_cli_bad_arguments_fail_cleanly(tmp_path, capsys):
    # needs no shared data (issue 17): a synthetic npz folder stands in
    data_dir = _write_npz_folder(tmp_path / "data")
    base = ["--no-encoder", "--data", str(data_dir), "--out", str(tmp_path / "o")]
    assert EV.main(base + ["--models", str(tmp_path / "missing.safetensors")]) == 2
    (tmp_path / "junk.safetensors").write_bytes(b"\x00" * 20)
    assert EV.main(base + ["--models", str(tmp_path / "junk.safetensors")]) == 2
    assert EV.main(base + ["--frames", "3"]) == 2
    assert EV.main(base + ["--baselines", "static,bogus"]) == 2
    assert EV.main(base + ["--replicates", "0"]) == 2
    err = capsys.readouterr().err
    assert "not found" in err and "bogus" in err and "--frames" in err


def test_ladder_small_subset_rises(shared_data):
    """The trust test on real data: key metrics rise with each disturbance (small N, one replicate)."""
    real = EV.load_real(str(shared_data), None)
    frozen = M.FrozenTierA.load(EV.FROZEN_PATH)
    metrics = ("ftd_8", "ftd_20", "fvmd_lm", "speed_ratio", "spectrum_lsd_db", "accel_ratio")
    lad = EV.ladder(real, frozen, None, n=100, replicates=1, log=lambda s: None,
                    kinds=("amplitude_shrink", "noise_iod", "shuffle_block"), metrics=metrics)
    for kind in ("amplitude_shrink", "noise_iod"):
        for m in ("ftd_8", "fvmd_lm", "speed_ratio", "accel_ratio"):
            assert lad[kind]["rises"][m], (kind, m, lad[kind]["values"][m])
    assert lad["noise_iod"]["monotone"]["accel_ratio"] and lad["amplitude_shrink"]["monotone"]["speed_ratio"]
    v = lad["shuffle_block"]["values"]
    assert v["ftd_8"][-1] > 3 * v["ftd_8"][0] and v["accel_ratio"][-1] > v["accel_ratio"][0]


def test_rasterise_one_pixel_per_point_by_region():
    f = faces(1, seed=0, jitter=0.0)[0]
    img = tier_c.rasterise(f[None, None])
    assert img.shape == (1, 1, 3, 224, 224)
    px = np.floor(f * 224).astype(int)
    for ch, idx in ((0, range(0, 17)), (1, range(17, 48)), (2, range(48, 68))):
        assert img[0, 0, ch].sum() == len({tuple(px[i]) for i in idx})
        for i in idx:
            assert img[0, 0, ch, px[i, 1], px[i, 0]] == 1.0
    out = f.copy()
    out[0] = [1.5, -0.2]  # outside the frame: dropped, not wrapped
    assert tier_c.rasterise(out[None, None])[0, 0, 0].sum() == img[0, 0, 0].sum() - 1
    nan = f.copy()
    nan[5] = np.nan
    assert np.isfinite(tier_c.rasterise(nan[None, None])).all()


def test_tier_c_flag_without_package_names_the_fix(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(tier_c, "inception_path", lambda: None)
    data_dir = _write_npz_folder(tmp_path / "data")
    rc = EV.main(["--no-encoder", "--tier-c", "--data", str(data_dir), "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "requirements-tierc.txt" in capsys.readouterr().err


def test_model_spec_options_parse_and_name_the_fix():
    from training import evaluate as E
    assert E.split_options("a=b.safetensors@slow=0,prefill=16") == ("a=b.safetensors", {"slow": 0.0, "prefill": 16})
    assert E.split_options("a=b.safetensors") == ("a=b.safetensors", {})
    with pytest.raises(E.EvaluateError, match="keys slow, latent, prefill, mode_origin"):
        E.split_options("a=b.safetensors@speed=2")
    with pytest.raises(E.EvaluateError, match="not a int"):
        E.split_options("a=b.safetensors@prefill=x")
