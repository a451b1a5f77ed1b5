"""The autoregressive roll-out of a batch of pairs (:class:`Stream`, SPEC.md sections 4 and 9.5) and the
noise it draws at head speed: the latent input (:class:`Latent`, SPEC 9.7) and the activity envelope
(:class:`Activity`, SPEC 9.9).

``Generator.begin`` (``training.generators``) builds a :class:`Stream`; ``Stream.advance()`` returns the
next free-running frame ``(B,136)``, endlessly. Training, the reference inference and the fixtures all
step through it, so they cannot drift apart.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from training import data
from training import state as face_state
from training.model_config import ModelConfigError, partner_index
from training.prng import domain_keys, latent_normals


def check_origins(gen: "Generator", mode_origin: float | None, bound_origin: float) -> tuple[float, float]:
    """Validate the two origin options of a semantic stream (both 0 = SPEC 9.5 exactly).
    ``mode_origin`` None is the model's own (``gen.cfg.mode_origin``, the file's config key; 0 when absent).

    - ``mode_origin`` m in [0, 1]: the generator's own mode coordinates are ``a - m a_0`` (``a_0`` the row's
      start coefficients): 0 = measured from the mean face (the default), 1 = from the row's own start,
      so every face enters the generator as if it were the mean face. The frame shows ``a``.
    - ``bound_origin`` b in [0, 1]: the bound's centre is ``C = [S_0 pose, b a_0]`` instead of
      ``[S_0 pose, 0]``, so the mode knees bound ``a - b a_0``.
    """
    if mode_origin is None:
        mode_origin = float(gen.cfg.mode_origin)
    vals = []
    for name, v in (("mode_origin", mode_origin), ("bound_origin", bound_origin)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) <= 1.0:
            raise ModelConfigError(f"{name} must be a number in [0, 1] (0 = from the mean face, SPEC 9.5), got {v!r}")
        vals.append(float(v))
    if any(vals) and not gen.cfg.semantic:
        raise ModelConfigError("mode_origin / bound_origin need a semantic model (state = \"semantic\"); "
                               "leave them 0 for a landmark model")
    return vals[0], vals[1]


class Stream:
    """The autoregressive state of one batch of pairs: the current state ``S (B,D)``, its velocity ``V``,
    the row's frame-0 state ``S_ref`` (delta head), the model state, the frame index ``t``. With the
    landmark state ``S`` is the frame itself; with the semantic state (SPEC 9.5) the stream also holds
    each row's reference pose ``ref_pose (B,4)``, identity ``ident (B,136)``, bound centre ``centre``
    and the count of steps on which its bound engaged (``engaged (B,)``), and decodes every new state.

    ``advance(teacher=None)`` runs one step at frame ``t`` and returns the predicted frame ``t+1``
    (landmarks ``(B,136)``; the new state is ``last_state``); with ``teacher`` (the real frame ``t+1``)
    the next input is the real frame (teacher forcing), else the prediction. Labelled activations of
    the first ``trace_steps`` steps go into ``trace`` as ``step{t}.{stage}`` (the semantic encoding of
    the start as ``encode.{ref_pose,state0,vel0,identity}``).

    ``mode_origin`` and ``bound_origin`` (:func:`check_origins`; default 0 = SPEC 9.5): where the generator's
    mode coordinates and the bound's mode centre start. With ``mode_origin`` the generator's token ``S``
    is the shown state minus ``origin = [0, m a_0]``; ``shown`` (and ``last_state``) stay absolute.
    """

    def __init__(self, gen: "Generator", p0: torch.Tensor, vel0: torch.Tensor,
                 trace: dict | None = None, trace_steps: int = 0, ref: torch.Tensor | None = None,
                 latent_keys: np.ndarray | None = None, latent_scale: float = 1.0, slow_scale: float = 1.0,
                 mode_origin: float | None = None, bound_origin: float = 0.0, activity_scale: float = 1.0):
        self.gen = gen
        self.t = 0
        mode_origin, bound_origin = check_origins(gen, mode_origin, bound_origin)
        # the slow layer (SPEC 9.8): its offset is added to the state before the bound; keys follow the
        # latent's (a model without a latent still keys its slow layer by the rows' latent keys)
        layer = getattr(gen, "slow_layer", None)
        self.slow = (layer.stream(p0.shape[0], gen.cfg.width, p0.device, latent_keys, slow_scale)
                     if layer is not None and gen.cfg.semantic and slow_scale > 0 else None)
        self.latent = (Latent(p0.shape[0], gen.cfg.latent, gen.cfg.latent_hold, p0.device, latent_keys,
                              latent_scale) if gen.cfg.latent else None)
        self.activity = (Activity(gen.cfg, p0.shape[0], p0.device, latent_keys, activity_scale)
                         if gen.cfg.has_activity and activity_scale > 0 else None)
        self.trace, self.trace_steps = trace, trace_steps
        self.partner = partner_index(p0.shape[0], gen.cfg.pair_mixing, p0.device)
        self.engaged = torch.zeros(p0.shape[0], dtype=torch.long, device=p0.device)
        if gen.cfg.semantic:
            f = gen.face
            self.ref_pose = f.pose(p0 if ref is None else ref)                 # (B,4)
            s0 = f.encode(p0, self.ref_pose)                                   # (B,D)
            self.ident = f.identity(p0)                                        # (B,136)
            v0 = s0 - f.encode(p0 - vel0, self.ref_pose)
            a0 = s0[:, face_state.POSE:]
            self.centre = torch.cat([s0[:, :face_state.POSE],
                                     bound_origin * a0 if bound_origin else torch.zeros_like(a0)], -1)
            # mode origin (off by default): the generator reads and writes the modes
            # relative to this share of the row's own start coefficients; the frame shows origin + token
            self.origin = (torch.cat([torch.zeros_like(s0[:, :face_state.POSE]), mode_origin * a0], -1)
                           if mode_origin else None)
            if trace is not None:
                for name, val in (("ref_pose", self.ref_pose), ("state0", s0), ("vel0", v0),
                                  ("identity", self.ident)):
                    trace[f"encode.{name}"] = val.detach().clone()
        else:
            s0, v0 = p0, vel0
            self.origin = None
        self.s_ref = s0 if self.origin is None else s0 - self.origin           # the generator's own coordinates
        self.s, self.v = self.s_ref, v0                                         # (B,D) each
        lv = gen.cfg.leak_vector()                      # mean reversion per coordinate (None: plain integration)
        self.leak_vec = lv.to(dtype=s0.dtype, device=s0.device) if lv is not None else None
        self.shown, self.shown_v = s0, v0        # the state the frame shows (S + o with a slow layer) and its velocity
        self.last_state = s0
        self.state = gen.start(gen.norm_in(torch.cat([self.s, self.v], -1)), self.partner, self._tr())

    def _tr(self) -> dict | None:
        if self.trace is None or self.t >= self.trace_steps:
            return None
        return _Prefixed(self.trace, f"step{self.t}.")

    def encode(self, frame: torch.Tensor) -> torch.Tensor:
        """A real frame ``(B,136)`` in this stream's state coordinates."""
        return self.gen.face.encode(frame, self.ref_pose) if self.gen.cfg.semantic else frame

    def advance(self, teacher: torch.Tensor | None = None) -> torch.Tensor:
        tr = self._tr()
        x = torch.cat([self.s, self.v], -1)                           # (B,2D)
        if tr is not None:
            tr["x"] = x
        xin = self.gen.norm_in(x)
        if self.latent is not None:                                   # noise at head speed (SPEC 9.7)
            z = self.latent.at(self.t)                                 # (B,L)
            if tr is not None:
                tr["latent"] = z
            xin = torch.cat([xin, z], -1)
        g, self.state = self.gen.step(xin, self.state, self.partner, tr)
        g = self.gen.head_map(g)                                       # (B,D)
        if self.activity is not None:                                 # SPEC 9.9: the row's motion level
            e = self.activity.at(self.t + 1)
            g = g * e
            if tr is not None:
                tr["activity"] = e
        if self.gen.cfg.output == "delta":
            raw = self.s_ref + g
        elif self.leak_vec is not None:                                 # mean reversion towards the row's start
            raw = self.s_ref + self.leak_vec * (self.s - self.s_ref) + g
        else:
            raw = self.s + g
        o = self.slow.at(self.t + 1) if self.slow is not None else None     # SPEC 9.8: o_{t+1}
        if self.gen.cfg.semantic:
            f = self.gen.face
            tot = raw if o is None else raw + o
            if self.origin is not None:
                tot = tot + self.origin
            shown, eng = f.bound_state(tot, self.centre)
            self.engaged = self.engaged + eng.long()
            # how far beyond the knees the raw state went, in margins (differentiable: the bound's tanh
            # saturates, so training adds this as a loss to bring streams back, training.horizon)
            u = tot - self.centre
            self.excess = ((torch.relu(u - f.hi) + torch.relu(f.lo - u)) / f.margin).pow(2).sum(-1)
            p_next = f.decode(shown, self.ref_pose, self.ident)
            s_next = shown if o is None else shown - o
            if self.origin is not None:
                s_next = s_next - self.origin
            v_next = s_next - self.s
        else:
            s_next, eng, p_next = raw, None, raw
            shown = s_next
            v_next = g if self.gen.cfg.output == "velocity" else s_next - self.s     # SPEC 4 exactly
        if tr is not None:
            tr["head"], tr["velocity"], tr["pos"] = g, v_next, p_next
            if eng is not None:
                tr["state"], tr["state_vel"], tr["engaged"] = s_next, v_next, eng.float()
            if o is not None:
                tr["slow"], tr["shown"] = o, shown
            elif self.origin is not None:
                tr["shown"] = shown
        if teacher is None:
            self.s, self.v = s_next, v_next
        else:
            shown = self.encode(teacher)
            st = shown if o is None else shown - o
            if self.origin is not None:
                st = st - self.origin
            self.s, self.v = st, st - self.s
        self.shown_v = shown - self.shown
        self.shown = shown
        self.last_state = shown
        self.t += 1
        return p_next



class Latent:
    """The latent input of a stream: standard-normal knots every ``hold`` frames, eased between them with
    smoothstep, ``z_t = scale (k_j + w (k_{j+1} - k_j))``, ``j = t // hold``, ``w = u^2 (3 - 2u)``,
    ``u = (t mod hold) / hold``. Knots come from :func:`latent_normals` of the rows' ``keys`` when given
    (inference, parity with the crate), else from ``torch.randn`` (training)."""

    def __init__(self, rows: int, channels: int, hold: int, device, keys: np.ndarray | None = None,
                 scale: float = 1.0):
        self.rows, self.channels, self.hold, self.device = rows, channels, hold, device
        self.keys = None if keys is None else np.asarray(keys, np.uint64)
        if self.keys is not None and self.keys.shape != (rows,):
            raise ModelConfigError(f"latent keys must be ({rows},) uint64, got {self.keys.shape}")
        self.scale = float(scale)
        self.j = 0
        self.k0, self.k1 = self._knot(0), self._knot(1)

    def _knot(self, j: int) -> torch.Tensor:
        if self.keys is None:
            return torch.randn(self.rows, self.channels, device=self.device)
        return torch.from_numpy(latent_normals(self.keys, j, self.channels)).to(self.device)

    def at(self, t: int) -> torch.Tensor:
        """The latent ``(B, L)`` of step ``t`` (steps are visited in order)."""
        j = t // self.hold
        while self.j < j:
            self.j += 1
            self.k0, self.k1 = self.k1, self._knot(self.j + 1)
        u = (t - j * self.hold) / self.hold
        w = u * u * (3.0 - 2.0 * u)
        return self.scale * (self.k0 + w * (self.k1 - self.k0))


ACTIVITY_DOMAIN = 0xAC71F17E5EED0003
"""Row key of the activity envelope: ``k_a = mix(k ^ ACTIVITY_DOMAIN)``, ``k`` the row's latent key (SPEC 9.9)."""
ACTIVITY_GAIN_RANGE = (0.1, 4.0)
"""The activity gain is clamped into this range (a row never freezes and never runs away)."""


class Activity:
    """The activity envelope of a stream (SPEC 9.9, our addition to the paper): a positive gain ``e_t`` per
    row that multiplies the generator's velocity increment, so a character moves more in some stretches
    (bursts of nods and turns) and less in others, and characters differ in how much they move, as real
    people do (per piece, the 1-frame roll increments' std spreads with a log-sd of 0.45-0.62; within a
    piece the increments' excess kurtosis is 2-4; the generator alone gives every stream the same level).

    ``e_t = clamp(exp(a (sb m + sw u_t) - a^2 sw^2), 0.1, 4)`` (the median row's mean squared gain is 1, so
    the median stream keeps the generator's power per band; rows differ in level by ``exp(a sb m)``):
    ``m ~ N(0, 1)`` the row's level, ``u`` an AR(1) at 25 fps with time constant ``tau`` (``rho =
    exp(-1 / (25 tau))``), stationary from the start (``u_0 ~ N(0, 1)``), ``u_t = rho u_{t-1} +
    sqrt(1 - rho^2) n_t``; ``sb, sw, tau`` the config keys ``activity_between / activity_within /
    activity_tau``, ``a`` the noise setting ``activity`` (0 = off). Draws: :func:`latent_normals` of the key
    ``k_a`` with 2 channels: knot 0 channels 0, 1 are ``m``, ``u_0``; knot ``t >= 1`` channel 0 is ``n_t``
    (channel 1 unused, so no draw is shared). Without keys
    (training) ``torch.randn``. Arithmetic in f64, the gain rounded to f32."""

    def __init__(self, cfg: GenConfig, rows: int, device, keys: np.ndarray | None = None, scale: float = 1.0):
        self.rows, self.device = rows, torch.device(device or "cpu")
        self.keys = None if keys is None else domain_keys(keys, ACTIVITY_DOMAIN)
        a = float(scale)
        self.sb, self.sw = a * float(cfg.activity_between), a * float(cfg.activity_within)
        self.rho = math.exp(-1.0 / (float(cfg.activity_tau) * data.FPS))
        self.inn = math.sqrt(1.0 - self.rho * self.rho)
        self.bias = self.sw ** 2
        first = self._normals(0, 2)
        self.level, self.u = first[:, 0], first[:, 1]
        self.t = 0

    def _normals(self, knot: int, channels: int) -> np.ndarray:
        if self.keys is None:
            return torch.randn(self.rows, channels, dtype=torch.float64).numpy()
        return latent_normals(self.keys, knot, channels).astype(np.float64)

    def at(self, t: int) -> torch.Tensor:
        """The gain ``(B, 1)`` f32 that scales the increment producing frame ``t >= 1`` (visited in order)."""
        while self.t < t:
            self.t += 1
            self.u = self.rho * self.u + self.inn * self._normals(self.t, 2)[:, 0]
        e = np.exp(self.sb * self.level + self.sw * self.u - self.bias)
        e = np.clip(e, *ACTIVITY_GAIN_RANGE).astype(np.float32)
        return torch.from_numpy(e[:, None]).to(self.device)


class _Prefixed:
    """dict view that prefixes keys (``trace["h"] = x`` stores ``step3.h``); values are detached copies."""

    def __init__(self, target: dict, prefix: str):
        self.target, self.prefix = target, prefix

    def __setitem__(self, key: str, value: torch.Tensor):
        self.target[self.prefix + key] = value.detach().clone()
