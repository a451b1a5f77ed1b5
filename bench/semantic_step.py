"""The whole step of a semantic (v2) generator as graphs PyTorch can trace and ONNX Runtime can run: what
``training.stream.Stream.advance`` does without teacher forcing, the noise drawn outside.

One step (:class:`SemanticStep`) at frame ``t`` of rows ``x = [S, V] (R, 2D)``:

- the network ``g = head([norm_in(x), z])``, ``z (R, L)`` the latent of this step;
- the activity envelope (SPEC 9.9) when the file has one: ``u' = rho u + sqrt(1 - rho^2) n``, ``n = act_n``
  the AR(1)'s innovation of frame ``t + 1``, ``e = clamp(exp(sb m + sw u' - sw^2), 0.1, 4)`` in f64 (``m =
  level``), rounded to f32, ``g <- e g``;
- the update ``raw = S_ref + leak (S - S_ref) + g`` (the per-coordinate leak of ``GenConfig.leak_vector``),
  or ``S_ref + g`` (delta head), or ``S + g``;
- the slow layer (SPEC 9.8) when the file has one: ``o = amp (z_j + w (z_{j+1} - z_j) - z_0)`` with ``w =
  ((t + 1) mod hold) / hold`` and the knots ``knots (R, P + 1, S) = [z_{j+1}, z_j, ..]`` of frame ``t + 1``,
  padded to ``D`` with zeros; the mode origin ``origin`` (``mode_origin``) when the model has one;
- the bound ``T = C + bound(raw + o + origin - C)``, the landmarks ``decode(T)``, the next token ``[S', S' -
  S]`` with ``S' = T - o - origin``.

The knot advance (:class:`SlowKnot`, ``z_{j+2} = L n + A_1 z_{j+1} + .. + A_P z_{j+2-P}``) is a second graph,
run before the step of frame ``t`` whenever ``(t + 1) mod hold = 0`` (:func:`knot_due`), as the crate draws a
knot inside the step only on those frames. Its innovations ``slow_n (R, S)``, ``act_n`` and ``z`` are inputs
(:func:`step_draws`): from the rows' counter-based keys when the stream has them (so the graphs repeat
``Stream.advance`` exactly), else seeded normals (timing; their values do not change the cost).

:func:`semantic_reference` runs a keyed :class:`Stream` for some steps and records every input and output;
:func:`run_chain` repeats those steps with any runner of the two graphs (PyTorch, ONNX Runtime), so the
checks compare the graphs with ``Stream.advance`` itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from training import data, models, prng
from training.stream import ACTIVITY_GAIN_RANGE

#: The rows' constants of a semantic stream (from its start), in input order.
ROW_CONSTANTS = ("s_ref", "centre", "ref_pose", "ident")


@dataclass(frozen=True)
class SemanticLayout:
    """The inputs of :class:`SemanticStep` besides ``x``, ``partner`` and the network state, by role.

    ``fixed``: bound once while timing (the draws ``z``, ``act_n``; the rows' constants; the activity
    level; the mode origin; the slow layer's ``z0``); ``knots``: the slow layer's newest knots (rewritten
    by :class:`SlowKnot`); ``carried``: read and written every step like the network state (``t`` the
    frame, ``u`` the activity's AR(1)). ``state``: the network state's names; ``hold``: ``slow_hold`` (0
    without a slow layer)."""

    fixed: tuple[str, ...]
    knots: tuple[str, ...]
    carried: tuple[str, ...]
    state: tuple[str, ...]
    hold: int

    @property
    def inputs(self) -> list[str]:
        """Every input name in the order :class:`SemanticStep` takes them."""
        return ["x", "partner", *self.fixed, *self.knots, *self.carried, *self.state]

    @property
    def outputs(self) -> list[str]:
        """Every output name: the next token, the landmarks, then ``<carried>_out`` and ``<state>_out``."""
        return ["x_out", "pos", *(n + "_out" for n in (*self.carried, *self.state))]


def state_names(gen) -> list[str]:
    """The network state's names: the RNN's ``h, c, pool``, the Transformer's ``sk{l}, sv{l}, ck{l}, cv{l}``."""
    if isinstance(gen, models.SuhmoRNN):
        return ["h", "c", "pool"]
    return [f"{n}{l}" for l in range(gen.cfg.layers) for n in ("sk", "sv", "ck", "cv")]


def has_origin(gen) -> bool:
    """Whether a default stream of ``gen`` has a mode origin (``mode_origin`` nonzero, ``check_origins``)."""
    return bool(float(gen.cfg.mode_origin or 0.0))


def semantic_layout(gen) -> SemanticLayout:
    """The input roles of ``gen``'s semantic step (slow layer, activity and origin as the file has them)."""
    slow, act = gen.slow_layer is not None, gen.cfg.has_activity
    fixed = ("z", *(("act_n", "level") if act else ()), *ROW_CONSTANTS, *(("origin",) if has_origin(gen) else ()),
             *(("z0",) if slow else ()))
    return SemanticLayout(fixed=fixed, knots=("knots",) if slow else (), carried=(("t",) if slow else ()) + (
        ("u",) if act else ()), state=tuple(state_names(gen)), hold=gen.slow_layer.hold if slow else 0)


def knot_due(layout: SemanticLayout, t: int) -> bool:
    """Whether the step of frame ``t`` needs the next knot first (frame ``t + 1`` starts a knot interval)."""
    return layout.hold > 0 and (t + 1) % layout.hold == 0


class SemanticStep(torch.nn.Module):
    """The step of the module doc: inputs :attr:`SemanticLayout.inputs`, outputs :attr:`SemanticLayout.outputs`."""

    def __init__(self, gen, layout: SemanticLayout):
        super().__init__()
        self.gen, self.layout = gen, layout
        self.rnn = isinstance(gen, models.SuhmoRNN)
        lv = gen.cfg.leak_vector()
        self.leak = None if lv is None else lv.float()
        if gen.cfg.has_activity:                                          # training.stream.Activity, scale 1
            self.rho = math.exp(-1.0 / (float(gen.cfg.activity_tau) * data.FPS))
            self.inn = math.sqrt(1.0 - self.rho * self.rho)
            self.sb, self.sw = float(gen.cfg.activity_between), float(gen.cfg.activity_within)
        if gen.slow_layer is not None:                                    # training.slow_layer.SlowStream
            self.amp, self.slow_width = float(gen.slow_layer.gain), gen.slow_layer.dims

    def forward(self, *args):
        a = dict(zip(self.layout.inputs, args))
        gen, d = self.gen, self.gen.cfg.width
        x = a["x"]
        xin = gen.norm_in(x)
        if gen.cfg.latent:
            xin = torch.cat([xin, a["z"]], -1)
        g, new = gen.step(xin, self._net_state(a), a["partner"], None)
        g = gen.head_map(g)
        out = {}
        if "u" in a:
            g, out["u_out"] = self._activity(g, a["u"], a["act_n"], a["level"])
        s = x[:, :d]
        raw = self._update(s, a["s_ref"], g)
        o = None
        if "knots" in a:
            o, out["t_out"] = self._slow(a["knots"], a["z0"], a["t"], s.shape[0], d)
        tot = raw if o is None else raw + o
        if "origin" in a:
            tot = tot + a["origin"]
        shown, _ = gen.face.bound_state(tot, a["centre"])
        pos = gen.face.decode(shown, a["ref_pose"], a["ident"])
        s_next = shown if o is None else shown - o
        if "origin" in a:
            s_next = s_next - a["origin"]
        out.update(zip((n + "_out" for n in self.layout.state), self._net_list(new)))
        return tuple([torch.cat([s_next, s_next - s], -1), pos, *(out[n] for n in self.layout.outputs[2:])])

    def _net_state(self, a: dict):
        names = self.layout.state
        if self.rnn:
            return tuple(a[n] for n in names)
        base = self.gen.start(None, None, None)                          # fused weights (constants)
        return [{**b, "sk": a[f"sk{l}"], "sv": a[f"sv{l}"], "ck": a[f"ck{l}"], "cv": a[f"cv{l}"]}
                for l, b in enumerate(base)]

    def _net_list(self, new) -> list:
        if self.rnn:
            return list(new)
        return [dct[k] for dct in new for k in ("sk", "sv", "ck", "cv")]

    def _activity(self, g, u, n, level):
        """``(e g, u')``: the AR(1) moved to frame ``t + 1`` and its gain, in f64 as ``Activity.at``."""
        u1 = self.rho * u + self.inn * n
        e = torch.exp(self.sb * level + self.sw * u1 - self.sw ** 2)
        e = torch.clamp(e, *ACTIVITY_GAIN_RANGE).float()
        return g * e, u1

    def _update(self, s, s_ref, g):
        if self.gen.cfg.output == "delta":
            return s_ref + g
        if self.leak is not None:
            return s_ref + self.leak * (s - s_ref) + g
        return s + g

    def _slow(self, knots, z0, t, rows: int, d: int):
        """``(o (R, D), t + 1)``: the slow offset of frame ``t + 1`` (``SlowStream.at``)."""
        hold = self.layout.hold
        t1 = t + 1
        w = (torch.remainder(t1, hold).double() / hold).float()
        zj, zn = knots[:, 1], knots[:, 0]
        o = self.amp * (zj + w * (zn - zj) - z0)
        if self.slow_width < d:
            o = torch.cat([o, o.new_zeros(rows, d - self.slow_width)], 1)
        return o, t1


class SlowKnot(torch.nn.Module):
    """The slow layer's knot advance: ``(knots, slow_n) -> knots'``, ``knots (R, P + 1, S) = [z_{j+1}, z_j,
    .., z_{j+1-P}]`` -> ``[z_{j+2}, z_{j+1}, ..]`` with ``z_{j+2} = slow_n L^T + sum_p z_{j+2-p} A_p^T``
    (``SlowStream._draw``, in its order)."""

    def __init__(self, layer):
        super().__init__()
        t = layer.tensors()
        self.chol, self.a, self.order = t["slow.chol"], t["slow.a"], layer.order

    def forward(self, knots, slow_n):
        z = slow_n @ self.chol.T
        for p in range(self.order):
            z = z + knots[:, p] @ self.a[p].T
        return torch.cat([z[:, None], knots[:, :self.order]], 1)


def step_modules(gen) -> tuple[SemanticStep, SlowKnot | None, SemanticLayout]:
    """``gen``'s step graph, its knot graph (None without a slow layer) and their layout, in eval mode."""
    layout = semantic_layout(gen)
    knot = SlowKnot(gen.slow_layer).eval() if gen.slow_layer is not None else None
    return SemanticStep(gen, layout).eval(), knot, layout


# --------------------------------------------------------------------------------------------------
# inputs from a stream
# --------------------------------------------------------------------------------------------------
def net_arrays(gen, stream: models.Stream) -> list[np.ndarray]:
    """The network state of ``stream`` as arrays, in :func:`state_names` order."""
    if isinstance(gen, models.SuhmoRNN):
        return [t.numpy().copy() for t in stream.state]
    return [st[k].numpy().copy() for st in stream.state for k in ("sk", "sv", "ck", "cv")]


def stream_values(gen, stream: models.Stream, layout: SemanticLayout) -> dict[str, np.ndarray]:
    """Every input of ``layout`` at ``stream``'s current frame except the draws ``z``, ``act_n``: ``x``,
    ``partner``, the rows' constants, ``origin``, the slow layer's ``z0``, ``knots`` and ``t``, the
    activity's ``level`` and ``u``, and the network state."""
    arr = lambda t: t.detach().numpy().copy()                                  # noqa: E731
    v = {"x": arr(torch.cat([stream.s, stream.v], -1)), "partner": arr(stream.partner).astype(np.int64),
         **{n: arr(getattr(stream, n)) for n in ROW_CONSTANTS}}
    if "origin" in layout.fixed:
        v["origin"] = arr(stream.origin)
    if layout.knots:
        sl = stream.slow
        v["z0"], v["knots"] = arr(sl.z0), arr(torch.stack([sl.next, *sl.hist], 1))
        v["t"] = np.array([stream.t], np.int64)
    if "u" in layout.carried:
        v["level"], v["u"] = stream.activity.level[:, None].copy(), stream.activity.u[:, None].copy()
    v.update(zip(layout.state, net_arrays(gen, stream)))
    return v


def step_draws(stream: models.Stream, layout: SemanticLayout, rng: np.random.Generator | None = None
               ) -> dict[str, np.ndarray]:
    """The noise of ``stream``'s step at its current frame ``t``: ``z (R, L)`` (its latent), ``act_n (R, 1)``
    f64 (the activity's innovation of frame ``t + 1``), ``slow_n (R, S)`` (the innovation of the knot
    :class:`SlowKnot` draws before this step, knot ``(t + 1) // hold + 1``; used only when
    :func:`knot_due`). From the rows' keys when the stream has them (``Stream.advance`` then draws the same),
    else from ``rng`` (timing: the values do not change the cost)."""
    rows, t = stream.s.shape[0], stream.t
    rng = rng or np.random.default_rng(0)
    z = stream.latent.at(t) if stream.latent is not None else torch.zeros(rows, 0)
    out = {"z": z.numpy().copy()}
    if "act_n" in layout.fixed:
        keys = stream.activity.keys
        out["act_n"] = (prng.latent_normals(keys, t + 1, 2)[:, :1].astype(np.float64) if keys is not None
                        else rng.standard_normal((rows, 1)))
    if layout.knots:
        sl = stream.slow
        out["slow_n"] = (prng.latent_normals(sl.keys, (t + 1) // layout.hold + 1, sl.layer.dims) if sl.keys is not None
                         else rng.standard_normal((rows, sl.layer.dims)).astype(np.float32))
    return out


def semantic_reference(gen, stream: models.Stream, steps: int) -> dict:
    """``steps`` frames of ``stream`` (keyed: ``begin(..., latent_keys=...)``, so the draws are known) with
    everything a graph needs to repeat them: ``values`` (:func:`stream_values` at the first frame), ``t``
    (that frame), ``draws`` (one :func:`step_draws` per step) and ``Stream.advance``'s results ``x_out
    (K, R, 2D)`` (the next tokens) and ``pos (K, R, 136)``."""
    layout = semantic_layout(gen)
    if stream.latent is not None and stream.latent.keys is None:
        raise ValueError("semantic_reference needs a keyed stream: begin it with latent_keys")
    values, t0 = stream_values(gen, stream, layout), stream.t
    draws, x_out, pos = [], [], []
    with torch.inference_mode():
        for _ in range(steps):
            draws.append(step_draws(stream, layout))
            pos.append(stream.advance().numpy().copy())
            x_out.append(torch.cat([stream.s, stream.v], -1).numpy().copy())
    return {"layout": layout, "values": values, "t": t0, "draws": draws, "x_out": np.stack(x_out),
            "pos": np.stack(pos)}


def run_chain(step, knot, ref: dict) -> tuple[np.ndarray, np.ndarray]:
    """Repeats the steps of :func:`semantic_reference` ``ref`` with ``step(feeds) -> outputs`` and ``knot(knots,
    slow_n) -> knots'`` (dicts of arrays by name; any runtime), each step from the previous step's outputs;
    returns its ``(x_out (K, R, 2D), pos (K, R, 136))``."""
    layout, cur, t = ref["layout"], dict(ref["values"]), ref["t"]
    xs, ps = [], []
    for d in ref["draws"]:
        if knot_due(layout, t):
            cur["knots"] = knot(cur["knots"], d["slow_n"])
        out = step({**cur, **{k: v for k, v in d.items() if k != "slow_n"}})
        cur["x"] = out["x_out"]
        for n in (*layout.carried, *layout.state):
            cur[n] = out[n + "_out"]
        xs.append(out["x_out"])
        ps.append(out["pos"])
        t += 1
    return np.stack(xs), np.stack(ps)


def torch_runners(step_mod: SemanticStep, knot_mod: SlowKnot | None):
    """:func:`run_chain`'s ``step`` and ``knot`` for the PyTorch graphs."""
    layout = step_mod.layout

    def step(feeds):
        with torch.inference_mode():
            out = step_mod(*[torch.from_numpy(np.asarray(feeds[n])) for n in layout.inputs])
        return {n: o.numpy().copy() for n, o in zip(layout.outputs, out)}

    def knot(knots, slow_n):
        with torch.inference_mode():
            return knot_mod(torch.from_numpy(knots), torch.from_numpy(slow_n)).numpy().copy()

    return step, knot


def chain_diff(ref: dict, got: tuple[np.ndarray, np.ndarray]) -> float:
    """The largest absolute difference of a :func:`run_chain` result from ``Stream.advance``'s."""
    return max(float(np.abs(got[0] - ref["x_out"]).max()), float(np.abs(got[1] - ref["pos"]).max()))
