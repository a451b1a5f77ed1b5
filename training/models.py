"""SUHMo generators, discriminators and the reference inference (SPEC.md sections 4-6).

Notation (shapes on tensor lines): ``B`` rows (pairs: rows ``2i, 2i+1`` are partners), ``K`` observed
frames, ``T`` frames, ``P`` positions (136), ``V`` velocities (136), ``X = [P, V]`` (272) the step input,
``F = [P, V, A]`` (408) the discriminator features (``training.data.derivatives``).

Generators (``build_generator(GenConfig)``), both autoregressive, one frame per step:

- :class:`SuhmoRNN`: init MLP on ``X_0`` -> ``h_0, c_0``; LSTM on ``[X_t, pool_t]``; pair max-pool
  ``pool_{t+1} = max(h_{t+1}, h_{t+1}[partner])``; deep-output MLP (LayerNorm, spectral norm during
  training) on ``[h_{t+1}, X_t]``.
- :class:`SuhmoTransformer`: embedding, post-LN blocks of causal windowed self-attention, batch-cross
  attention to the partner's post-ln1 states, feed-forward; no positional encoding; a KV cache per
  layer bounded to ``context`` tokens equals the full recomputation (:meth:`SuhmoTransformer.full`).

Head (``GenConfig.output``): ``velocity`` (``V_{t+1} = G``, ``P_{t+1} = P_t + V_{t+1}``) or ``delta``
(``P_{t+1} = P_ref + G``, ``V_{t+1} = P_{t+1} - P_t``). Observed frames are teacher forced.

Every generator exposes the same stepping API (used by training, the reference inference and the
fixtures, so they cannot drift apart):

- ``gen(frames_obs (B,K,136), vel0 (B,136), horizon) -> {"pos": (B,K+horizon,136), "recon": (B,K-1,136)}``
- ``gen.begin(frames_obs, vel0, trace=None, trace_steps=0) -> (Stream, recon)``; ``Stream.advance()``
  returns the next free-running frame ``(B,136)``, endlessly.

Discriminators (sizes in :class:`DConfig`, presets :data:`D_PRESETS`), all taking ``features (B,T,408)``
and the observed count ``K``: :class:`FrameD` -> ``(B,T)``, :class:`WindowD` (marginal multi-scale) ->
``(B,)``, :class:`JointWindowD` (pairs, batch-pool) -> ``(B/2,)``.

Reference inference (SPEC.md section 6): :class:`NoiseSettings`, :func:`make_pair`,
:class:`ReferenceAnimator` (one reference, endless ``step()``), :func:`generate` (batched).

``python -m training.models --bench`` times G forward+backward (32 pairs x 45 steps, 1 thread) per
size, the measurement the ``cpu`` presets were chosen by.
"""
from __future__ import annotations

import argparse
import math
import time
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils import parametrize

from training import data
from training import state as face_state

N_COORDS = 136
STEP_IN = 2 * N_COORDS          # X = [P, V]
FEAT = 3 * N_COORDS             # [P, V, A]
KINDS = ("suhmo-rnn", "suhmo-transformer")
VARIANTS = ("gan", "l2", "delta")

#: Size presets per kind. ``paper``: the paper's sizes; ``tiny``: fixtures and tests; ``cpu``: chosen by
#: measurement (``python -m training.models --bench``: G forward+backward, 32 pairs x 45 frames, one
#: thread, minimum of 3, on the shared 2-core dev box under load ~3-5, so absolute values are ~2-3x
#: pessimistic)::
#:
#:     suhmo-rnn  H=12/M=20 (tiny) 0.11 s | 64/64 0.17 s | 128/128 0.29 s | 256/256 0.38-0.72 s | 384 1.4 s
#:     suhmo-transformer E16 L2 (tiny) 0.42 s | E64 L2 F128 0.73-0.96 s | E96 L3 1.5 s | E128 L3 1.4-1.7 s
#:
#: Small sizes are bound by per-step Python/autograd overhead (45 sequential steps), not by FLOPs, so
#: shrinking further buys little. The RNN at 128 and the Transformer at E=64, L=2 are the largest sizes
#: near the floor; at inference they cost ~0.7 M and ~0.5 M multiply-adds per character per frame.
#: ``context`` (Transformer) is the bounded attention window in tokens; it is at least the training
#: length (45 = 5 observed + 40 generated), so training sees exactly the unbounded model.
PRESETS: dict[str, dict[str, dict[str, int]]] = {
    "suhmo-rnn": {
        "paper": {"hidden": 1024, "mlp": 1024},
        "cpu": {"hidden": 128, "mlp": 128},
        "tiny": {"hidden": 12, "mlp": 20},
    },
    "suhmo-transformer": {
        "paper": {"embed": 272, "layers": 6, "heads": 8, "ff": 1024, "head_hidden": 1024, "context": 128},
        "cpu": {"embed": 64, "layers": 2, "heads": 4, "ff": 128, "head_hidden": 128, "context": 64},
        "tiny": {"embed": 16, "layers": 2, "heads": 2, "ff": 24, "head_hidden": 20, "context": 8},
    },
}

_RNN_SIZES = ("hidden", "mlp")
_TF_SIZES = ("embed", "layers", "heads", "ff", "head_hidden", "context")


class ModelConfigError(ValueError):
    """A model configuration or input that cannot work; the message names the fix."""


# --------------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------------
@dataclass
class GenConfig:
    """Generator hyperparameters. Sizes not used by ``kind`` are ignored (and not exported).

    ``output`` is derived from ``variant`` (``delta`` -> ``"delta"``, else ``"velocity"``).
    """

    kind: str = "suhmo-rnn"
    variant: str = "gan"
    pair_mixing: bool = True
    hidden: int = 256           # RNN: LSTM hidden H
    mlp: int = 256              # RNN: deep-output width M
    embed: int = 128            # Transformer: E
    layers: int = 3             # Transformer: L
    heads: int = 4              # Transformer: NH (E % NH == 0)
    ff: int = 256               # Transformer: feed-forward width
    head_hidden: int = 256      # Transformer: head width
    context: int = 64           # Transformer: attention window W (tokens)
    basis: int = 0              # training only: head emits this many motion-basis coefficients (0 = 136 coordinates)
    state: str = "landmarks"    # "landmarks" (136 free coordinates, v1) or "semantic" (pose + modes, SPEC 9)
    modes: int = 0              # semantic: K expression modes (state width 4 + K); 0 for landmarks
    leak: float = 1.0           # semantic velocity head: mean reversion S' = S_ref + leak (S - S_ref) + G (1 = none)
    leak_scale: float | None = None  # semantic velocity head: the log-scale coordinate's own leak (None = leak)
    latent: int = 0             # noise at head speed: L latent channels appended to every step input (0 = none)
    latent_hold: int = 20       # frames between the latent's knots (smoothstep between them; 20 = 0.8 s)
    mode_origin: float = 0.0    # semantic: the mode origin m the model was trained with (SPEC 9.5; 0 = none)
    activity_between: float = 0.0   # semantic: activity (SPEC 9.9): log-sd of a row's motion level (0 = none)
    activity_within: float = 0.0    # semantic: activity: log-sd of the slowly varying motion level in time
    activity_tau: float = 2.0       # semantic: activity: time constant of the level's variation, seconds

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ModelConfigError(f"unknown generator kind {self.kind!r}: use one of {', '.join(KINDS)}")
        if self.variant not in VARIANTS:
            raise ModelConfigError(f"unknown variant {self.variant!r}: use one of {', '.join(VARIANTS)}")
        if not isinstance(self.pair_mixing, bool):
            raise ModelConfigError(f"pair_mixing must be true or false, got {self.pair_mixing!r}")
        for name in _RNN_SIZES + _TF_SIZES:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 65536:
                raise ModelConfigError(f"size {name} must be an integer in 1..65536, got {v!r}")
        if isinstance(self.basis, bool) or not isinstance(self.basis, int) or not 0 <= self.basis <= N_COORDS:
            raise ModelConfigError(f"basis must be an integer in 0..{N_COORDS} (0 = no motion basis), got {self.basis!r}")
        if self.kind == "suhmo-transformer" and self.embed % self.heads:
            raise ModelConfigError(f"embed ({self.embed}) must be a multiple of heads ({self.heads})")
        if self.state not in face_state.STATE_KINDS:
            raise ModelConfigError(f"unknown state {self.state!r}: use one of {', '.join(face_state.STATE_KINDS)}")
        if isinstance(self.modes, bool) or not isinstance(self.modes, int) or not 0 <= self.modes <= N_COORDS:
            raise ModelConfigError(f"modes must be an integer in 0..136, got {self.modes!r}")
        if (self.state == "semantic") != (self.modes > 0):
            raise ModelConfigError(f"state {self.state!r} with modes={self.modes}: a semantic state needs modes "
                                   ">= 1 (K expression modes), the landmark state modes = 0")
        if not (isinstance(self.leak, (int, float)) and 0.5 <= float(self.leak) <= 1.0):
            raise ModelConfigError(f"leak must be a number in [0.5, 1] (1 = plain integration), got {self.leak!r}")
        if self.leak != 1.0 and (self.state != "semantic" or self.variant == "delta"):
            raise ModelConfigError("leak (mean-reverting integration) is for the semantic state's velocity head: "
                                   "use leak 1 for landmark or delta models")
        ls = self.leak_scale
        if ls is not None:
            if isinstance(ls, bool) or not isinstance(ls, (int, float)) or not 0.5 <= float(ls) <= 1.0:
                raise ModelConfigError(f"leak_scale must be a number in [0.5, 1] (absent = leak), got {ls!r}")
            if self.state != "semantic" or self.variant == "delta":
                raise ModelConfigError("leak_scale (the log-scale coordinate's mean reversion) is for the semantic "
                                       "state's velocity head: leave it out for landmark or delta models")
        if self.state == "semantic" and self.basis:
            raise ModelConfigError("the motion basis (basis > 0) is for the landmark state; the semantic state "
                                   "is its own basis: use basis 0")
        for name, lo, hi in (("latent", 0, 64), ("latent_hold", 1, 1000)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ModelConfigError(f"{name} must be an integer in {lo}..{hi}, got {v!r}")
        if self.latent and not self.semantic:
            raise ModelConfigError("the latent noise input (latent > 0) is for the semantic state (SPEC 9.7): "
                                   "use latent 0 for landmark models")
        m = self.mode_origin
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not 0.0 <= float(m) <= 1.0:
            raise ModelConfigError(f"mode_origin must be a number in [0, 1] (0 = none), got {m!r}")
        if m and not self.semantic:
            raise ModelConfigError("mode_origin is for the semantic state (SPEC 9.5): use 0 for landmark models")
        for name, lo, hi in (("activity_between", 0.0, 2.0), ("activity_within", 0.0, 2.0), ("activity_tau", 0.04, 600.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= float(v) <= hi:
                raise ModelConfigError(f"{name} must be a number in [{lo:g}, {hi:g}], got {v!r}")
        if self.has_activity and (not self.semantic or self.output != "velocity"):
            raise ModelConfigError("the activity envelope (activity_between / activity_within > 0, SPEC 9.9) is for "
                                   "semantic models with a velocity head: set both to 0")

    @property
    def semantic(self) -> bool:
        """True for the pose + modes state (SPEC 9)."""
        return self.state == "semantic"

    def leak_vector(self) -> torch.Tensor | None:
        """Per-coordinate mean-reversion factors ``(D,)`` (float64) of a velocity head, or None when every
        coordinate integrates plainly (SPEC 9.5: ``leak`` for all, ``leak_scale`` for the log-scale)."""
        ls = self.leak if self.leak_scale is None else float(self.leak_scale)
        if self.leak == 1.0 and ls == 1.0:
            return None
        v = torch.full((self.width,), float(self.leak), dtype=torch.float64)
        v[2] = ls
        return v

    @property
    def has_activity(self) -> bool:
        """True when the model has an activity envelope (SPEC 9.9)."""
        return bool(self.activity_between or self.activity_within)

    @property
    def width(self) -> int:
        """State width D: 136 (landmarks) or 4 + K (semantic); the step input is 2 D wide."""
        return face_state.POSE + self.modes if self.semantic else N_COORDS

    @property
    def step_in(self) -> int:
        """Width of a step token: ``[S, V]`` (2D) then the latent (L, SPEC 9.7)."""
        return 2 * self.width + self.latent

    @property
    def output(self) -> str:
        """``"delta"`` for the Delta-based baseline, else ``"velocity"``."""
        return "delta" if self.variant == "delta" else "velocity"

    def sizes(self) -> dict[str, int]:
        """The sizes that matter for ``kind``."""
        names = _RNN_SIZES if self.kind == "suhmo-rnn" else _TF_SIZES
        return {n: getattr(self, n) for n in names}

    def to_meta(self) -> dict:
        """SPEC.md section 7 ``config`` object: every size of the kind, ``output``, ``pair_mixing``.
        (``basis`` is not part of it: the export folds the basis into the head, see ``Generator``.)
        Semantic models (SPEC 9) add ``state`` and ``modes``."""
        meta = {**self.sizes(), "output": self.output, "pair_mixing": self.pair_mixing}
        if self.semantic:
            meta.update(state=self.state, modes=self.modes)
            if self.leak != 1.0:
                meta["leak"] = float(self.leak)
            if self.leak_scale is not None:
                meta["leak_scale"] = float(self.leak_scale)
            if self.latent:
                meta.update(latent=self.latent, latent_hold=self.latent_hold)
            if self.mode_origin:
                meta["mode_origin"] = float(self.mode_origin)
            if self.has_activity:
                meta.update(activity_between=float(self.activity_between),
                            activity_within=float(self.activity_within), activity_tau=float(self.activity_tau))
        return meta

    @property
    def head_out(self) -> int:
        """Width of the head's last linear layer during training (``basis`` or the state width)."""
        return self.basis or self.width

    @classmethod
    def from_meta(cls, meta: dict, kind: str | None = None, variant: str | None = None) -> "GenConfig":
        """Inverse of :meth:`to_meta`. ``kind`` / ``variant`` come from the arguments or from the dict
        (a training checkpoint stores them beside the config); a missing variant is ``delta`` for a delta
        head and ``gan`` otherwise. Unknown keys (``ablation``, ...) are ignored."""
        if not isinstance(meta, dict):
            raise ModelConfigError(f"generator config must be a JSON object, got {type(meta).__name__}")
        kind = kind or meta.get("kind")
        if kind not in KINDS:
            raise ModelConfigError(f"generator config has kind {kind!r}: expected one of {', '.join(KINDS)}")
        output = meta.get("output", "velocity")
        if output not in ("velocity", "delta"):
            raise ModelConfigError(f"config output {output!r} is unknown: use velocity or delta")
        variant = variant or meta.get("variant") or ("delta" if output == "delta" else "gan")
        names = _RNN_SIZES if kind == "suhmo-rnn" else _TF_SIZES
        missing = [n for n in names if n not in meta]
        if missing:
            raise ModelConfigError(f"generator config lacks {', '.join(missing)}: re-export the weights")
        pm = meta.get("pair_mixing", True)
        cfg = cls(kind=kind, variant=variant, pair_mixing=pm, basis=int(meta.get("basis", 0)),
                  state=meta.get("state", "landmarks"), modes=int(meta.get("modes", 0)),
                  leak=float(meta.get("leak", 1.0)), leak_scale=meta.get("leak_scale"),
                  latent=int(meta.get("latent", 0)),
                  latent_hold=int(meta.get("latent_hold", 20)),
                  mode_origin=meta.get("mode_origin", 0.0),
                  activity_between=meta.get("activity_between", 0.0),
                  activity_within=meta.get("activity_within", 0.0), activity_tau=meta.get("activity_tau", 2.0),
                  **{n: meta[n] for n in names})
        if cfg.output != output:
            raise ModelConfigError(f"config says output {output!r} but variant {variant!r} implies "
                                   f"{cfg.output!r}: fix the variant or the config")
        return cfg

    @classmethod
    def preset(cls, kind: str, preset: str = "cpu", **overrides) -> "GenConfig":
        """``GenConfig.preset("suhmo-rnn", "cpu", variant="delta")``."""
        if kind not in PRESETS:
            raise ModelConfigError(f"unknown generator kind {kind!r}: use one of {', '.join(KINDS)}")
        if preset not in PRESETS[kind]:
            raise ModelConfigError(f"unknown preset {preset!r}: use one of {', '.join(PRESETS[kind])}")
        return cls(kind=kind, **{**PRESETS[kind][preset], **overrides})


def partner_index(batch: int, pair_mixing: bool, device=None) -> torch.Tensor:
    """``(B,)`` long: ``[1, 0, 3, 2, ...]`` with pair mixing, ``[0, 1, 2, ...]`` without."""
    idx = torch.arange(batch, device=device)
    if not pair_mixing:
        return idx
    if batch % 2:
        raise ModelConfigError(f"pair mixing needs an even batch (rows 2i, 2i+1 are partners), got {batch} "
                               "rows: pass pairs or use pair_mixing=False")
    return idx ^ 1


# --------------------------------------------------------------------------------------------------
# generators: shared rollout
# --------------------------------------------------------------------------------------------------
def check_origins(gen: "Generator", mode_origin: float | None, bound_origin: float) -> tuple[float, float]:
    """Validate the two origin options of a semantic stream (issue 27 item 5; both 0 = SPEC 9.5 exactly).
    ``mode_origin`` None is the model's own (``gen.cfg.mode_origin``, the file's config key; 0 when absent).

    - ``mode_origin`` m in [0, 1]: the generator's own mode coordinates are ``a - m a_0`` (``a_0`` the row's
      start coefficients): 0 = measured from the mean face (as trained, today), 1 = from the row's own start,
      so every face enters the generator as if it were the mean face. The frame shows ``a``.
    - ``bound_origin`` b in [0, 1]: the bound's centre is ``C = [S_0 pose, b a_0]`` instead of
      ``[S_0 pose, 0]``, so the mode knees bound ``a - b a_0``.
    """
    if mode_origin is None:
        mode_origin = float(gen.cfg.mode_origin)
    vals = []
    for name, v in (("mode_origin", mode_origin), ("bound_origin", bound_origin)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) <= 1.0:
            raise ModelConfigError(f"{name} must be a number in [0, 1] (0 = today's behaviour), got {v!r}")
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
            # mode origin (issue 27 item 5, off by default): the generator reads and writes the modes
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


# --------------------------------------------------------------------------------------------------
# noise at head speed (SPEC 9.7)
# --------------------------------------------------------------------------------------------------
_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser (Steele et al. 2014) of ``uint64`` values, elementwise (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = np.asarray(x, np.uint64) + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def domain_keys(keys, domain: int) -> np.ndarray:
    """The keys ``mix(k ^ domain)`` of rows with latent keys ``keys (B,) uint64``: one independent key per
    row for each optional process (the slow layer, SPEC 9.8; the activity envelope, 9.9)."""
    return splitmix64(np.asarray(keys, np.uint64) ^ np.uint64(domain))


def latent_key(seed: int, row: int) -> np.uint64:
    """The latent key of row ``row`` of a run seeded ``seed`` (SPEC 9.7; the crate computes the same)."""
    s = splitmix64(np.array([int(seed) & 0xFFFFFFFFFFFFFFFF], np.uint64))
    with np.errstate(over="ignore"):
        return splitmix64(s + np.uint64(row))[0]


def latent_normals(keys: np.ndarray, knot: int, channels: int) -> np.ndarray:
    """Counter-based standard normals ``(B, L)`` f32: knot ``knot`` of rows with ``keys (B,) uint64``
    (Box-Muller on two SplitMix64 hashes of ``(key, 2 (knot L + c) + {0, 1})``); stateless, so Python
    and the crate draw the same latent for the same key."""
    keys = np.asarray(keys, np.uint64)[:, None]
    idx = np.uint64(knot) * np.uint64(channels) + np.arange(channels, dtype=np.uint64)[None]
    with np.errstate(over="ignore"):
        a = splitmix64(keys ^ splitmix64(np.uint64(2) * idx))
        b = splitmix64(keys ^ splitmix64(np.uint64(2) * idx + np.uint64(1)))
    u1 = ((a >> np.uint64(11)).astype(np.float64) + 0.5) * 2.0 ** -53
    u2 = (b >> np.uint64(11)).astype(np.float64) * 2.0 ** -53
    return (np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)).astype(np.float32)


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


IO_BUFFERS = ("io_shift", "io_scale", "out_scale")   # every generator has them (identity when unset)
IO_KEYS = IO_BUFFERS + ("head_basis",)               # + the motion basis of GenConfig.basis > 0


class Generator(nn.Module):
    """Base of both generators: the rollout of SPEC.md section 4 over ``start`` / ``step``.

    Input/output standardisation (training only, folded into the weights at export): the step input
    ``X = [P, V]`` enters the network as ``(X - io_shift) * io_scale`` and the head output is multiplied
    by ``out_scale``. Positions sit near 0.5 with a spread of ~0.17 while velocities are ~0.004, so
    without it the network barely sees its own velocity and its head must emit values 100x smaller
    than its activations. ``set_io`` sets them from data statistics; the identity (shift 0, scales 1)
    is the default and is what :func:`training.export.load` builds, because :meth:`export_tensors`
    folds the affine maps into the first layers and the head (exact algebra, so the SPEC.md graphs
    and the Rust crate are unchanged).

    Motion basis (``GenConfig.basis = k > 0``, training only): the head's last linear layer emits ``k``
    coefficients and the velocity is ``out_scale * head_basis @ g`` with ``head_basis (136, k)`` the
    leading principal directions of real velocities (``set_basis``), so every generated frame moves
    along coherent face motions (head translation, rotation, scale, mouth, brows, blinks) instead of
    136 independent coordinates. The export folds it as well (``W <- head_basis @ W``): the file has
    the ordinary ``(136, M)`` head.
    """

    cfg: GenConfig

    def _init_io(self) -> None:
        step_in = 2 * self.cfg.width
        self.register_buffer("io_shift", torch.zeros(step_in))
        self.register_buffer("io_scale", torch.ones(step_in))
        # one output scale (landmarks) or one per state coordinate (semantic: pose and modes differ 10x)
        self.register_buffer("out_scale", torch.ones(self.cfg.width) if self.cfg.semantic else torch.ones(()))
        if self.cfg.basis:
            self.register_buffer("head_basis", torch.eye(N_COORDS)[:, :self.cfg.basis].clone())
        if self.cfg.semantic:
            self.face = face_state.FaceState(self.cfg.modes)

    def set_face_model(self, fm: "face_state.FaceModel") -> None:
        """The semantic state's face model (SPEC 9.2): mean shape, modes, bounds."""
        if not self.cfg.semantic:
            raise ModelConfigError("set_face_model needs a generator built with state='semantic'")
        self.face.load_model(fm)

    slow_layer = None
    """The slow layer (SPEC 9.8, ``training.slow.SlowLayer``) or None; not a parameter (fitted, not trained)."""

    def set_slow_layer(self, layer) -> None:
        """Add (or with None remove) the slow layer: its offset is added to every new state before the bound."""
        if layer is not None:
            if not self.cfg.semantic:
                raise ModelConfigError("the slow layer (SPEC 9.8) needs a generator built with state='semantic'")
            layer.validate(self.cfg.width)
        self.slow_layer = layer

    def head_map(self, g: torch.Tensor) -> torch.Tensor:
        """Head output ``(..., head_out)`` -> velocity (or delta) ``(..., 136)``: through the motion basis
        when there is one, then times ``out_scale``."""
        if self.cfg.basis:
            g = g @ self.head_basis.T
        return g * self.out_scale

    def set_basis(self, basis: torch.Tensor) -> None:
        """The motion basis ``(136, basis)``: column ``j`` is the velocity (in units of ``out_scale``)
        that head output ``j = 1`` produces (``training.train.standardise``: principal directions of real
        velocities scaled by their spread)."""
        if not self.cfg.basis:
            raise ModelConfigError("set_basis needs a generator built with GenConfig.basis > 0")
        if tuple(basis.shape) != (N_COORDS, self.cfg.basis) or not torch.isfinite(basis).all():
            raise ModelConfigError(f"motion basis must be finite (136, {self.cfg.basis}), got {tuple(basis.shape)}")
        with torch.no_grad():
            self.head_basis.copy_(basis.float())

    def norm_in(self, x: torch.Tensor) -> torch.Tensor:
        """Raw step inputs ``(..., 272)`` -> what the first layers see."""
        return (x - self.io_shift) * self.io_scale

    def set_io_vectors(self, shift: torch.Tensor, std: torch.Tensor, out_std: torch.Tensor) -> None:
        """Per-coordinate standardisation (semantic state): the step input ``[S, V] (2D)`` enters as
        ``(X - shift) / std`` and the head emits ``out_std (D,)`` units."""
        d = self.cfg.width
        ok = (tuple(shift.shape) == (2 * d,) and tuple(std.shape) == (2 * d,)
              and tuple(out_std.reshape(-1).shape) == (tuple(self.out_scale.reshape(-1).shape)[0],))
        if not ok or not all(torch.isfinite(t).all() for t in (shift, std, out_std)) or \
                float(std.min()) <= 0 or float(out_std.min()) <= 0:
            raise ModelConfigError("set_io_vectors needs finite shift/std (2D,), out_std like out_scale, positive spreads")
        with torch.no_grad():
            self.io_shift.copy_(shift.float())
            self.io_scale.copy_(1.0 / std.float())
            self.out_scale.copy_(out_std.float().reshape(self.out_scale.shape))

    def set_io(self, pos_centre: float, pos_std: float, vel_std: float, out_std: float) -> None:
        """Standardise positions as ``(P - pos_centre) / pos_std``, velocities as ``V / vel_std``, and
        emit head outputs in units of ``out_std`` (all positive finite except the centre)."""
        vals = (pos_centre, pos_std, vel_std, out_std)
        if not all(math.isfinite(v) for v in vals) or min(pos_std, vel_std, out_std) <= 0:
            raise ModelConfigError(f"set_io needs finite statistics and positive spreads, got {vals}")
        d = self.cfg.width
        with torch.no_grad():
            self.io_shift.zero_()
            self.io_shift[:d] = pos_centre
            self.io_scale[:d] = 1.0 / pos_std
            self.io_scale[d:] = 1.0 / vel_std
            self.out_scale.fill_(out_std)

    def io_meta(self) -> dict:
        """The standardisation as plain numbers (recorded in the weights metadata)."""
        if self.cfg.semantic:
            d = self.cfg.width
            return {"shift": self.io_shift[:d].tolist(), "state_std": (1 / self.io_scale[:d]).tolist(),
                    "vel_std": (1 / self.io_scale[d:]).tolist(), "out_std": self.out_scale.tolist(),
                    "basis": 0, "state": "semantic", "modes": self.cfg.modes}
        return {"pos_centre": float(self.io_shift[0]), "pos_std": float(1 / self.io_scale[0]),
                "vel_std": float(1 / self.io_scale[-1]), "out_std": float(self.out_scale),
                "basis": self.cfg.basis}

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """As ``nn.Module.load_state_dict``; a state without the standardisation buffers (exported
        weights, where they are folded, or checkpoints older than them) loads them as the identity."""
        state = dict(state_dict)
        for key in IO_BUFFERS:
            if key not in state:
                state[key] = torch.ones_like(getattr(self, key)) if key != "io_shift" else torch.zeros_like(self.io_shift)
        if self.cfg.semantic:                                         # exported names -> module buffers
            for name, buf in face_state.FaceState.EXPORT.items():
                if name in state:
                    state[f"face.{buf}"] = state.pop(name)
        return super().load_state_dict(state, strict=strict, assign=assign)

    def _input_layers(self) -> list[tuple[str, int]]:  # pragma: no cover - abstract
        """(weight name, first input column of X) of every layer that reads the step input."""
        raise NotImplementedError

    def _fold_io(self, out: dict[str, torch.Tensor]) -> None:
        """Fold ``norm_in`` into the layers reading ``X`` and ``head_map`` into the head (in place):
        ``W (x - m) s + b = (W diag(s)) x + (b - W (m s))``; ``o U (W h + b) = (o U W) h + o U b``."""
        shift = self.io_shift.double()
        scale = self.io_scale.double()
        step_in = 2 * self.cfg.width
        if (bool((shift == 0).all()) and bool((scale == 1).all()) and bool((self.out_scale == 1).all())
                and not self.cfg.basis):
            return
        for wname, col in self._input_layers():
            bname = wname.replace("weight_ih", "bias_ih").replace(".weight", ".bias")
            w = out[wname].double()
            wx = w[:, col:col + step_in]
            b = out[bname].double() - wx @ (shift * scale)
            w = w.clone()
            w[:, col:col + step_in] = wx * scale[None, :]
            out[wname], out[bname] = w.float().contiguous(), b.float().contiguous()
        hw, hb = self._head_names()
        o = self.out_scale.double().reshape(-1)                       # (1,) or (D,)
        w, b = out[hw].double(), out[hb].double()
        if self.cfg.basis:                                            # (basis, M) -> (136, M)
            w, b = self.head_basis.double() @ w, self.head_basis.double() @ b
        out[hw] = (w * o[:, None]).float().contiguous()
        out[hb] = (b * o).float().contiguous()

    def unfold_io(self, out: dict[str, torch.Tensor]) -> None:
        """The inverse of :meth:`_fold_io` (in place) with this generator's standardisation buffers: the
        exported tensors ``out`` become the weights that, read through ``norm_in`` and ``head_map``,
        compute what the exported ones do (``--init-from`` a weights file). Motion bases cannot be undone."""
        if self.cfg.basis:
            raise ModelConfigError("a generator with a motion basis cannot be unfolded from exported weights")
        shift = self.io_shift.double()
        scale = self.io_scale.double()
        step_in = 2 * self.cfg.width
        for wname, col in self._input_layers():
            bname = wname.replace("weight_ih", "bias_ih").replace(".weight", ".bias")
            w = out[wname].double().clone()
            wx = w[:, col:col + step_in] / scale[None, :]
            b = out[bname].double() + wx @ (shift * scale)
            w[:, col:col + step_in] = wx
            out[wname], out[bname] = w.float().contiguous(), b.float().contiguous()
        hw, hb = self._head_names()
        o = self.out_scale.double().reshape(-1)
        out[hw] = (out[hw].double() / o[:, None]).float().contiguous()
        out[hb] = (out[hb].double() / o).float().contiguous()

    def start(self, x0, partner, trace):  # pragma: no cover - abstract
        raise NotImplementedError

    def step(self, x, state, partner, trace):  # pragma: no cover - abstract
        raise NotImplementedError

    def tensor_names(self) -> list[str]:  # pragma: no cover - abstract
        raise NotImplementedError

    def head_layers(self) -> tuple[nn.LayerNorm, nn.Module]:  # pragma: no cover - abstract
        """The LayerNorm that feeds the output head and the head's final linear layer."""
        raise NotImplementedError

    def export_tensors(self) -> dict[str, torch.Tensor]:
        """The SPEC.md tensors by name, spectral norm folded (``W / sigma`` with the current power
        iteration vectors, as in eval mode) and the input/output standardisation folded
        (:meth:`_fold_io`), detached f32 contiguous copies."""
        was = self.training
        self.eval()
        try:
            with torch.no_grad():
                out = {}
                for name in self.tensor_names():
                    obj = self
                    for part in name.split("."):
                        obj = getattr(obj, part)
                    out[name] = obj.detach().to(torch.float32).contiguous().clone()
                self._fold_io(out)
                out = {k: v.cpu() for k, v in out.items()}                # the writers read host memory
                if self.cfg.semantic:
                    out.update(self.face.export())
                if self.slow_layer is not None:
                    out.update(self.slow_layer.tensors())
        finally:
            self.train(was)
        return out

    def begin(self, frames_obs: torch.Tensor, vel0: torch.Tensor, trace: dict | None = None,
              trace_steps: int = 0, ref: torch.Tensor | None = None, latent_keys: np.ndarray | None = None,
              latent_scale: float = 1.0, slow_scale: float = 1.0, mode_origin: float | None = None,
              bound_origin: float = 0.0, activity_scale: float = 1.0) -> tuple[Stream, torch.Tensor]:
        """Teacher-force the observed frames: ``frames_obs (B,K,136)``, ``vel0 (B,136)`` ->
        (a :class:`Stream` positioned at frame ``K-1``, ``recon (B,K-1,136)``). ``ref (B,136)``: each
        row's reference face for the semantic state's pose (SPEC 9.5; default frame 0; ignored by the
        landmark state). ``latent_keys (B,) uint64`` / ``latent_scale``: the latent of a latent model
        (SPEC 9.7; no keys = ``torch.randn`` knots, as in training). The stream's ``states`` list holds
        the state of every frame so far. ``mode_origin``, ``bound_origin``: see :func:`check_origins`."""
        _check_inputs(frames_obs, vel0)
        b, k, _ = frames_obs.shape
        if ref is not None and tuple(ref.shape) != (b, N_COORDS):
            raise ModelConfigError(f"ref must be ({b}, 136) reference faces, got {tuple(ref.shape)}")
        s = Stream(self, frames_obs[:, 0], vel0, trace, trace_steps, ref=ref, latent_keys=latent_keys,
                   latent_scale=latent_scale, slow_scale=slow_scale, mode_origin=mode_origin,
                   bound_origin=bound_origin, activity_scale=activity_scale)
        s.states = [s.shown]
        s.recon_states = []
        recon = []
        for t in range(1, k):
            recon.append(s.advance(teacher=frames_obs[:, t]))
            s.recon_states.append(s.last_state)
            s.states.append(s.shown)
        rec = torch.stack(recon, 1) if recon else frames_obs.new_zeros(b, 0, N_COORDS)
        return s, rec

    def forward(self, frames_obs: torch.Tensor, vel0: torch.Tensor, horizon: int,
                ref: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """``frames_obs (B,K,136)`` normalised, ``vel0 (B,136)`` -> ``pos (B,K+horizon,136)`` (the observed
        frames then ``horizon`` free-running ones), ``recon (B,K-1,136)`` (one-step predictions of
        observed frames ``1..K-1``), ``state (B,K+horizon,D)`` (the state of every frame: the observed
        ones encoded; equal to ``pos`` for the landmark state), ``state_vel0 (B,D)`` and
        ``engaged (B,)`` (steps on which the bound engaged). ``ref``: see :meth:`begin`. Differentiable."""
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 0:
            raise ModelConfigError(f"horizon must be an integer >= 0, got {horizon!r}")
        with parametrize.cached():                                      # spectral norm once per rollout
            s, rec = self.begin(frames_obs, vel0, ref=ref)
            v0 = s.v if frames_obs.shape[1] == 1 else None
            gen, states = [], list(s.states)
            for _ in range(horizon):
                gen.append(s.advance())
                states.append(s.shown)
        pos = torch.cat([frames_obs, torch.stack(gen, 1)], 1) if gen else frames_obs
        out = {"pos": pos, "recon": rec, "state": torch.stack(states, 1), "engaged": s.engaged}
        out["state_vel0"] = v0 if v0 is not None else self.state_vel0(frames_obs[:, 0], vel0, ref)
        return out

    def state_vel0(self, p0: torch.Tensor, vel0: torch.Tensor, ref: torch.Tensor | None = None) -> torch.Tensor:
        """The initial state velocity ``(B,D)`` of rows starting at ``p0`` with landmark velocity ``vel0``."""
        if not self.cfg.semantic:
            return vel0
        rp = self.face.pose(p0 if ref is None else ref)
        return self.face.encode(p0, rp) - self.face.encode(p0 - vel0, rp)

    def encode_window(self, pos: torch.Tensor, vel0: torch.Tensor, ref: torch.Tensor | None = None
                      ) -> tuple[torch.Tensor, torch.Tensor]:
        """Real windows ``pos (B,T,136)``, ``vel0 (B,136)`` -> their states ``(B,T,D)`` and initial state
        velocity ``(B,D)`` (identity for the landmark state): the D's view of real data."""
        if not self.cfg.semantic:
            return pos, vel0
        rp = self.face.pose(pos[:, 0] if ref is None else ref)
        return self.face.encode(pos, rp[:, None]), self.state_vel0(pos[:, 0], vel0, ref)


def _check_inputs(frames_obs, vel0):
    if not isinstance(frames_obs, torch.Tensor) or frames_obs.dim() != 3 or frames_obs.shape[-1] != N_COORDS \
            or frames_obs.shape[0] < 1 or frames_obs.shape[1] < 1:
        shape = tuple(frames_obs.shape) if isinstance(frames_obs, torch.Tensor) else type(frames_obs).__name__
        raise ModelConfigError(f"frames_obs must be a tensor (B>=1, K>=1, 136), got {shape}")
    if not isinstance(vel0, torch.Tensor) or tuple(vel0.shape) != (frames_obs.shape[0], N_COORDS):
        shape = tuple(vel0.shape) if isinstance(vel0, torch.Tensor) else type(vel0).__name__
        raise ModelConfigError(f"vel0 must be a tensor ({frames_obs.shape[0]}, 136), got {shape}")


def _lin(n_in: int, n_out: int) -> nn.Linear:
    return nn.Linear(n_in, n_out)


# --------------------------------------------------------------------------------------------------
# SUHMo-RNN
# --------------------------------------------------------------------------------------------------
class SuhmoRNN(Generator):
    """SUHMo-RNN (SPEC.md 4.1). Sizes ``hidden`` H, ``mlp`` M.

    State: ``(h (B,H), c (B,H), pool (B,H))``. ``spectral_norm=True`` parametrizes ``out.fc1..fc3``
    (training); exported weights are folded, so ``export.load`` builds with ``spectral_norm=False``.
    Trace stages: ``step0.h0``, ``step0.c0``, ``step0.pool0`` then per step ``x``, ``pool`` (the pool fed
    to this step), ``h``, ``c``, ``out_fc1``, ``out_ln1``, ``out_fc2``, ``out_ln2`` (LayerNorm outputs,
    before the LeakyReLU), ``head``, ``velocity``, ``pos``.
    """

    def __init__(self, cfg: GenConfig, spectral_norm: bool = True):
        super().__init__()
        if cfg.kind != "suhmo-rnn":
            raise ModelConfigError(f"SuhmoRNN needs kind suhmo-rnn, got {cfg.kind}")
        self.cfg = cfg
        h, m = cfg.hidden, cfg.mlp
        step_in = cfg.step_in                                         # X = [S, V, z]
        self.init = nn.Module()
        self.init.fc1 = _lin(2 * cfg.width, 2 * h)                     # the start token [S, V]
        self.init.fc2 = _lin(2 * h, 2 * h)
        self.lstm = nn.LSTMCell(step_in + h, h)
        self.out = nn.Module()
        self.out.fc1 = _lin(h + step_in, m)
        self.out.ln1 = nn.LayerNorm(m, eps=1e-5)
        self.out.fc2 = _lin(m, m)
        self.out.ln2 = nn.LayerNorm(m, eps=1e-5)
        self.out.fc3 = _lin(m, cfg.head_out)
        self._init_io()
        if spectral_norm:
            sn = torch.nn.utils.parametrizations.spectral_norm
            for name in ("fc1", "fc2", "fc3"):
                setattr(self.out, name, sn(getattr(self.out, name)))

    def tensor_names(self) -> list[str]:
        names = [f"init.{l}.{p}" for l in ("fc1", "fc2") for p in ("weight", "bias")]
        names += ["lstm.weight_ih", "lstm.weight_hh", "lstm.bias_ih", "lstm.bias_hh"]
        names += [f"out.{l}.{p}" for l in ("fc1", "ln1", "fc2", "ln2", "fc3") for p in ("weight", "bias")]
        return names

    def head_layers(self) -> tuple[nn.LayerNorm, nn.Module]:
        return self.out.ln2, self.out.fc3

    def _head_names(self) -> tuple[str, str]:
        return "out.fc3.weight", "out.fc3.bias"

    def _input_layers(self) -> list[tuple[str, int]]:
        return [("init.fc1.weight", 0), ("lstm.weight_ih", 0), ("out.fc1.weight", self.cfg.hidden)]

    def start(self, x0, partner, trace):
        hd = self.cfg.hidden
        z = self.init.fc2(F.relu(self.init.fc1(x0)))                  # (B,2H)
        h, c = z[:, :hd], z[:, hd:]                                    # (B,H) each
        pool = torch.maximum(h, h[partner])                            # (B,H)
        if trace is not None:
            trace["h0"], trace["c0"], trace["pool0"] = h, c, pool
        return h, c, pool

    def step(self, x, state, partner, trace):
        h, c, pool = state
        h, c = self.lstm(torch.cat([x, pool], -1), (h, c))             # (B,H) each
        pool_next = torch.maximum(h, h[partner])
        a1 = self.out.fc1(torch.cat([h, x], -1))                       # (B,M)
        n1 = self.out.ln1(a1)
        a2 = self.out.fc2(F.leaky_relu(n1, 0.01))                      # (B,M)
        n2 = self.out.ln2(a2)
        g = self.out.fc3(F.leaky_relu(n2, 0.01))                       # (B,136)
        if trace is not None:
            trace["pool"], trace["h"], trace["c"] = pool, h, c
            trace["out_fc1"], trace["out_ln1"], trace["out_fc2"], trace["out_ln2"] = a1, n1, a2, n2
        return g, (h, c, pool_next)


# --------------------------------------------------------------------------------------------------
# SUHMo-Transformer
# --------------------------------------------------------------------------------------------------
class Attention(nn.Module):
    """Multi-head attention with explicit ``q, k, v, out`` Linear(E -> E) (no packed weights).

    ``attend(q_in (B,Tq,E), k_in, v_in (B,Tk,E) already projected, mask (Tq,Tk) bool True = allowed)``:
    heads split in order, ``softmax(q k^T / sqrt(E/NH))``, heads concatenated, ``out`` projection.
    """

    def __init__(self, embed: int, heads: int):
        super().__init__()
        self.heads, self.hd = heads, embed // heads
        self.q, self.k, self.v, self.out = (_lin(embed, embed) for _ in range(4))

    def split(self, x: torch.Tensor) -> torch.Tensor:
        """(B,T,E) -> (B,NH,T,hd)."""
        b, t, _ = x.shape
        return x.view(b, t, self.heads, self.hd).transpose(1, 2)

    def attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None):
        """q (B,NH,Tq,hd), k, v (B,NH,Tk,hd) -> (B,Tq,E) after the out projection.

        ``softmax(q k^T / sqrt(hd) + mask) v`` (PyTorch's fused ``scaled_dot_product_attention``, the
        same formula as :meth:`attend_naive`)."""
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)    # (B,NH,Tq,hd)
        b, _, tq, _ = o.shape
        return self.out(o.transpose(1, 2).reshape(b, tq, self.heads * self.hd))

    def attend_naive(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None):
        """Reference of :meth:`attend`, written out."""
        s = q @ k.transpose(-1, -2) / math.sqrt(self.hd)               # (B,NH,Tq,Tk)
        if mask is not None:
            s = s.masked_fill(~mask, float("-inf"))
        o = torch.softmax(s, -1) @ v                                   # (B,NH,Tq,hd)
        b, _, tq, _ = o.shape
        return self.out(o.transpose(1, 2).reshape(b, tq, self.heads * self.hd))


class Block(nn.Module):
    """Post-LN block: self-attention, batch-cross attention to the partner's post-ln1 states, FF."""

    def __init__(self, cfg: GenConfig):
        super().__init__()
        e = cfg.embed
        self.self_attn = Attention(e, cfg.heads)
        self.ln1 = nn.LayerNorm(e, eps=1e-5)
        self.cross_attn = Attention(e, cfg.heads)
        self.ln2 = nn.LayerNorm(e, eps=1e-5)
        self.ff1 = _lin(e, cfg.ff)
        self.ff2 = _lin(cfg.ff, e)
        self.ln3 = nn.LayerNorm(e, eps=1e-5)


def band_mask(t_q: int, t_k: int, window: int, device=None) -> torch.Tensor:
    """(Tq,Tk) bool: query ``i`` (absolute position ``Tk - Tq + i``) sees keys ``j`` with
    ``pos - window < j <= pos`` (causal, bounded to ``window`` tokens)."""
    qi = torch.arange(t_q, device=device)[:, None] + (t_k - t_q)
    kj = torch.arange(t_k, device=device)[None, :]
    return (kj <= qi) & (kj > qi - window)


class SuhmoTransformer(Generator):
    """SUHMo-Transformer (SPEC.md 4.2). Sizes ``embed`` E, ``layers`` L, ``heads`` NH, ``ff``,
    ``head_hidden`` M, ``context`` W.

    State: per layer a dict of the last ``W`` tokens' self keys/values ``sk, sv`` and cross keys/values
    ``ck, cv`` (projections of the PARTNER's post-ln1 states), each ``(B,NH,n,hd)``, plus the fused
    projection weights of the rollout. Trace stages per step: ``x``, ``embed``, ``block{l}.self_attn``, ``block{l}.ln1``,
    ``block{l}.cross_attn``, ``block{l}.ln2``, ``block{l}.ff1`` (before the LeakyReLU),
    ``block{l}.ff2``, ``block{l}.ln3``, ``head_fc1``, ``head_ln`` (before the LeakyReLU), ``head``,
    ``velocity``, ``pos``.
    """

    def __init__(self, cfg: GenConfig, spectral_norm: bool = True):
        super().__init__()
        del spectral_norm   # not used by this kind (accepted so both kinds build alike)
        if cfg.kind != "suhmo-transformer":
            raise ModelConfigError(f"SuhmoTransformer needs kind suhmo-transformer, got {cfg.kind}")
        self.cfg = cfg
        self.embed = _lin(cfg.step_in, cfg.embed)
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.layers))
        self.head = nn.Module()
        self.head.fc1 = _lin(cfg.embed, cfg.head_hidden)
        self.head.ln = nn.LayerNorm(cfg.head_hidden, eps=1e-5)
        self.head.fc2 = _lin(cfg.head_hidden, cfg.head_out)
        self._init_io()

    def tensor_names(self) -> list[str]:
        wb = ("weight", "bias")
        names = [f"embed.{p}" for p in wb]
        for l in range(self.cfg.layers):
            for a in ("self_attn", "cross_attn"):
                names += [f"blocks.{l}.{a}.{m}.{p}" for m in ("q", "k", "v", "out") for p in wb]
            names += [f"blocks.{l}.{m}.{p}" for m in ("ln1", "ln2", "ff1", "ff2", "ln3") for p in wb]
        names += [f"head.{m}.{p}" for m in ("fc1", "ln", "fc2") for p in wb]
        return names

    def head_layers(self) -> tuple[nn.LayerNorm, nn.Module]:
        return self.head.ln, self.head.fc2

    def _head_names(self) -> tuple[str, str]:
        return "head.fc2.weight", "head.fc2.bias"

    def _input_layers(self) -> list[tuple[str, int]]:
        return [("embed.weight", 0)]

    def _head(self, x, trace):
        a = self.head.fc1(x)
        n = self.head.ln(a)
        g = self.head.fc2(F.leaky_relu(n, 0.2))
        if trace is not None:
            trace["head_fc1"], trace["head_ln"] = a, n
        return g

    def full(self, xs: torch.Tensor, zs: torch.Tensor | None = None) -> torch.Tensor:
        """Full recomputation with the band mask: raw step inputs ``xs (B,T,272)`` (and the latent
        ``zs (B,T,L)`` of a latent model) -> head outputs ``(B,T,136)`` (after ``out_scale``); row ``t``
        is what :meth:`step` returns at frame ``t`` (the reference for the KV cache, and the causality
        tests)."""
        b, t, _ = xs.shape
        partner = partner_index(b, self.cfg.pair_mixing, xs.device)
        mask = band_mask(t, t, self.cfg.context, xs.device)
        xin = self.norm_in(xs)
        if self.cfg.latent:
            if zs is None or tuple(zs.shape) != (b, t, self.cfg.latent):
                raise ModelConfigError(f"a latent model's full() needs zs ({b}, {t}, {self.cfg.latent})")
            xin = torch.cat([xin, zs], -1)
        x = self.embed(xin)                                            # (B,T,E)
        for blk in self.blocks:
            sa = blk.self_attn
            x = blk.ln1(x + sa.attend(sa.split(sa.q(x)), sa.split(sa.k(x)), sa.split(sa.v(x)), mask))
            ca, xp = blk.cross_attn, x[partner]
            y = blk.ln2(x + ca.attend(ca.split(ca.q(x)), ca.split(ca.k(xp)), ca.split(ca.v(xp)), mask))
            x = blk.ln3(y + blk.ff2(F.leaky_relu(blk.ff1(y), 0.2)))
        return self.head_map(self._head(x, None))

    def start(self, x0, partner, trace):
        # per layer: fused projection weights (one matmul for self q/k/v, one for cross k/v) and the cache
        state = []
        for blk in self.blocks:
            sa, ca = blk.self_attn, blk.cross_attn
            state.append({
                "w_qkv": torch.cat([sa.q.weight, sa.k.weight, sa.v.weight]),
                "b_qkv": torch.cat([sa.q.bias, sa.k.bias, sa.v.bias]),
                "w_kv": torch.cat([ca.k.weight, ca.v.weight]), "b_kv": torch.cat([ca.k.bias, ca.v.bias]),
            })
        return state

    def step(self, x, state, partner, trace):
        """One token per row: ``x (B,272)`` -> head output ``(B,136)``. The cache of layer ``l`` holds
        the self keys/values of the row's last ``W`` tokens (``sk, sv``) and the cross keys/values of
        its PARTNER's last ``W`` post-ln1 states (``ck, cv``), each ``(B,NH,n<=W,hd)``."""
        w, e = self.cfg.context, self.cfg.embed

        def push(old, new):                                            # append, keep the last W tokens
            full = new if old is None else torch.cat([old, new], 2)
            return full[:, :, -w:] if full.shape[2] > w else full

        h = self.embed(x)[:, None]                                     # (B,1,E)
        if trace is not None:
            trace["embed"] = h[:, 0]
        new_state = []
        for l, blk in enumerate(self.blocks):
            st = state[l]
            sa, ca = blk.self_attn, blk.cross_attn
            q, k, v = F.linear(h, st["w_qkv"], st["b_qkv"]).split(e, -1)          # (B,1,E) each
            sk, sv = push(st.get("sk"), sa.split(k)), push(st.get("sv"), sa.split(v))
            a = sa.attend(sa.split(q), sk, sv, None)                   # (B,1,E)
            h1 = blk.ln1(h + a)
            k, v = F.linear(h1[partner], st["w_kv"], st["b_kv"]).split(e, -1)     # partner's keys/values
            ck, cv = push(st.get("ck"), ca.split(k)), push(st.get("cv"), ca.split(v))
            c = ca.attend(ca.split(ca.q(h1)), ck, cv, None)
            h2 = blk.ln2(h1 + c)
            f1 = blk.ff1(h2)
            f2 = blk.ff2(F.leaky_relu(f1, 0.2))
            h = blk.ln3(h2 + f2)
            new_state.append({**st, "sk": sk, "sv": sv, "ck": ck, "cv": cv})
            if trace is not None:
                p = f"block{l}."
                for name, val in (("self_attn", a), ("ln1", h1), ("cross_attn", c), ("ln2", h2),
                                  ("ff1", f1), ("ff2", f2), ("ln3", h)):
                    trace[p + name] = val[:, 0]
        return self._head(h[:, 0], trace), new_state


def build_generator(cfg: GenConfig, spectral_norm: bool = True) -> Generator:
    """:class:`SuhmoRNN` or :class:`SuhmoTransformer` for ``cfg.kind`` (f32, CPU, train mode)."""
    if not isinstance(cfg, GenConfig):
        raise ModelConfigError(f"build_generator needs a GenConfig, got {type(cfg).__name__}")
    cls = SuhmoRNN if cfg.kind == "suhmo-rnn" else SuhmoTransformer
    return cls(cfg, spectral_norm=spectral_norm)


# --------------------------------------------------------------------------------------------------
# discriminators
# --------------------------------------------------------------------------------------------------
@dataclass
class DConfig:
    """Discriminator sizes and window sampling.

    ``feature_scale``: fixed multipliers of the ``(pos, vel, acc)`` blocks before every D (velocities
    and accelerations are 100x smaller than positions; this is our choice, the paper feeds raw values).
    Windows: widths ``scales`` clipped to ``T``; ``n_windows`` (start, width) pairs drawn per call from
    discrete uniform distributions (paper); ``exhaustive=True`` enumerates every width with starts
    ``0, w/2, 2(w/2), ...`` (authors' code); ``single_scale=True`` ("w/o window-based D") uses the one
    window ``(0, T)``.
    """

    hidden: int = 128            # window D LSTM encoder width
    frame_hidden: int = 128      # frame D MLP width
    scales: tuple[int, ...] = (5, 10, 20, 40)
    n_windows: int = 4
    exhaustive: bool = False
    single_scale: bool = False
    feature_scale: tuple[float, float, float] = (1.0, 10.0, 10.0)
    width: int = N_COORDS        # state width D of the features [S, V, A] (136 landmarks, 4 + K semantic)

    @property
    def landmarks(self) -> bool:
        """True for the landmark state: the features get the face-shape block (136 more channels)."""
        return self.width == N_COORDS

    @property
    def d_in(self) -> int:
        """What every D's first layer reads: ``3 D`` standardised features (+ 136 face-shape channels
        for the landmark state)."""
        return 3 * self.width + (N_COORDS if self.landmarks else 0)

    def __post_init__(self):
        self.scales = tuple(int(s) for s in self.scales)
        if isinstance(self.width, bool) or not isinstance(self.width, int) or not 5 <= self.width <= N_COORDS:
            raise ModelConfigError(f"DConfig.width must be an integer in 5..136, got {self.width!r}")
        for name in ("hidden", "frame_hidden", "n_windows"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ModelConfigError(f"DConfig.{name} must be an integer >= 1, got {v!r}")
        if not self.scales or min(self.scales) < 2:
            raise ModelConfigError(f"DConfig.scales must be window widths >= 2, got {self.scales}")
        if len(self.feature_scale) != 3 or not all(math.isfinite(f) and f > 0 for f in self.feature_scale):
            raise ModelConfigError(f"DConfig.feature_scale needs 3 positive numbers, got {self.feature_scale}")

    @classmethod
    def preset(cls, preset: str = "cpu", **overrides) -> "DConfig":
        if preset not in D_PRESETS:
            raise ModelConfigError(f"unknown discriminator preset {preset!r}: use one of {', '.join(D_PRESETS)}")
        return cls(**{**D_PRESETS[preset], **overrides})


D_PRESETS: dict[str, dict[str, int]] = {
    "paper": {"hidden": 1024, "frame_hidden": 1024},
    "cpu": {"hidden": 128, "frame_hidden": 128},
    "tiny": {"hidden": 16, "frame_hidden": 16},
}


def sample_windows(t: int, cfg: DConfig, generator: torch.Generator | None = None) -> list[tuple[int, int]]:
    """(start, width) windows of a sequence of ``t`` frames, per :class:`DConfig` (see there)."""
    if t < 1:
        raise ModelConfigError(f"discriminator needs at least one frame, got T={t}")
    if cfg.single_scale:
        return [(0, t)]
    widths = [w for w in cfg.scales if w <= t] or [t]
    if cfg.exhaustive:
        return [(s, w) for w in widths for s in range(0, t - w + 1, max(1, w // 2))]
    out = []
    for _ in range(cfg.n_windows):
        w = widths[int(torch.randint(len(widths), (1,), generator=generator))]
        s = int(torch.randint(t - w + 1, (1,), generator=generator))
        out.append((s, w))
    return out


def _check_features(feats, observed: int, pairs: bool = False, width: int = N_COORDS):
    if not isinstance(feats, torch.Tensor) or feats.dim() != 3 or feats.shape[-1] != 3 * width or feats.shape[1] < 1:
        shape = tuple(feats.shape) if isinstance(feats, torch.Tensor) else type(feats).__name__
        raise ModelConfigError(f"discriminator features must be (B, T>=1, {3 * width}) = cat(state, vel, acc), "
                               f"got {shape}")
    if isinstance(observed, bool) or not isinstance(observed, int) or not 1 <= observed <= feats.shape[1]:
        raise ModelConfigError(f"observed count K must be an integer in 1..T={feats.shape[1]}, got {observed!r}")
    if pairs and feats.shape[0] % 2:
        raise ModelConfigError(f"the joint D needs pairs (an even batch), got {feats.shape[0]} rows")


def face_shape(pos: torch.Tensor) -> torch.Tensor:
    """Per-frame shape of ``pos (..., 136)``: the 68 points minus their centroid, divided by their RMS
    distance to it (translation and scale removed, rotation kept): ``(..., 136)``."""
    p = pos.unflatten(-1, (68, 2))
    c = p - p.mean(-2, keepdim=True)
    r = c.pow(2).sum(-1).mean(-1, keepdim=True).clamp_min(1e-12).sqrt()
    return (c / r[..., None]).flatten(-2)


D_IN = FEAT + N_COORDS          # landmark state: what every D's first layer reads, [P, V, A, shape(P)]


def feature_stats(feats: torch.Tensor) -> dict[str, torch.Tensor]:
    """``feats (N, T, 3D)`` real features -> the buffers of :class:`_Scaled`: per-channel means; for the
    landmark state (D = 136) per-block ``1 / std`` of ``[P, V, A]`` and the per-channel mean and
    ``1 / std`` of the face shape; for the semantic state per-channel ``1 / std`` (pose and modes have
    spreads 10x apart, and each coordinate is a meaning of its own)."""
    d = feats.shape[-1] // 3
    f = feats.reshape(-1, 3 * d).double()
    mean = f.mean(0)
    if d != N_COORDS:
        return {"feat_mean": mean.float(), "feat_inv_std": (1.0 / f.std(0).clamp_min(1e-6)).float()}
    std = (f - mean).view(-1, 3, N_COORDS).pow(2).mean((0, 2)).sqrt().clamp_min(1e-6)   # (3,)
    shp = face_shape(f[:, :N_COORDS])
    return {"feat_mean": mean.float(), "feat_inv_std": (1.0 / std).float().repeat_interleave(N_COORDS),
            "shape_mean": shp.mean(0).float(), "shape_inv_std": (1.0 / shp.std(0).clamp_min(1e-4)).float()}


class _Scaled(nn.Module):
    """Feature standardisation in front of every D: ``[(f - feat_mean) * feat_inv_std, shape]`` (544).

    ``f = [P, V, A]`` (408) gets the per-channel mean and ONE spread per block (positions, velocities,
    accelerations), so each block keeps its geometry; ``shape = (face_shape(P) - shape_mean) *
    shape_inv_std`` per channel. Raw positions sit at ~0.5 with a spread of ~0.17 (mostly the
    translation augmentation) and velocities at ~0.004; an MLP on raw values learns the position
    offset first and stays blind to scale and shape (measured: a D trained on raw features scored real
    faces enlarged 1.5x above real ones). The shape block shows a deformation of the face directly, in
    units of each landmark's natural variation. Default (no statistics set): means 0, the fixed block
    multipliers ``DConfig.feature_scale`` and unit shape scale. Training sets them from real windows
    (:func:`feature_stats`, :meth:`load_feature_stats`); they are stored in the D state (persistent buffers).
    """

    def __init__(self, cfg: DConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.width
        scale = torch.tensor(cfg.feature_scale, dtype=torch.float32).repeat_interleave(d)
        self.register_buffer("feat_mean", torch.zeros(3 * d))
        self.register_buffer("feat_inv_std", scale)
        if cfg.landmarks:
            self.register_buffer("shape_mean", torch.zeros(N_COORDS))
            self.register_buffer("shape_inv_std", torch.ones(N_COORDS))

    def load_feature_stats(self, stats: dict[str, torch.Tensor]) -> None:
        """Copy :func:`feature_stats` output into the buffers (one computation shared by every D)."""
        with torch.no_grad():
            for name, value in stats.items():
                getattr(self, name).copy_(value)

    def standardise(self, feats: torch.Tensor) -> torch.Tensor:
        """``(B, T, 408)`` -> ``(B, T, 544)`` (landmarks); ``(B, T, 3D)`` -> ``(B, T, 3D)`` (semantic)."""
        z = (feats - self.feat_mean) * self.feat_inv_std
        if not self.cfg.landmarks:
            return z
        shp = (face_shape(feats[..., :N_COORDS]) - self.shape_mean) * self.shape_inv_std
        return torch.cat([z, shp], -1)


class FrameD(_Scaled):
    """Frame discriminator: MLP ``544 -> fh -> fh -> 1`` (LeakyReLU 0.2) on the standardised features of
    every frame (``_Scaled``): ``(B,T)``."""

    def __init__(self, cfg: DConfig):
        super().__init__(cfg)
        fh = cfg.frame_hidden
        self.net = nn.Sequential(_lin(cfg.d_in, fh), nn.LeakyReLU(0.2), _lin(fh, fh), nn.LeakyReLU(0.2), _lin(fh, 1))

    def forward(self, feats: torch.Tensor, observed: int) -> torch.Tensor:
        _check_features(feats, observed, width=self.cfg.width)
        return self.net(self.standardise(feats)).squeeze(-1)           # (B,T)


class WindowD(_Scaled):
    """Marginal multi-scale window D ``D_S``: the mean of ``D_M`` over windows (one network, all scales).

    ``D_M(slice s..s+w) = lin(e) + (s+1)^(-1/beta) * <e, proj(o)>`` with ``e`` the LSTM(544 -> hidden)
    encoding (last hidden state, zero initial state) of the slice, ``o`` the encoding of the observed
    frames ``0..K-1``, ``beta = softplus(beta_raw) > 0`` learned (SUHMO.md section 5; the start is
    counted from 1 so that a slice starting at frame 0 has a finite weight 1).
    """

    pairs = False

    def __init__(self, cfg: DConfig):
        super().__init__(cfg)
        self.encoder = nn.LSTM(cfg.d_in, cfg.hidden, batch_first=True)
        self.score = _lin(cfg.hidden, 1)
        self.proj = _lin(cfg.hidden, cfg.hidden)
        self.beta_raw = nn.Parameter(torch.tensor(0.5413))           # softplus -> beta = 1

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """(N,w,544) standardised features -> (N,hidden)."""
        _, (h, _) = self.encoder(x)
        return h[-1]

    def _pool(self, e: torch.Tensor) -> torch.Tensor:
        return e

    def forward(self, feats: torch.Tensor, observed: int,
                windows: list[tuple[int, int]] | None = None) -> torch.Tensor:
        """``feats (B,T,408)``, ``K`` -> ``(B,)`` (``(B/2,)`` for the joint D). ``windows`` overrides the
        sampling (a list of ``(start, width)`` inside ``0..T``)."""
        _check_features(feats, observed, self.pairs, self.cfg.width)
        b, t, _ = feats.shape
        windows = sample_windows(t, self.cfg) if windows is None else windows
        if not windows or any(s < 0 or w < 1 or s + w > t for s, w in windows):
            raise ModelConfigError(f"windows must be a non-empty list of (start, width) inside T={t}, got {windows}")
        x = self.standardise(feats)
        obs = self._pool(self.encode(x[:, :observed]))                 # (B',hidden)
        beta = F.softplus(self.beta_raw) + 1e-3
        by_width: dict[int, list[int]] = {}
        for s, w in windows:
            by_width.setdefault(w, []).append(s)
        total = feats.new_zeros(obs.shape[0])
        for w, starts in by_width.items():
            sl = torch.cat([x[:, s:s + w] for s in starts], 0)         # (n*B,w,544)
            e = self._pool(self.encode(sl).view(len(starts) * b, -1))  # (n*B',hidden)
            e = e.view(len(starts), -1, e.shape[-1])                   # (n,B',hidden)
            weight = torch.tensor([s + 1.0 for s in starts], dtype=feats.dtype, device=feats.device)
            weight = weight.pow(-1.0 / beta)[:, None]                  # (n,1)
            proj = (e * self.proj(obs)[None]).sum(-1)                  # (n,B')
            total = total + (self.score(e).squeeze(-1) + weight * proj).sum(0)
        return total / len(windows)


class JointWindowD(WindowD):
    """Joint multi-scale window D ``D_S^j`` on pairs: the members' encodings (of each slice and of the
    observed frames) are max-pooled (batch-pool) before ``D_M``: one score per pair ``(B/2,)``."""

    pairs = True

    def _pool(self, e: torch.Tensor) -> torch.Tensor:
        return torch.maximum(e[0::2], e[1::2])


# --------------------------------------------------------------------------------------------------
# reference inference (SPEC.md section 6)
# --------------------------------------------------------------------------------------------------
@dataclass
class NoiseSettings:
    """Augmentation noise of the reference inference (the viewer's controls)."""

    flip_prob: float = 0.5      # probability that the partner is mirrored
    rescale_min: float = 0.8    # partner rescale factor uniform in [rescale_min, 1]
    translate: float = 1.0      # fraction of the free room used by the partner's translation
    init_vel: float = 0.01      # initial velocity of each row uniform in [-init_vel, init_vel]^2
    latent: float = 1.0         # amplitude of the latent input of a latent model (SPEC 9.7; 1 = as trained)
    slow: float = 1.0           # amplitude of the slow layer (SPEC 9.8; 1 = as the file says, 0 = off)
    activity: float = 1.0       # amplitude of the activity envelope (SPEC 9.9; 1 = as the file says, 0 = off)

    def __post_init__(self):
        ok = (0.0 <= self.flip_prob <= 1.0 and 0.0 < self.rescale_min <= 1.0 and 0.0 <= self.translate <= 1.0
              and 0.0 <= self.init_vel <= 1.0 and 0.0 <= self.latent <= 4.0 and 0.0 <= self.slow <= 4.0
              and 0.0 <= self.activity <= 4.0)
        if not ok:
            raise ModelConfigError(
                f"noise settings out of range ({asdict(self)}): need flip_prob in [0,1], rescale_min in (0,1], "
                "translate in [0,1], init_vel in [0,1], latent in [0,4], slow in [0,4], activity in [0,4]")


def _check_ref(ref) -> np.ndarray:
    r = np.asarray(ref, dtype=np.float32)
    if r.shape != (N_COORDS,):
        raise ModelConfigError(f"reference face must be 136 normalised coordinates, got shape {r.shape}")
    if not np.isfinite(r).all():
        raise ModelConfigError("reference face contains NaN/inf: clean the landmarks first")
    if r.min() < -1.0 or r.max() > 2.0:
        raise ModelConfigError("reference face is not normalised (coordinates outside [-1, 2]): "
                               "normalise it first (SPEC.md section 2)")
    return r


def make_pair(ref, settings: NoiseSettings, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, dict]:
    """Draw the augmented partner and the initial velocities of one reference face.

    Draw order (one ``numpy.random.Generator``): flip ``u < flip_prob``, rescale ``U[rescale_min, 1]``,
    translation ``U[0,1)^2`` mapped per axis to ``[-translate*room_lo, translate*room_hi]`` (room of the
    rescaled face inside [0, 0.99]^2, 0 where there is none), ``vel0`` of the reference row
    ``U[-init_vel, init_vel]^2``, then of the partner row. Returns ``frames (2,136)`` f32 (reference,
    partner), ``vel0 (2,136)`` f32 (each row's 2-vector repeated over the 68 points), and the draws.
    """
    r = _check_ref(ref).astype(np.float64).reshape(68, 2)
    flip = bool(rng.random() < settings.flip_prob)
    p = data.flip(r) if flip else r.copy()
    factor = float(rng.uniform(settings.rescale_min, 1.0))
    p = 0.5 + (p - 0.5) * factor
    room_lo = np.maximum(p.min(axis=0), 0.0)                           # how far it may move towards 0
    room_hi = np.maximum(0.99 - p.max(axis=0), 0.0)                    # ... and towards 0.99
    u = rng.random(2)
    offset = -settings.translate * room_lo + u * settings.translate * (room_lo + room_hi)
    p = p + offset
    vel = rng.uniform(-settings.init_vel, settings.init_vel, size=(2, 2))   # (row, xy)
    frames = np.stack([r.reshape(-1), p.reshape(-1)]).astype(np.float32)
    vel0 = np.tile(vel, (1, 68)).astype(np.float32)                    # (2,136) interleaved x,y
    draws = {"flip": flip, "rescale": factor, "offset": offset.astype(np.float32),
             "vel": vel.astype(np.float32), "partner": frames[1].copy(), "vel0": vel0.copy()}
    return frames, vel0, draws


class ReferenceAnimator:
    """Endless animation of one reference face (SPEC.md section 6): the pair (reference, augmented
    partner) with random initial velocities, K = 1, stepped one frame per :meth:`step` (KV-cached with
    the bounded context for the Transformer). ``.draws``: the random draws (``partner``, ``vel0 (2,136)``,
    ``flip``, ``rescale``, ``offset``, ``vel``). ``.frames (2,1,136)`` and ``.vel0 (2,136)``: the model
    inputs. ``step()`` returns the reference row's next frame ``(136,)`` f32; ``last_pair`` both rows."""

    def __init__(self, gen: Generator, ref, settings: NoiseSettings | None = None, seed: int = 0,
                 trace: dict | None = None, trace_steps: int = 0, mode_origin: float | None = None,
                 bound_origin: float = 0.0):
        settings = settings or NoiseSettings()
        frames, vel0, self.draws = make_pair(ref, settings, np.random.default_rng(seed))
        dev = gen.io_shift.device                                      # the generator's device
        self.frames = torch.from_numpy(frames)[:, None].to(dev)        # (2,1,136)
        self.vel0 = torch.from_numpy(vel0).to(dev)                     # (2,136)
        self.gen = gen.eval()
        self.ref = torch.from_numpy(np.stack([frames[0], frames[0]])).to(dev)  # (2,136): R for both rows (SPEC 9.5)
        keys = np.array([latent_key(seed, 0), latent_key(seed, 1)], np.uint64)
        with torch.no_grad():
            self.stream, _ = gen.begin(self.frames, self.vel0, trace, trace_steps, ref=self.ref,
                                       latent_keys=keys, latent_scale=settings.latent, slow_scale=settings.slow,
                                       mode_origin=mode_origin, bound_origin=bound_origin,
                                       activity_scale=settings.activity)
        self.last_pair = frames

    def step(self) -> np.ndarray:
        with torch.no_grad():
            p = self.stream.advance()                                  # (2,136)
        self.last_pair = p.cpu().numpy().copy()
        return self.last_pair[0].copy()


def generate(gen: Generator, refs, n_frames: int, settings: NoiseSettings | None = None,
             seed: int = 0, prefill: int = 1, mode_origin: float | None = None, bound_origin: float = 0.0) -> np.ndarray:
    """Batched reference inference: ``refs (N,136)`` normalised -> ``(N, n_frames, 136)`` f32, the frames
    ``1..n_frames`` generated after each reference (frame 0 itself is not included). Each reference gets
    its own partner and initial velocities, drawn in order from one ``default_rng(seed)`` with
    :func:`make_pair` (so reference ``0`` matches ``ReferenceAnimator(gen, refs[0], settings, seed)``).
    ``prefill`` > 1 (an experiment on the start, not the SPEC's inference): the pair is observed that many
    times (teacher forced, still), so a Transformer's window holds ``prefill`` tokens before frame 1.
    ``mode_origin``, ``bound_origin``: see :func:`check_origins` (default 0: SPEC 9.5, the Rust crate)."""
    settings = settings or NoiseSettings()
    r = np.asarray(refs, dtype=np.float32)
    if r.ndim != 2 or r.shape[1] != N_COORDS or r.shape[0] < 1:
        raise ModelConfigError(f"refs must be (N>=1, 136) normalised faces, got shape {r.shape}")
    if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 0:
        raise ModelConfigError(f"n_frames must be an integer >= 0, got {n_frames!r}")
    rng = np.random.default_rng(seed)
    pairs = [make_pair(face, settings, rng) for face in r]
    dev = gen.io_shift.device                                                    # the generator's device
    frames = torch.from_numpy(np.concatenate([p[0] for p in pairs]))[:, None].to(dev)    # (2N,1,136)
    vel0 = torch.from_numpy(np.concatenate([p[1] for p in pairs])).to(dev)               # (2N,136)
    ref = frames[0::2, 0].repeat_interleave(2, 0)                                # (2N,136): R, R
    was = gen.training
    gen.eval()
    try:
        with torch.no_grad(), parametrize.cached():
            keys = np.array([latent_key(seed, r) for r in range(frames.shape[0])], np.uint64)
            obs = frames.repeat(1, int(prefill), 1) if prefill > 1 else frames
            stream, _ = gen.begin(obs, vel0, ref=ref, latent_keys=keys, latent_scale=settings.latent,
                                  slow_scale=settings.slow, mode_origin=mode_origin, bound_origin=bound_origin,
                                  activity_scale=settings.activity)
            out = [stream.advance()[0::2] for _ in range(n_frames)]
    finally:
        gen.train(was)
    if not out:
        return np.zeros((r.shape[0], 0, N_COORDS), np.float32)
    return torch.stack(out, 1).cpu().numpy()


# --------------------------------------------------------------------------------------------------
# measurement of the presets
# --------------------------------------------------------------------------------------------------
def count_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def bench(cfg: GenConfig, pairs: int = 32, steps: int = 45, observed: int = 5, repeats: int = 3) -> float:
    """Minimum seconds (robust to a shared machine) of one G forward+backward on ``pairs`` pairs and ``steps`` frames (``observed``
    teacher-forced) on the current torch thread count."""
    torch.manual_seed(0)
    gen = build_generator(cfg)
    frames = 0.5 + 0.1 * torch.randn(2 * pairs, observed, N_COORDS)
    vel0 = 0.01 * torch.randn(2 * pairs, N_COORDS)
    times = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        out = gen(frames, vel0, steps - observed)
        (out["pos"].square().mean() + out["recon"].square().mean()).backward()
        times.append(time.perf_counter() - t0)
        gen.zero_grad(set_to_none=True)
    return float(np.min(times[1:]))


def _bench_cli(argv=None):
    ap = argparse.ArgumentParser(description="Time generator forward+backward per size (the preset choice).")
    ap.add_argument("--bench", action="store_true", help="run the timing table (the only action)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as the presets assume)")
    ap.add_argument("--pairs", type=int, default=32, help="pairs per batch (default 32)")
    ap.add_argument("--steps", type=int, default=45, help="frames per sequence (default 45 = 5 + 40)")
    args = ap.parse_args(argv)
    if not args.bench:
        ap.print_help()
        return
    torch.set_num_threads(max(1, args.threads))
    sizes = [
        ("suhmo-rnn", PRESETS["suhmo-rnn"]["tiny"]), ("suhmo-rnn", {"hidden": 64, "mlp": 64}),
        ("suhmo-rnn", {"hidden": 128, "mlp": 128}), ("suhmo-rnn", {"hidden": 192, "mlp": 192}),
        ("suhmo-rnn", {"hidden": 256, "mlp": 256}), ("suhmo-rnn", {"hidden": 384, "mlp": 384}),
        ("suhmo-transformer", {k: v for k, v in PRESETS["suhmo-transformer"]["tiny"].items() if k != "context"}),
        ("suhmo-transformer", {"embed": 64, "layers": 2, "heads": 4, "ff": 128, "head_hidden": 128}),
        ("suhmo-transformer", {"embed": 96, "layers": 3, "heads": 4, "ff": 192, "head_hidden": 192}),
        ("suhmo-transformer", {"embed": 128, "layers": 3, "heads": 4, "ff": 256, "head_hidden": 256}),
        ("suhmo-transformer", {"embed": 128, "layers": 4, "heads": 4, "ff": 256, "head_hidden": 256}),
    ]
    print(f"G forward+backward, {args.pairs} pairs x {args.steps} frames, {torch.get_num_threads()} thread(s)")
    print(f"{'kind':<18} {'sizes':<58} {'params':>9} {'seconds':>8}")
    for kind, s in sizes:
        cfg = GenConfig(kind=kind, **s)
        sec = bench(cfg, args.pairs, args.steps)
        print(f"{kind:<18} {str(s):<58} {count_params(build_generator(cfg)):>9} {sec:>8.3f}", flush=True)


if __name__ == "__main__":
    _bench_cli()
