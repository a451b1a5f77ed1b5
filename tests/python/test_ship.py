"""Issue 17: the f16 shipping rule checks the whole 200-frame roll-out's maximum, and commands write their
defaults relative to the repository, not the current directory."""
from pathlib import Path

from training import data, evaluate, faces, ship, train

ROOT = Path(__file__).resolve().parents[2]


def test_f16_rule_uses_the_maximum_over_the_whole_rollout():
    # early frames agree on average, one late point drifts: the old rule (mean of frames 1..40) shipped f16
    dev = {"mean_iod_40": 1e-4, "max_iod_40": 2e-3, "mean_iod_200": 5e-3, "max_iod_200": 0.3}
    assert not ship.f16_ok(dev, 0.01)
    assert ship.f16_ok({**dev, "max_iod_200": 0.009}, 0.01)
    assert "maximum" in ship.f16_rule_text(0.01) and "200 frames" in ship.f16_rule_text(0.01)


def test_card_states_the_rule_it_checked():
    meta = {"kind": "suhmo-rnn", "variant": "gan", "ablation": "none", "config": "{}", "format": "headmotion-weights",
            "version": "1"}
    dev = {"mean_iod_40": 1e-4, "max_iod_40": 2e-3, "mean_iod_200": 5e-3, "max_iod_200": 0.3}
    text = ship.card("x", meta, {}, [], dev, "f32", 0.01)
    assert ship.f16_rule_text(0.01) in text and "max_iod_200" in text


def test_defaults_are_relative_to_the_repository(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert data.ROOT == ROOT
    out = train.TrainConfig(kind="suhmo-rnn", preset="tiny").out
    assert Path(out).is_absolute() and Path(out).parent == ROOT / "runs", out
    for parser_default in (_default(ship.main, "--assets"), _default(faces.main, "--out")):
        assert Path(parser_default).is_absolute() and ROOT in Path(parser_default).parents, parser_default


def _default(main, flag):
    """The default of ``flag`` in the argparse parser that ``main`` builds (captured, not run)."""
    import argparse

    seen = {}
    real = argparse.ArgumentParser.parse_args

    def capture(self, args=None, namespace=None):
        for a in self._actions:
            if flag in a.option_strings:
                seen["v"] = a.default
        raise SystemExit(0)

    argparse.ArgumentParser.parse_args = capture
    try:
        try:
            main(["x", "y"])
        except SystemExit:
            pass
    finally:
        argparse.ArgumentParser.parse_args = real
    return seen["v"]


def _tiny_semantic(tmp_path):
    import numpy as np  # noqa: F401
    from training import export, models, state

    fm = state.FaceModel.load(state.DEFAULT_PATH)
    cfg = models.GenConfig.preset("suhmo-rnn", "tiny", state="semantic", modes=fm.modes)
    g = models.build_generator(cfg, spectral_norm=False).eval()
    g.set_face_model(fm)
    base = tmp_path / "base.safetensors"
    export.save(g, base)
    (tmp_path / "base.md").write_text("# base\n\n- sizes (`config`): `{}`; preset tiny\n- weights: `base.safetensors`, f32\n"
                                      "\n## Validation during training\n\n| iter |\n|---|\n| 1 |\n")
    return base


def test_compose_keeps_the_generator_and_adds_the_two_rate_parts(tmp_path):
    import json

    from training import export

    base = _tiny_semantic(tmp_path)
    assets = tmp_path / "assets"
    argv = ["compose", str(base), "two", "--assets", str(assets), "--slow", "assets/state/slow_layer.safetensors",
            "--mode-origin", "0.5", "--activity", "0.4", "0.5", "1.5", "--note", "why: measured better"]
    assert ship.main(argv) == 0
    a, _ = export._read(base)
    b, meta = export._read(assets / "two.safetensors")
    assert set(b) - set(a) == {"slow.a", "slow.chol", "slow.init"}
    assert all((a[k] == b[k]).all() for k in a)
    cfg = json.loads(meta["config"])
    assert (cfg["mode_origin"], cfg["activity_between"], cfg["activity_within"], cfg["activity_tau"]) == (0.5, 0.4, 0.5, 1.5)
    assert "slow_gain" in cfg
    card = (assets / "two.md").read_text()
    assert card.startswith("# two") and "## Two-rate parts" in card and "why: measured better" in card
    assert '"mode_origin": 0.5' in card and "| 1 |" in card
    # composing a composed file replaces its parts instead of stacking them
    assert ship.main(["compose", str(assets / "two.safetensors"), "three", "--assets", str(assets),
                      "--mode-origin", "0.25"]) == 0
    card3 = (assets / "three.md").read_text()
    assert card3.count("## Two-rate parts") == 1 and "0.25" in card3


def test_compose_refuses_what_cannot_work(tmp_path):
    import pytest

    from training import export, models

    lm = models.build_generator(models.GenConfig.preset("suhmo-rnn", "tiny")).eval()
    export.save(lm, tmp_path / "lm.safetensors")
    with pytest.raises(SystemExit, match="landmark"):
        ship.main(["compose", str(tmp_path / "lm.safetensors"), "x", "--assets", str(tmp_path / "a")])
    with pytest.raises(SystemExit, match="not found"):
        ship.main(["compose", str(tmp_path / "nope.safetensors"), "x", "--assets", str(tmp_path / "a")])
    base = _tiny_semantic(tmp_path)
    with pytest.raises(SystemExit, match="mode_origin"):
        ship.main(["compose", str(base), "x", "--assets", str(tmp_path / "a"), "--mode-origin", "2"])
