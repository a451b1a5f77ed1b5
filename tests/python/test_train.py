"""Training: losses, one step of every kind x variant x ablation, NaN survival, resume, the CLI.

Synthetic pieces (a 68-point face moving smoothly) stand in for the data where the test is about the
training machinery; the shared-data test skips when ``../shared/data`` is absent.
"""
import json
import math

import numpy as np
import pytest
import torch

from training import data, losses, models, train


def synth_landmarks(seed: int, frames: int = 160) -> np.ndarray:
    """(frames, 68, 2) pixels: a face-like ring of points with smooth rotation, scale, translation and
    mouth motion (sums of sinusoids with random phases)."""
    rng = np.random.default_rng(seed)
    ang = np.linspace(0, 2 * np.pi, 68, endpoint=False)
    base = np.stack([np.cos(ang) * (80 + 10 * np.sin(3 * ang)), np.sin(ang) * 100], -1)
    t = np.arange(frames) / 25.0
    ph = rng.uniform(0, 2 * np.pi, 5)
    out = np.empty((frames, 68, 2), np.float32)
    for k in range(frames):
        th = 0.1 * np.sin(1.3 * t[k] + ph[0])
        s = 1 + 0.05 * np.sin(0.7 * t[k] + ph[1])
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        p = (base @ rot.T) * s + [320 + 20 * np.sin(0.9 * t[k] + ph[2]), 240 + 10 * np.sin(1.7 * t[k] + ph[3])]
        p[48:68, 1] += 5 * np.sin(4 * t[k] + ph[4]) * (np.arange(20) % 2)
        out[k] = p
    return out


@pytest.fixture(scope="module")
def pieces():
    return [data.Piece(name=f"p{i}#0", person=f"p{i}", clip=f"p{i}", start=0, landmarks=synth_landmarks(i))
            for i in range(4)]


def tiny(tmp_path, **kw) -> train.TrainConfig:
    base = dict(preset="tiny", batch_pairs=3, val_n=16, val_frames=12, out=str(tmp_path / "run"),
                progress=False, val_every=1000, log_every=1)
    base.update(kw)
    return train.TrainConfig(**base)


def params(module, buffers=False):
    """Parameters (and, with ``buffers``, the spectral-norm power-iteration vectors too) by name."""
    items = module.state_dict().items() if buffers else module.named_parameters()
    return {k: v.detach().clone() for k, v in items}


def same(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


# ---------------------------------------------------------------------------------------------- losses
def test_hinge_losses_formulas():
    real = torch.tensor([2.0, 0.5, -1.0])
    fake = torch.tensor([-2.0, 0.0, 1.0])
    # mean(relu(1 - real)) = (0 + 0.5 + 2) / 3; mean(relu(1 + fake)) = (0 + 1 + 2) / 3
    assert losses.hinge_d(real, fake).item() == pytest.approx(2.5 / 3 + 1.0)
    assert losses.hinge_g(fake).item() == pytest.approx(1.0 / 3)


def test_generator_loss_weights_and_l2_has_no_adversarial():
    torch.manual_seed(0)
    real = torch.rand(4, 6, 136)
    out = {"pos": real + 0.1, "recon": real[:, 1:3] + 0.2}
    lc = losses.LossConfig(variant="l2")
    loss, parts = losses.generator_loss(out, real, torch.zeros(4, 136), 3, None, lc)
    # 0.01 * 0.1^2 + 0.001 * 0.2^2
    assert loss.item() == pytest.approx(0.01 * 0.01 + 0.001 * 0.04, rel=1e-4)
    assert "adv" not in parts and parts["mse"] == pytest.approx(0.01, rel=1e-4)
    # K = 1: no reconstruction term
    _, parts = losses.generator_loss({"pos": real, "recon": real[:, :0]}, real, torch.zeros(4, 136), 1, None, lc)
    assert parts["recon"] == 0.0 and parts["mse"] == 0.0


def test_loss_config_switches():
    assert losses.LossConfig("gan").joint and not losses.LossConfig("gan").single_scale
    assert not losses.LossConfig("gan", "no-joint-d").joint
    assert losses.LossConfig("delta", "no-window-d").single_scale
    assert not losses.LossConfig("gan", "no-pair-g").pair_mixing
    assert not losses.LossConfig("l2").adversarial
    assert losses.parse_ablation("no-pair-g, no-joint-d") == ("no-joint-d", "no-pair-g")
    with pytest.raises(losses.LossConfigError, match="unknown ablation"):
        losses.parse_ablation("no-frame-d")
    with pytest.raises(losses.LossConfigError, match="no discriminator"):
        losses.LossConfig("l2", "no-joint-d")
    with pytest.raises(losses.LossConfigError, match="unknown variant"):
        losses.LossConfig("wgan")


# ---------------------------------------------------------------------------------------------- one step of every switch
COMBOS = [(k, v, a) for k in models.KINDS for v in losses.VARIANTS for a in ("none",) + losses.ABLATIONS
          if not (v == "l2" and a in losses.D_ABLATIONS)]


@pytest.mark.parametrize("kind,variant,ablation", COMBOS)
def test_one_step_every_switch_is_finite_and_updates(tmp_path, pieces, kind, variant, ablation):
    tr = train.Trainer(tiny(tmp_path, kind=kind, variant=variant, ablation=ablation), pieces, validate=False)
    assert tr.gen_cfg.pair_mixing == (ablation != "no-pair-g")
    assert tr.gen_cfg.output == ("delta" if variant == "delta" else "velocity")
    if variant == "l2":
        assert tr.ds is None
    else:
        assert (tr.ds.joint is None) == (ablation == "no-joint-d")
        assert tr.ds.window.cfg.single_scale == (ablation == "no-window-d")
    g0 = params(tr.gen)
    parts = tr.step()
    assert parts["skipped_d"] == 0 and parts["skipped_g"] == 0
    keys = ["g", "mse", "recon"] + ([] if variant == "l2" else ["d", "adv", "d_frame", "d_window"])
    for k in keys:
        assert math.isfinite(parts[k]), (k, parts)
    assert ("d_joint" in parts) == (variant != "l2" and ablation != "no-joint-d")
    assert not same(g0, params(tr.gen)), "the generator step did not change the weights"
    assert tr.iter == 1


# ---------------------------------------------------------------------------------------------- NaN survival
def test_nan_batch_is_skipped_and_checkpoint_stays_finite(tmp_path, pieces):
    tr = train.Trainer(tiny(tmp_path, nan_patience=3), pieces, validate=False)
    tr.step()
    assert tr.save(tr.out / "last.pt")
    g0, d0 = params(tr.gen), params(tr.ds)
    pos, vel0, k, ref = tr._batch()
    pos[0, -1, 5] = float("nan")
    parts = tr.step(batches=[(pos, vel0, k, ref), (pos, vel0, k, ref)])
    assert parts["skipped_d"] == 1 and parts["skipped_g"] == 1
    assert tr.skipped == {"d": 1, "g": 1}
    assert same(g0, params(tr.gen)) and same(d0, params(tr.ds))
    assert tr.save(tr.out / "last.pt")
    ck = train.load_checkpoint(tr.out / "last.pt")
    assert all(torch.isfinite(v).all() for v in ck["gen"].values() if v.is_floating_point())
    assert ck["skipped"] == {"d": 1, "g": 1} and ck["iter"] == 2
    skips = [r for r in train.read_log(tr.out) if r["type"] == "nan" and r["action"] == "skip"]
    assert [(r["iter"], r["net"]) for r in skips] == [(2, "d"), (2, "g")]
    # a good step afterwards trains again
    parts = tr.step()
    assert parts["skipped_g"] == 0 and not same(g0, params(tr.gen))


def test_non_finite_weights_are_never_saved(tmp_path, pieces):
    tr = train.Trainer(tiny(tmp_path), pieces, validate=False)
    assert tr.save(tr.out / "last.pt")
    before = (tr.out / "last.pt").read_bytes()
    with torch.no_grad():
        next(tr.gen.parameters()).view(-1)[0] = float("inf")
    assert not tr.finite()
    assert not tr.save(tr.out / "last.pt")
    assert (tr.out / "last.pt").read_bytes() == before


def test_consecutive_bad_steps_reload_last_good_and_halve_lr(tmp_path, pieces):
    tr = train.Trainer(tiny(tmp_path, nan_patience=2), pieces, validate=False)
    tr.step()
    tr.save(tr.out / "last.pt")
    good = params(tr.gen)
    tr.step()                                           # moves away from the saved state
    assert not same(good, params(tr.gen))
    pos, vel0, k, ref = tr._batch()
    pos[:] = float("nan")
    assert tr.step(batches=[(pos, vel0, k, ref)] * 2)["reloaded"] == 0
    assert tr.step(batches=[(pos, vel0, k, ref)] * 2)["reloaded"] == 1
    assert same(good, params(tr.gen))
    assert tr.lr_scale == 0.5 and tr.opt_g.param_groups[0]["lr"] == pytest.approx(0.5 * tr.cfg.lr_g)
    assert tr.opt_d.param_groups[0]["lr"] == pytest.approx(0.5 * tr.cfg.lr_d)
    assert tr.iter == 4 and tr.reloads == 1
    recs = train.read_log(tr.out)
    assert any(r["type"] == "nan" and r["action"] == "reload" for r in recs)


# ---------------------------------------------------------------------------------------------- resume, determinism
def test_resume_continues_and_equals_an_uninterrupted_run(tmp_path, pieces):
    kw = dict(kind="suhmo-transformer", val_every=1000)
    a = train.Trainer(tiny(tmp_path / "a", max_iters=4, **kw), pieces, pieces)
    a.run()
    b = train.Trainer(tiny(tmp_path / "b", max_iters=2, **kw), pieces, pieces)
    b.run()
    c = train.Trainer(tiny(tmp_path / "b", max_iters=4, resume=True, **kw), pieces, pieces)
    c.load_state_dict(train.load_checkpoint(c.out / "last.pt"))
    assert c.iter == 2
    summary = c.run()
    assert summary["iter"] == 4 and c.iter == 4
    assert same(params(a.gen, True), params(c.gen, True)) and same(params(a.ds, True), params(c.ds, True))
    iters = [r["iter"] for r in train.read_log(c.out) if r["type"] == "train"]
    assert iters == [1, 2, 3, 4]


# ---------------------------------------------------------------------------------------------- validation score
def test_validation_score_separates_real_from_static(pieces):
    v = train.Validator(pieces, n=64, frames=20, seed=0)
    real = v.score_sequences(v.real)
    assert real["speed_ratio"] == pytest.approx(1.0) and real["fd"] == pytest.approx(0.0, abs=1e-6)
    static = v.score_sequences(np.repeat(v.refs[:, None], 21, 1))
    assert static["speed_ratio"] == 0.0 and static["score"] > 100 * max(v.fd_floor, 1.0)
    fast = v.score_sequences(v.refs[:, None] + 3 * (v.real - v.refs[:, None]))
    assert fast["speed_ratio"] == pytest.approx(3.0) and fast["score"] > real["score"] + 1.0
    bad = v.real.copy()
    bad[0, 3, 0] = np.nan
    assert v.score_sequences(bad)["score"] == math.inf


# ---------------------------------------------------------------------------------------------- CLI
def write_npz_folder(folder, n=5, frames=160):
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        lm = synth_landmarks(100 + i, frames)
        np.savez(folder / f"person{i}.mp4.npz", landmarks=lm, detected=np.ones(frames, np.int8),
                 det_score=np.ones(frames, np.float32), fps=np.float64(25.0), size=np.array([640, 480]),
                 repo="synthetic", path=f"person{i}.mp4", blob="")


def test_cli_three_iterations_writes_log_plots_export(tmp_path):
    from training import export

    write_npz_folder(tmp_path / "npz")
    out = tmp_path / "run"
    w = tmp_path / "w.safetensors"
    rc = train.main(["--kind", "suhmo-rnn", "--preset", "tiny", "--data", str(tmp_path / "npz"),
                     "--max-iters", "3", "--batch-pairs", "2", "--val-every", "2", "--val-n", "8",
                     "--val-frames", "10", "--out", str(out), "--export", str(w), "--no-progress",
                     "--seed", "3", "--log-every", "1"])
    assert rc == 0
    for name in ("config.json", "log.jsonl", "last.pt", "best.pt", "losses.png", "metrics.png"):
        assert (out / name).is_file(), name
    recs = train.read_log(out)
    assert [r["iter"] for r in recs if r["type"] == "train"] == [1, 2, 3]
    assert [r["iter"] for r in recs if r["type"] == "val"] == [2, 3]
    assert recs[-1]["type"] == "end" and recs[-1]["iter"] == 3
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["train"]["seed"] == 3 and cfg["gen_config"]["hidden"] == models.PRESETS["suhmo-rnn"]["tiny"]["hidden"]
    gen, meta = export.load_with_meta(w)
    info = json.loads(meta["train"])
    assert meta["kind"] == "suhmo-rnn" and meta["variant"] == "gan" and info["preset"] == "tiny"
    assert info["checkpoint"] == "best.pt" and info["seed"] == 3
    # resume from the same folder: the run-defining flags come from the checkpoint
    rc = train.main(["--out", str(out), "--resume", "--max-iters", "4", "--no-progress", "--val-every", "2",
                     "--data", str(tmp_path / "npz")])
    assert rc == 0
    assert train.load_checkpoint(out / "last.pt")["iter"] == 4


@pytest.mark.parametrize("argv,needle", [
    (["--ablation", "no-frame-d"], "unknown ablation"),
    (["--variant", "l2", "--ablation", "no-joint-d"], "no discriminator"),
    (["--batch-pairs", "0"], "--batch-pairs"),
    (["--lr-g", "nan"], "--lr-g"),
    (["--resume"], "--resume needs --out"),
    (["--export", "weights.bin"], ".safetensors"),
])
def test_cli_bad_arguments_give_clear_errors(argv, needle, capsys, tmp_path):
    assert train.main(argv + ["--data", str(tmp_path / "absent"), "--no-progress"]) == 2
    assert needle in capsys.readouterr().err


def test_cli_missing_data_and_checkpoint(tmp_path, capsys):
    assert train.main(["--data", str(tmp_path / "absent"), "--out", str(tmp_path / "r"), "--no-progress"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert train.main(["--out", str(tmp_path / "r"), "--resume", "--no-progress"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    (tmp_path / "r").mkdir(exist_ok=True)
    (tmp_path / "r" / "last.pt").write_bytes(b"not a checkpoint")
    assert train.main(["--out", str(tmp_path / "r"), "--resume", "--no-progress"]) == 2
    assert "not a training checkpoint" in capsys.readouterr().err


def test_resume_refuses_contradicting_flags(tmp_path, pieces, capsys):
    tr = train.Trainer(tiny(tmp_path), pieces, validate=False)
    tr.save(tr.out / "last.pt")
    assert train.main(["--out", str(tr.out), "--resume", "--kind", "suhmo-transformer", "--no-progress"]) == 2
    assert "contradicts the checkpoint" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- real data
def test_one_step_on_shared_data(shared_data, tmp_path):
    train_p = data.load_pieces(shared_data, split="train")
    tr = train.Trainer(tiny(tmp_path, data=str(shared_data)), train_p[:10], validate=False)
    parts = tr.step()
    assert parts["skipped_g"] == 0 and all(math.isfinite(parts[k]) for k in ("d", "g", "adv", "mse"))
