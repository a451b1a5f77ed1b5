"""The Python runtimes of ``bench/compare.py``: the start rows (the shipped mean face, seeded shifts and
velocities), PyTorch eager (``Stream.advance`` under ``torch.inference_mode``) and ONNX Runtime (one generator
step exported with ``torch.onnx.export`` and run through IOBinding with two buffer sets swapped every step),
each timed by :func:`time_steps` (median thread CPU time per step). ``bench/compare.py`` (which puts the
repository on ``sys.path`` and pins one thread before importing this) drives them.
"""
from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from training import export, models

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------------------------------
# timing helpers
# --------------------------------------------------------------------------------------------------
def time_steps(step, seconds: float, min_steps: int, max_steps: int) -> dict:
    """Calls ``step()`` until ``seconds`` of wall time and ``min_steps`` calls have passed; returns the
    median thread-CPU and wall microseconds per call."""
    cpu, wall = [], []
    t_end = time.perf_counter() + seconds
    while len(cpu) < min_steps or (time.perf_counter() < t_end and len(cpu) < max_steps):
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        step()
        cpu.append(time.thread_time_ns() - c0)
        wall.append(time.perf_counter_ns() - w0)
    return {"us_cpu": float(np.median(cpu)) / 1e3, "us_wall": float(np.median(wall)) / 1e3, "steps": len(cpu),
            "us_cpu_p10": float(np.percentile(cpu, 10)) / 1e3, "us_cpu_p90": float(np.percentile(cpu, 90)) / 1e3}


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


def torch_stream(case: ModelCase, rows: int, seed: int):
    gen = export.load(case.weights)
    frames, vel0 = start_inputs(rows, seed)
    with torch.inference_mode():
        stream, _ = gen.begin(torch.from_numpy(frames[:, None]), torch.from_numpy(vel0))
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


class _SemanticStep(torch.nn.Module):
    """A semantic (v2) generator's whole step, as ``Stream.advance`` without teacher forcing:
    ``(x, partner, z, s_ref, centre, ref_pose, ident, *state) -> (x_next, pos, *state')`` with
    ``x = [S, V]``, ``z`` the latent of this step (an input: the crate draws it, ONNX Runtime is given it),
    the head, the leak or delta update, the bound and the decode to landmarks ``pos (B,136)``."""

    def __init__(self, gen):
        super().__init__()
        self.gen = gen
        self.rnn = isinstance(gen, models.SuhmoRNN)

    def forward(self, x, partner, z, s_ref, centre, ref_pose, ident, *state):
        gen, d = self.gen, self.gen.cfg.width
        xin = gen.norm_in(x)
        if gen.cfg.latent:
            xin = torch.cat([xin, z], -1)
        if self.rnn:
            st = tuple(state)
        else:
            base = gen.start(None, None, None)
            st = [{**b, "sk": state[4 * l], "sv": state[4 * l + 1], "ck": state[4 * l + 2],
                   "cv": state[4 * l + 3]} for l, b in enumerate(base)]
        g, new = gen.step(xin, st, partner, None)
        g = gen.head_map(g)
        s = x[:, :d]
        if gen.cfg.output == "delta":
            raw = s_ref + g
        elif gen.cfg.leak != 1.0:
            raw = s_ref + gen.cfg.leak * (s - s_ref) + g
        else:
            raw = s + g
        s_next, _ = gen.face.bound_state(raw, centre)
        pos = gen.face.decode(s_next, ref_pose, ident)
        out = [torch.cat([s_next, s_next - s], -1), pos]
        if self.rnn:
            out += list(new)
        else:
            for dct in new:
                out += [dct["sk"], dct["sv"], dct["ck"], dct["cv"]]
        return tuple(out)


#: Inputs of the semantic step that stay fixed while timing (bound once for both buffer sets).
SEMANTIC_CONST = ("z", "s_ref", "centre", "ref_pose", "ident")


def step_module(gen) -> tuple[torch.nn.Module, list[str]]:
    """The one-step wrapper of ``gen`` and its state names (inputs; outputs add ``_out``)."""
    rnn = isinstance(gen, models.SuhmoRNN)
    names = ["h", "c", "pool"] if rnn else [f"{n}{l}" for l in range(gen.cfg.layers) for n in ("sk", "sv", "ck", "cv")]
    if gen.cfg.semantic:
        return _SemanticStep(gen).eval(), names
    return (_RnnStep(gen) if rnn else _TransformerStep(gen)).eval(), names


def semantic_inputs(gen, stream: models.Stream) -> dict[str, np.ndarray]:
    """The fixed inputs of :class:`_SemanticStep` for ``stream`` (z: the latent of its current step)."""
    rows = stream.s.shape[0]
    z = (stream.latent.at(stream.t) if stream.latent is not None else torch.zeros(rows, 0))
    return {"z": z.numpy().copy(), "s_ref": stream.s_ref.numpy().copy(), "centre": stream.centre.numpy().copy(),
            "ref_pose": stream.ref_pose.numpy().copy(), "ident": stream.ident.numpy().copy()}


def state_arrays(gen, stream: models.Stream) -> list[np.ndarray]:
    if isinstance(gen, models.SuhmoRNN):
        return [t.numpy().copy() for t in stream.state]
    return [st[k].numpy().copy() for st in stream.state for k in ("sk", "sv", "ck", "cv")]


def step_reference(gen, stream: models.Stream) -> dict:
    """The inputs of :func:`step_module`'s step at ``stream``'s current frame and PyTorch's outputs on
    them: ``names`` (the state), ``x``, ``consts`` (:func:`semantic_inputs`, semantic models), ``state``
    (:func:`state_arrays`) and ``ref`` (the module's output tuple)."""
    mod, names = step_module(gen)
    x = torch.cat([stream.s, stream.v], -1).numpy().copy()
    state = state_arrays(gen, stream)
    consts = semantic_inputs(gen, stream) if gen.cfg.semantic else {}
    with torch.inference_mode():
        ref = mod(torch.from_numpy(x), stream.partner, *[torch.from_numpy(v) for v in consts.values()],
                  *[torch.from_numpy(a) for a in state])
    return {"names": names, "x": x, "consts": consts, "state": state, "ref": ref}


def export_onnx(case: ModelCase) -> None:
    """One generator step to ``case.onnx`` (opset 17, dynamic row count, constants folded)."""
    gen = export.load(case.weights)
    mod, names = step_module(gen)
    _, stream = torch_stream(case, 2, 0)
    x = torch.cat([stream.s, stream.v], -1).numpy().copy()                 # plain (not inference) tensors
    consts = semantic_inputs(gen, stream) if gen.cfg.semantic else {}
    args = (torch.from_numpy(x), torch.from_numpy(stream.partner.numpy().copy()),
            *[torch.from_numpy(v) for v in consts.values()],
            *[torch.from_numpy(a) for a in state_arrays(gen, stream)])
    ins = ["x", "partner", *consts, *names]
    outs = ["x_out", *(["pos"] if consts else []), *[n + "_out" for n in names]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(mod, args, str(case.onnx), input_names=ins, output_names=outs, opset_version=17,
                          dynamic_axes={n: {0: "rows"} for n in ins + outs}, dynamo=False,
                          do_constant_folding=True)


def time_ort(case: ModelCase, chars: int, cfg: BenchConfig, threads: int = 1) -> dict:
    """Median time of one ORT step for ``2 * chars`` rows; also the max abs difference of its outputs
    from PyTorch eager on the same inputs."""
    import onnxruntime as ort

    rows = 2 * chars
    gen, stream = torch_stream(case, rows, cfg.seed)
    r = step_reference(gen, stream)
    names, x, consts, state, ref = r["names"], r["x"], r["consts"], r["state"], r["ref"]
    partner = stream.partner.numpy().astype(np.int64)
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(str(case.onnx), so, providers=["CPUExecutionProvider"])
    got = sess.run(None, {"x": x, "partner": partner, **consts, **dict(zip(names, state))})
    diff = max(float(np.abs(a - b.numpy()).max()) for a, b in zip(got, ref))
    # two buffer sets A, B: step even reads A writes B, odd reads B writes A
    sets = [[ort.OrtValue.ortvalue_from_numpy(a.copy()) for a in [x, *state]] for _ in range(2)]
    pv = ort.OrtValue.ortvalue_from_numpy(partner)
    cv = {k: ort.OrtValue.ortvalue_from_numpy(v) for k, v in consts.items()}
    pos = ort.OrtValue.ortvalue_from_numpy(np.zeros((rows, models.N_COORDS), np.float32)) if consts else None
    bindings = []
    for src, dst in ((0, 1), (1, 0)):
        b = sess.io_binding()
        b.bind_ortvalue_input("partner", pv)
        for k, v in cv.items():
            b.bind_ortvalue_input(k, v)
        for n, v in zip(["x", *names], sets[src]):
            b.bind_ortvalue_input(n, v)
        for n, v in zip(["x", *names], sets[dst]):
            b.bind_ortvalue_output(n + "_out", v)
        if pos is not None:
            b.bind_ortvalue_output("pos", pos)
        bindings.append(b)
    ro = ort.RunOptions()
    i = [0]

    def step():
        sess.run_with_iobinding(bindings[i[0] & 1], ro)
        i[0] += 1

    for _ in range(3):
        step()
    r = time_steps(step, cfg.seconds, cfg.min_steps, cfg.max_steps)
    r["max_abs_diff_vs_torch"] = diff
    r["threads"] = threads
    return r
