"""The Python runtimes of ``bench/compare.py``: the start rows (the shipped mean face, seeded shifts and
velocities), PyTorch eager (``Stream.advance`` under ``torch.inference_mode``) and ONNX Runtime (one generator
step exported with ``torch.onnx.export`` and run through IOBinding with two buffer sets swapped every step;
for a semantic model the whole step of ``bench/semantic_step.py`` and, on every ``slow_hold``-th frame, the
slow layer's knot graph before it), each timed by :func:`time_steps` (median thread CPU time per step).
``bench/compare.py`` (which puts the repository on ``sys.path`` and pins one thread before importing this)
drives them.
"""
from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from training import export, models, prng

import semantic_step  # noqa: E402  (bench/, on sys.path beside this file)

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------------------------------
# timing helpers
# --------------------------------------------------------------------------------------------------
def time_steps(step, seconds: float, min_steps: int, max_steps: int) -> dict:
    """Calls ``step()`` until ``seconds`` of wall time and ``min_steps`` calls have passed; returns the
    median thread-CPU and wall microseconds per call, the 10th and 90th percentile and the mean of the CPU
    times (the mean includes the rare steps a median leaves out: the slow layer's knot advance)."""
    cpu, wall = [], []
    t_end = time.perf_counter() + seconds
    while len(cpu) < min_steps or (time.perf_counter() < t_end and len(cpu) < max_steps):
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        step()
        cpu.append(time.thread_time_ns() - c0)
        wall.append(time.perf_counter_ns() - w0)
    return {"us_cpu": float(np.median(cpu)) / 1e3, "us_wall": float(np.median(wall)) / 1e3, "steps": len(cpu),
            "us_cpu_p10": float(np.percentile(cpu, 10)) / 1e3, "us_cpu_p90": float(np.percentile(cpu, 90)) / 1e3,
            "us_cpu_mean": float(np.mean(cpu)) / 1e3}


# --------------------------------------------------------------------------------------------------
# start rows
# --------------------------------------------------------------------------------------------------
def mean_face() -> np.ndarray:
    """The shipped mean face (136 normalised floats), or a plain oval when it is missing."""
    p = ROOT / "assets" / "faces" / "mean.json"
    try:
        pts = np.asarray(json.loads(p.read_text())["points"], np.float32).reshape(-1)
        if pts.shape == (136,) and np.isfinite(pts).all():
            return pts
    except (OSError, ValueError, KeyError):
        pass
    a = np.linspace(0, 2 * np.pi, 68, endpoint=False)
    return np.stack([0.5 + 0.2 * np.cos(a), 0.5 + 0.22 * np.sin(a)], 1).reshape(-1).astype(np.float32)


def start_inputs(rows: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``frames (rows,136)``: the mean face, each row shifted by up to 0.03; ``vel0 (rows,136)``: one
    2-vector per row in [-0.01, 0.01]^2 (SPEC section 6 shapes, seeded)."""
    rng = np.random.default_rng(seed)
    face = mean_face()
    shift = rng.uniform(-0.03, 0.03, (rows, 2)).astype(np.float32)
    frames = face[None] + np.tile(shift, (1, 68))
    vel = rng.uniform(-0.01, 0.01, (rows, 2)).astype(np.float32)
    return frames.astype(np.float32), np.tile(vel, (1, 68)).astype(np.float32)


# --------------------------------------------------------------------------------------------------
# 3. PyTorch eager
# --------------------------------------------------------------------------------------------------
def fill_windows(gen: models.Generator, stream: models.Stream, rows: int, seed: int) -> None:
    """Transformer: replace the KV caches of ``stream`` by full windows ``(rows,NH,W,hd)`` of random
    values (the steady state of an endless stream; their values do not change the cost)."""
    if not isinstance(gen, models.SuhmoTransformer):
        return
    c = gen.cfg
    g = torch.Generator().manual_seed(seed)
    shape = (rows, c.heads, c.context, c.embed // c.heads)
    for st in stream.state:
        for key in ("sk", "sv", "ck", "cv"):
            st[key] = torch.randn(shape, generator=g) * 0.5


def torch_stream(case: ModelCase, rows: int, seed: int, keys: np.ndarray | None = None):
    """``case``'s generator and a stream of ``rows`` start rows three frames in (the Transformer's windows
    then replaced by full random ones, :func:`fill_windows`); ``keys``: the rows' latent keys (None: the
    latent, slow layer and activity draw with ``torch.randn``, as PyTorch is timed)."""
    gen = export.load(case.weights)
    frames, vel0 = start_inputs(rows, seed)
    with torch.inference_mode():
        stream, _ = gen.begin(torch.from_numpy(frames[:, None]), torch.from_numpy(vel0), latent_keys=keys)
        for _ in range(2):
            stream.advance()
        fill_windows(gen, stream, rows, seed)
        stream.advance()
    return gen, stream


def time_torch(case: ModelCase, chars: int, cfg: BenchConfig) -> dict:
    """Median time of ``Stream.advance`` (one frame for every row) in PyTorch eager, 1 thread."""
    _, stream = torch_stream(case, 2 * chars, cfg.seed)
    with torch.inference_mode():
        return time_steps(stream.advance, cfg.seconds, cfg.min_steps, cfg.max_steps)


# --------------------------------------------------------------------------------------------------
# 4. ONNX Runtime
# --------------------------------------------------------------------------------------------------
class _RnnStep(torch.nn.Module):
    """``(x, partner, h, c, pool) -> (x_next, h, c, pool)`` with ``x_next = [P + V', V']``."""

    def __init__(self, gen):
        super().__init__()
        self.gen = gen

    def forward(self, x, partner, h, c, pool):
        g, (h, c, pool) = self.gen.step(x, (h, c, pool), partner, None)
        return torch.cat([x[:, :models.N_COORDS] + g, g], -1), h, c, pool


class _TransformerStep(torch.nn.Module):
    """``(x, partner, sk0, sv0, ck0, cv0, sk1, ...) -> (x_next, sk0', ...)``, windows of W tokens."""

    def __init__(self, gen):
        super().__init__()
        self.gen = gen

    def forward(self, x, partner, *caches):
        base = self.gen.start(None, None, None)                      # fused weights (constants)
        state = [{**d, "sk": caches[4 * l], "sv": caches[4 * l + 1], "ck": caches[4 * l + 2],
                  "cv": caches[4 * l + 3]} for l, d in enumerate(base)]
        g, new = self.gen.step(x, state, partner, None)
        out = [torch.cat([x[:, :models.N_COORDS] + g, g], -1)]
        for d in new:
            out += [d["sk"], d["sv"], d["ck"], d["cv"]]
        return tuple(out)


def step_module(gen) -> tuple[torch.nn.Module, list[str]]:
    """The one-step wrapper of a landmark model ``gen`` and its state names (inputs; outputs add ``_out``);
    semantic models: :func:`semantic_step.step_modules`."""
    rnn = isinstance(gen, models.SuhmoRNN)
    return (_RnnStep(gen) if rnn else _TransformerStep(gen)).eval(), semantic_step.state_names(gen)


def step_reference(gen, stream: models.Stream) -> dict:
    """The inputs of a landmark model's :func:`step_module` step at ``stream``'s current frame and PyTorch's
    outputs on them: ``names`` (the state), ``x``, ``state`` (its arrays) and ``ref`` (the output tuple)."""
    mod, names = step_module(gen)
    x = torch.cat([stream.s, stream.v], -1).numpy().copy()
    state = semantic_step.net_arrays(gen, stream)
    with torch.inference_mode():
        ref = mod(torch.from_numpy(x), stream.partner, *[torch.from_numpy(a) for a in state])
    return {"names": names, "x": x, "state": state, "ref": ref}


def _onnx_export(mod: torch.nn.Module, args: tuple, path: Path, ins: list[str], outs: list[str],
                 fixed_rows: tuple[str, ...] = ()) -> None:
    """``torch.onnx.export`` of ``mod`` on ``args`` (opset 17, constants folded), every input and output with
    a dynamic row axis except those named in ``fixed_rows``."""
    axes = {n: {0: "rows"} for n in ins + outs if n not in fixed_rows}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(mod, args, str(path), input_names=ins, output_names=outs, opset_version=17,
                          dynamic_axes=axes, dynamo=False, do_constant_folding=True)


def knot_path(case: ModelCase) -> Path:
    """Where a semantic model's knot graph (:class:`semantic_step.SlowKnot`) is written beside ``case.onnx``."""
    return case.onnx.with_name(case.onnx.stem + ".knot.onnx")


def export_onnx(case: ModelCase) -> None:
    """One generator step to ``case.onnx`` (opset 17, dynamic row count, constants folded); for a semantic
    model with a slow layer also its knot advance to :func:`knot_path`."""
    gen = export.load(case.weights)
    _, stream = torch_stream(case, 2, 0)
    if not gen.cfg.semantic:
        mod, names = step_module(gen)
        x = torch.cat([stream.s, stream.v], -1).numpy().copy()                # plain (not inference) tensors
        args = (torch.from_numpy(x), torch.from_numpy(stream.partner.numpy().copy()),
                *[torch.from_numpy(a) for a in semantic_step.net_arrays(gen, stream)])
        _onnx_export(mod, args, case.onnx, ["x", "partner", *names], ["x_out", *[n + "_out" for n in names]])
        return
    mod, knot, layout = semantic_step.step_modules(gen)
    v = {**semantic_step.stream_values(gen, stream, layout), **semantic_step.step_draws(stream, layout)}
    _onnx_export(mod, tuple(torch.from_numpy(v[n]) for n in layout.inputs), case.onnx, layout.inputs,
                 layout.outputs, fixed_rows=("t", "t_out"))
    if knot is not None:
        _onnx_export(knot, (torch.from_numpy(v["knots"]), torch.from_numpy(v["slow_n"])), knot_path(case),
                     ["knots", "slow_n"], ["knots_out"])


def ort_session(path: Path, threads: int):
    """An ONNX Runtime session of ``path`` on ``CPUExecutionProvider``, ``threads`` intra-op threads,
    sequential, every graph optimisation on."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def time_ort(case: ModelCase, chars: int, cfg: BenchConfig, threads: int = 1, check: bool = True) -> dict:
    """Median time of one ORT step for ``2 * chars`` rows; with ``check`` also the max abs difference of its
    outputs from PyTorch on the same inputs (``max_abs_diff_vs_torch``; semantic models:
    :func:`time_ort_semantic`)."""
    if export.load(case.weights).cfg.semantic:
        return time_ort_semantic(case, chars, cfg, threads, check)
    import onnxruntime as ort

    rows = 2 * chars
    gen, stream = torch_stream(case, rows, cfg.seed)
    r = step_reference(gen, stream)
    names, x, state, ref = r["names"], r["x"], r["state"], r["ref"]
    partner = stream.partner.numpy().astype(np.int64)
    sess = ort_session(case.onnx, threads)
    diff = None
    if check:
        got = sess.run(None, {"x": x, "partner": partner, **dict(zip(names, state))})
        diff = max(float(np.abs(a - b.numpy()).max()) for a, b in zip(got, ref))
    # two buffer sets A, B: step even reads A writes B, odd reads B writes A
    sets = [[ort.OrtValue.ortvalue_from_numpy(a.copy()) for a in [x, *state]] for _ in range(2)]
    pv = ort.OrtValue.ortvalue_from_numpy(partner)
    bindings = []
    for src, dst in ((0, 1), (1, 0)):
        b = sess.io_binding()
        b.bind_ortvalue_input("partner", pv)
        for n, v in zip(["x", *names], sets[src]):
            b.bind_ortvalue_input(n, v)
        for n, v in zip(["x", *names], sets[dst]):
            b.bind_ortvalue_output(n + "_out", v)
        bindings.append(b)
    ro = ort.RunOptions()
    i = [0]

    def step():
        sess.run_with_iobinding(bindings[i[0] & 1], ro)
        i[0] += 1

    return _time_ort_steps(step, cfg, diff, threads)


def _time_ort_steps(step, cfg: BenchConfig, diff: float | None, threads: int) -> dict:
    """:func:`time_steps` of ``step`` after 3 warm-up calls, with the check's ``diff`` and ``threads``."""
    for _ in range(3):
        step()
    r = time_steps(step, cfg.seconds, cfg.min_steps, cfg.max_steps)
    if diff is not None:
        r["max_abs_diff_vs_torch"] = diff
    r["threads"] = threads
    return r


#: Steps of the semantic same-motion checks: more than one knot interval (``slow_hold`` 5 in the shipped
#: files), so every check includes a knot advance.
CHECK_CHAIN = 7


def keyed_stream(case: ModelCase, rows: int, seed: int):
    """:func:`torch_stream` with counter-based latent keys (``prng.latent_key(seed, row)``), so every draw of
    the latent, the activity and the slow layer is known (the same-motion checks)."""
    return torch_stream(case, rows, seed, keys=np.array([prng.latent_key(seed, r) for r in range(rows)], np.uint64))


def ort_runners(sess, knot_sess):
    """:func:`semantic_step.run_chain`'s ``step`` and ``knot`` for ONNX Runtime sessions."""
    outs = [o.name for o in sess.get_outputs()]
    ins = [i.name for i in sess.get_inputs()]

    def step(feeds):
        return dict(zip(outs, sess.run(None, {n: feeds[n] for n in ins})))

    def knot(knots, slow_n):
        return knot_sess.run(None, {"knots": knots, "slow_n": slow_n})[0]

    return step, knot


def ort_semantic_check(case: ModelCase, rows: int, seed: int, threads: int = 1) -> float:
    """Max abs difference of :data:`CHECK_CHAIN` chained ORT steps (knot advances included) from
    ``Stream.advance`` on the same start, state and draws (``rows`` keyed rows)."""
    gen, stream = keyed_stream(case, rows, seed)
    ref = semantic_step.semantic_reference(gen, stream, CHECK_CHAIN)
    knot = ort_session(knot_path(case), threads) if ref["layout"].knots else None
    got = semantic_step.run_chain(*ort_runners(ort_session(case.onnx, threads), knot), ref)
    return semantic_step.chain_diff(ref, got)


def time_ort_semantic(case: ModelCase, chars: int, cfg: BenchConfig, threads: int = 1, check: bool = True) -> dict:
    """Median time of one semantic ORT step (:func:`ort_semantic_loop`) for ``2 * chars`` rows, its draws
    seeded normals bound once; with ``check`` also :func:`ort_semantic_check` on these rows."""
    rows = 2 * chars
    diff = ort_semantic_check(case, rows, cfg.seed, threads) if check else None
    gen, stream = torch_stream(case, rows, cfg.seed)
    layout = semantic_step.semantic_layout(gen)
    v = {**semantic_step.stream_values(gen, stream, layout),
         **semantic_step.step_draws(stream, layout, np.random.default_rng(cfg.seed))}
    step, _ = ort_semantic_loop(case, layout, v, int(stream.t), threads)
    return _time_ort_steps(step, cfg, diff, threads)


def ort_semantic_loop(case: ModelCase, layout, v: dict[str, np.ndarray], t0: int, threads: int = 1):
    """The timed ORT semantic step from the inputs ``v`` at frame ``t0`` (:func:`semantic_step.stream_values`
    and one :func:`semantic_step.step_draws`, held fixed): the step graph through IOBinding (two buffer sets
    of the token, ``t``, ``u`` and the network state, swapped every step) and, on the frames
    :func:`semantic_step.knot_due` names, the knot graph first (its two knot buffers swapped too: four
    prebuilt bindings of the step, no Python copies). Returns ``(step, outputs)``: ``step()`` runs one
    frame, ``outputs()`` gives the last step's next token and landmarks as arrays."""
    import onnxruntime as ort

    sess = ort_session(case.onnx, threads)
    swapped = ["x", *layout.carried, *layout.state]
    ov = lambda a: ort.OrtValue.ortvalue_from_numpy(np.ascontiguousarray(a))        # noqa: E731
    sets = [[ov(v[n].copy()) for n in swapped] for _ in range(2)]
    fixed = {n: ov(v[n]) for n in ["partner", *layout.fixed]}
    knots = [ov(v["knots"].copy()) for _ in range(2)] if layout.knots else [None]
    pos = ov(np.zeros((v["x"].shape[0], models.N_COORDS), np.float32))
    bindings = [_semantic_binding(sess, fixed, k, sets[src], sets[1 - src], swapped, pos)
                for k in knots for src in (0, 1)]
    ro = ort.RunOptions()
    knot_step = _knot_bindings(knot_path(case), threads, knots, ov(v["slow_n"])) if layout.knots else None
    i, kp = [0], [0]

    def step():
        if semantic_step.knot_due(layout, t0 + i[0]):
            knot_step[kp[0]]()
            kp[0] ^= 1
        sess.run_with_iobinding(bindings[2 * kp[0] + (i[0] & 1)], ro)
        i[0] += 1

    def outputs() -> tuple[np.ndarray, np.ndarray]:
        return sets[i[0] & 1][0].numpy().copy(), pos.numpy().copy()

    return step, outputs


def _semantic_binding(sess, fixed: dict, knots, src: list, dst: list, swapped: list[str], pos):
    """One IOBinding of the semantic step: the fixed inputs, the knot buffer ``knots`` (None: no slow
    layer), the swapped inputs from ``src`` and their outputs into ``dst``, the landmarks into ``pos``."""
    b = sess.io_binding()
    for n, val in fixed.items():
        b.bind_ortvalue_input(n, val)
    if knots is not None:
        b.bind_ortvalue_input("knots", knots)
    for n, a, c in zip(swapped, src, dst):
        b.bind_ortvalue_input(n, a)
        b.bind_ortvalue_output(n + "_out", c)
    b.bind_ortvalue_output("pos", pos)
    return b


def _knot_bindings(path: Path, threads: int, knots: list, slow_n) -> list:
    """Two calls of the knot graph: the first reads ``knots[0]`` and writes ``knots[1]``, the second the
    reverse; ``slow_n`` (the innovations) bound once."""
    import onnxruntime as ort

    sess, ro, calls = ort_session(path, threads), ort.RunOptions(), []
    for src in (0, 1):
        b = sess.io_binding()
        b.bind_ortvalue_input("knots", knots[src])
        b.bind_ortvalue_input("slow_n", slow_n)
        b.bind_ortvalue_output("knots_out", knots[1 - src])
        calls.append(lambda b=b: sess.run_with_iobinding(b, ro))
    return calls
