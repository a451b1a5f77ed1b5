"""Generator configuration (SPEC.md sections 4, 7 and 9): the kinds, their size presets, the state and
head options of :class:`GenConfig`, and the pair layout of a batch (:func:`partner_index`).

Notation (shapes on tensor lines): ``B`` rows (pairs: rows ``2i, 2i+1`` are partners), ``K`` observed
frames, ``T`` frames, ``P`` positions (136), ``V`` velocities (136), ``X = [P, V]`` (272) the step input,
``F = [P, V, A]`` (408) the discriminator features (``training.data.derivatives``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from training import state as face_state

N_COORDS = 136
STEP_IN = 2 * N_COORDS          # X = [P, V]
FEAT = 3 * N_COORDS             # [P, V, A]
KINDS = ("suhmo-rnn", "suhmo-transformer")
VARIANTS = ("gan", "l2", "delta")

#: Size presets per kind. ``paper``: the paper's sizes; ``tiny``: fixtures and tests; ``cpu``: chosen by
#: measurement (``python -m training.preset_bench --bench``: G forward+backward, 32 pairs x 45 frames, one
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
