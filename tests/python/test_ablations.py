"""The ablation report's arithmetic on a made-up evaluation: per-arm seed statistics, Welch intervals and
the verdicts, and the report it writes (no training, no data)."""
import json

import numpy as np
import pytest

from training import ablations as A


def fake_report(shift: dict) -> dict:
    """A report.json with every arm x seed row; ``shift[arm]`` is added to every distance of that arm."""
    rng = np.random.default_rng(0)
    rows = {"real (val vs test)": {"kind": "real", "frames": {}}}
    metrics = (*A.TABLE2, *A.TABLE3)
    for t in ("40", "80"):
        rows["real (val vs test)"]["frames"][t] = {m: {"mean": 10.0, "ci95": 0.1, "n": 5} for m in metrics}
    for arm in A.ARMS:
        for s in A.SEEDS:
            rows[A.run_name(arm, s)] = {"kind": "model", "frames": {
                t: {m: {"mean": 20.0 + shift.get(arm, 0.0) + float(rng.normal(0, 0.3)), "ci95": 0.5, "n": 5}
                    for m in metrics} for t in ("40", "80")}}
    return {"rows": rows}


def test_welch_and_verdicts():
    w = A.welch([1.0, 1.1, 0.9], [2.0, 2.1, 1.9])
    assert w["diff"] == pytest.approx(1.0) and w["lo"] > 0 and A.verdict(w) == "reproduced"
    assert A.verdict(A.welch([2.0, 2.1, 1.9], [1.0, 1.1, 0.9])) == "not reproduced"
    assert A.verdict(A.welch([1.0, 3.0, 2.0], [2.0, 1.0, 3.0])) == "inconclusive"
    s = A.seed_stats([1.0, 2.0, 3.0])
    assert s["mean"] == 2.0 and s["ci95"] == pytest.approx(4.303 * 1.0 / np.sqrt(3), rel=1e-3)


def test_claims_follow_the_arms_and_the_report_is_written(tmp_path):
    rep = fake_report({"no-window-d": 5.0, "no-joint-d": 0.0, "no-pair-g": -5.0})
    agg = A.aggregate(rep, [40, 80])
    cl = A.claims(agg, [40, 80])
    by = {arm: {c["verdict"] for c in cl if c["ablation"] == arm} for arm in ("no-window-d", "no-joint-d", "no-pair-g")}
    assert by["no-window-d"] == {"reproduced"} and by["no-pair-g"] == {"not reproduced"}
    assert by["no-joint-d"] <= {"inconclusive", "reproduced", "not reproduced"}
    runs = tmp_path / "runs"
    for arm in A.ARMS:
        for s in A.SEEDS:
            d = runs / A.run_name(arm, s)
            d.mkdir(parents=True)
            d.joinpath("log.jsonl").write_text("\n".join(json.dumps(r) for r in (
                {"type": "val", "iter": 100, "score": 900.0, "fd": 400.0, "speed_ratio": 0.5},
                {"type": "end", "iter": 600, "minutes": 9.5, "best_iter": 600, "best_score": 800.0})) + "\n")
    out = tmp_path / "out"
    out.mkdir()
    A.write_report(out, agg, cl, [40, 80], {"replicates": 5, "n": 600}, runs,
                   {"WARM_ITER": 500, "D_WARM": 100, "ARM_ITERS": 500})
    text = (out / "README.md").read_text()
    assert "**reproduced**" in text and "**not reproduced**" in text and "| full-s1 | 600 |" in text
    A.plot_curves(A.val_curves(runs), out / "val_curves.png")
    assert (out / "val_curves.png").stat().st_size > 1000


def test_missing_arms_name_the_command(tmp_path):
    with pytest.raises(A.AblationError, match="training.pipeline ablations train"):
        A.evaluate(tmp_path, tmp_path / "out", 5, 600, [40], reuse=False)
