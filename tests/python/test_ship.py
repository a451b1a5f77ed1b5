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
