"""bench/compare.py's peers on the shipped (v2) files: the semantic step graph PyTorch traces and ONNX Runtime
runs (``bench/semantic_step.py``) repeats ``Stream.advance`` itself, slow layer (SPEC 9.8) and activity
envelope (SPEC 9.9) included."""
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

import compare  # noqa: E402
import python_runtimes as pr  # noqa: E402
import semantic_step as ss  # noqa: E402

KINDS = ("suhmo-rnn", "suhmo-transformer")


def _case(kind: str, tmp_path: Path) -> compare.ModelCase:
    weights = ROOT / "assets" / "models" / f"{kind}.safetensors"
    if not weights.is_file():
        pytest.skip(f"{weights} not found")
    stem = f"{compare.KIND_SHORT[kind]}-v2"
    return compare.ModelCase(kind, "v2", {}, weights, tmp_path / f"{stem}.start.safetensors", tmp_path / f"{stem}.onnx")


def _reference(kind: str, tmp_path: Path, rows: int = 4):
    case = _case(kind, tmp_path)
    gen, stream = pr.keyed_stream(case, rows, 0)
    return case, gen, ss.semantic_reference(gen, stream, pr.CHECK_CHAIN)


@pytest.mark.parametrize("kind", KINDS)
def test_shipped_files_have_both_parts(kind, tmp_path):
    """The shipped files carry a slow layer and an activity envelope, so the bench's step includes both."""
    _, gen, ref = _reference(kind, tmp_path)
    lay = ref["layout"]
    assert gen.slow_layer is not None and gen.cfg.has_activity
    assert lay.knots == ("knots",) and lay.carried == ("t", "u") and lay.hold == gen.slow_layer.hold
    assert {"act_n", "level", "z0"} <= set(lay.fixed)
    assert any(ss.knot_due(lay, ref["t"] + k) for k in range(pr.CHECK_CHAIN)), "the check chain has no knot advance"


@pytest.mark.parametrize("kind", KINDS)
def test_torch_graph_repeats_stream_advance(kind, tmp_path):
    """The traced graphs, chained with the stream's draws, give Stream.advance's tokens and landmarks."""
    _, gen, ref = _reference(kind, tmp_path)
    step, knot = ss.torch_runners(*ss.step_modules(gen)[:2])
    assert ss.chain_diff(ref, ss.run_chain(step, knot, ref)) <= 1e-6


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("part", ("act_n", "slow_n"))
def test_the_check_sees_activity_and_slow_draws(kind, part, tmp_path):
    """Other activity or knot draws change the motion beyond the check's tolerance: the comparison covers both."""
    _, gen, ref = _reference(kind, tmp_path)
    bad = {**ref, "draws": [{**d, part: d[part] + 1.0} for d in ref["draws"]]}
    step, knot = ss.torch_runners(*ss.step_modules(gen)[:2])
    assert ss.chain_diff(ref, ss.run_chain(step, knot, bad)) > 1e-4


@pytest.mark.parametrize("kind", KINDS)
def test_onnx_runtime_repeats_stream_advance(kind, tmp_path):
    """The exported step and knot graphs in ONNX Runtime: the same chain within 1e-5 of PyTorch, and the
    timed IOBinding loop (knot graph on its frames) runs."""
    pytest.importorskip("onnxruntime")
    case = _case(kind, tmp_path)
    pr.export_onnx(case)
    assert pr.knot_path(case).is_file()
    assert pr.ort_semantic_check(case, 4, 0) <= 1e-5
    cfg = compare.BenchConfig(out=tmp_path, cache=tmp_path, presets=("v2",), characters=(1,), seconds=0.01)
    r = pr.time_ort(case, 1, cfg)
    assert r["steps"] >= cfg.min_steps and r["max_abs_diff_vs_torch"] <= 1e-5


def test_semantic_check_file_holds_the_chain(tmp_path):
    """The start file's check (what candle repeats): every input, every step's draws and results."""
    case = _case("suhmo-rnn", tmp_path)
    t = compare.semantic_check(case, 0)
    k = pr.CHECK_CHAIN
    assert t["step.z"].shape[0] == k and t["step.act_n"].shape == (k, 2, 1) and t["step.act_n"].dtype == np.float64
    assert t["step.slow_n"].shape[:2] == (k, 2) and t["step.knots"].shape[:2] == (2, 3)
    assert t["step.t"].dtype == np.int64 and t["step.u"].dtype == np.float64
    assert t["step.x_out"].shape[0] == k and t["step.pos"].shape == (k, 2, 136)
    assert np.isfinite(t["step.pos"]).all()


@pytest.mark.parametrize("kind", KINDS)
def test_timed_iobinding_loop_computes_the_chain(kind, tmp_path):
    """The loop ORT is timed with (buffers swapped every step, the knot graph's two knot buffers, four
    bindings) gives, after 12 steps with two knot advances, what the PyTorch graphs give on the same fixed
    draws."""
    pytest.importorskip("onnxruntime")
    case = _case(kind, tmp_path)
    pr.export_onnx(case)
    gen, stream = pr.torch_stream(case, 4, 0)
    lay = ss.semantic_layout(gen)
    v = {**ss.stream_values(gen, stream, lay), **ss.step_draws(stream, lay, np.random.default_rng(0))}
    step, outputs = pr.ort_semantic_loop(case, lay, v, stream.t)
    steps = 12
    for _ in range(steps):
        step()
    draws = ("z", "act_n", "slow_n")
    ref = {"layout": lay, "t": stream.t, "values": {n: a for n, a in v.items() if n not in draws},
           "draws": [{n: v[n] for n in draws}] * steps}
    xs, ps = ss.run_chain(*ss.torch_runners(*ss.step_modules(gen)[:2]), ref)
    assert sum(ss.knot_due(lay, stream.t + i) for i in range(steps)) >= 2
    x, pos = outputs()
    assert np.abs(x - xs[-1]).max() <= 1e-5 and np.abs(pos - ps[-1]).max() <= 1e-5


def test_rounds_report_the_median_round_and_every_rounds_ratio():
    m = compare.ModelCase("suhmo-rnn", "v2", {}, Path("w"), Path("s"), Path("o"))
    rounds = [{"model": m.name, "runtime": rt, "characters": 8, "round": r, "us_cpu": us}
              for rt, times in (("crate", (10.0, 30.0, 20.0)), ("onnxruntime", (15.0, 33.0, 18.0)))
              for r, us in enumerate(times)]
    cases = {c["runtime"]: c for c in compare.median_rounds(rounds)}
    assert cases["crate"]["us_cpu"] == 20.0 and cases["crate"]["round"] == 2
    assert cases["crate"]["rounds_us_cpu"] == [10.0, 30.0, 20.0]
    assert cases["onnxruntime"]["us_cpu"] == 18.0
    res = compare.Results(machine={}, config={}, rounds=rounds, cases=list(cases.values()))
    cfg = compare.BenchConfig(characters=(8,), rounds=3, runtimes=("crate", "onnxruntime"))
    table = "\n".join(compare.rounds_table(res, [m], cfg, ["onnxruntime"]))
    assert f"| {m.name} | 8 | 1.50 / 1.10 / 0.90 | 0.90x |" in table, table     # the worst round is named, not hidden
    with pytest.raises(compare.BenchError, match="--rounds"):
        compare.BenchConfig(rounds=0)
