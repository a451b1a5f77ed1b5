"""The slow layer of a semantic model (docs/SPEC.md 9.8): a VAR(P) over the first state coordinates with
one knot every ``hold`` frames, linearly interpolated, added to the state before the bound.

:class:`SlowLayer` holds the tensors ``slow.a (P, S, S)``, ``slow.chol (S, S)``, ``slow.init (P S, P S)`` and
the config keys ``slow_hold`` / ``slow_gain`` (what a weights file stores); :meth:`SlowLayer.stream` draws a
batch of rows (counter-based keys as the crate, or ``torch.randn`` in training) and gives the offset ``o_t``
that ``training.stream.Stream`` adds to the state before the bound. :class:`VarModel` is the process in
its fitted form (``training.slow`` fits it to real people).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from training import data, prng

FPS = data.FPS
RATE = 5
STEP = FPS // RATE
BAND = (0.05, 0.5)

SLOW_DOMAIN = 0x510E1A7ED0C50001
"""Row key of the slow layer: ``k_s = mix(k ^ SLOW_DOMAIN)``, ``k`` the row's latent key (SPEC 9.8)."""
TENSORS = ("slow.a", "slow.chol", "slow.init")
DEFAULT_PATH = data.ROOT / "assets" / "state" / "slow_layer.safetensors"
DEFAULT_GAIN = 0.6
"""The fitted layer's default amplitude: the median stream at the median train person (``slow.md``)."""
MAX_ORDER = 4


class SlowError(ValueError):
    """Inputs the slow-layer fit cannot use; the message names the fix."""


@dataclass
class VarModel:
    """A VAR(order) at ``rate`` fps: ``z_t = sum_k A[k] z_{t-1-k} + e_t``, ``e ~ N(0, Q)``."""

    A: np.ndarray            # (order, D, D)
    Q: np.ndarray            # (D, D)
    names: tuple
    rate: int = RATE
    band: tuple = BAND
    info: dict = field(default_factory=dict)

    @property
    def dims(self) -> int:
        return self.Q.shape[0]

    def companion(self) -> np.ndarray:
        p, d = self.A.shape[0], self.dims
        c = np.zeros((p * d, p * d))
        c[:d] = np.concatenate(list(self.A), 1)
        c[d:, :-d] = np.eye((p - 1) * d)
        return c

    def spectral_radius(self) -> float:
        return float(np.abs(np.linalg.eigvals(self.companion())).max())

    def stationary_cov(self) -> np.ndarray:
        """The process covariance (D, D) (discrete Lyapunov equation of the companion form)."""
        from scipy.linalg import solve_discrete_lyapunov

        p, d = self.A.shape[0], self.dims
        qq = np.zeros((p * d, p * d))
        qq[:d, :d] = self.Q
        return solve_discrete_lyapunov(self.companion(), qq)[:d, :d]

    def to_json(self) -> dict:
        return {"A": self.A.tolist(), "Q": self.Q.tolist(), "names": list(self.names), "rate": self.rate,
                "band_hz": list(self.band), "order": int(self.A.shape[0]), "info": self.info}



def _mix(x: int) -> int:
    return int(prng.splitmix64(np.array([x & 0xFFFFFFFFFFFFFFFF], np.uint64))[0])


def slow_keys(keys) -> np.ndarray:
    """Slow-layer keys ``mix(k ^ SLOW_DOMAIN)`` of rows with latent keys ``keys (B,) uint64``."""
    return prng.domain_keys(keys, SLOW_DOMAIN)


@dataclass
class SlowLayer:
    """The slow layer of a semantic model (SPEC 9.8): a VAR(P) over state coordinates ``0..S`` with one knot
    every ``hold`` frames, linearly interpolated, ``gain`` the file's amplitude."""

    a: np.ndarray            # (P, S, S) f32
    chol: np.ndarray         # (S, S) lower
    init: np.ndarray         # (P S, P S) lower
    hold: int = STEP
    gain: float = 1.0
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self.a = np.asarray(self.a, np.float32)
        self.chol = np.asarray(self.chol, np.float32)
        self.init = np.asarray(self.init, np.float32)
        self.validate()

    @property
    def order(self) -> int:
        return self.a.shape[0]

    @property
    def dims(self) -> int:
        return self.a.shape[1]

    def validate(self, width: int | None = None) -> None:
        p = self.a.shape[0] if self.a.ndim == 3 else 0
        s = self.a.shape[1] if self.a.ndim == 3 else 0
        if self.a.ndim != 3 or not 1 <= p <= MAX_ORDER or self.a.shape[2] != s or s < 1:
            raise SlowError(f"slow.a must be (P, S, S) with P in 1..{MAX_ORDER}, got {self.a.shape}: re-fit the layer")
        if self.chol.shape != (s, s) or self.init.shape != (p * s, p * s):
            raise SlowError(f"slow.chol {self.chol.shape} / slow.init {self.init.shape} do not match slow.a "
                            f"{self.a.shape}: need ({s}, {s}) and ({p * s}, {p * s}); re-fit the layer")
        if width is not None and s > width:
            raise SlowError(f"the slow layer moves {s} coordinates but the model's state has {width}: fit it with "
                            "fewer modes")
        for n, t in (("slow.a", self.a), ("slow.chol", self.chol), ("slow.init", self.init)):
            if not np.isfinite(t).all():
                raise SlowError(f"{n} has NaN/inf values: re-fit the layer")
        if np.abs(self.a).max() > 10:
            raise SlowError("slow.a has coefficients beyond 10: not a stable slow process; re-fit the layer")
        if isinstance(self.hold, bool) or not isinstance(self.hold, int) or not 1 <= self.hold <= 1000:
            raise SlowError(f"slow_hold must be an integer in 1..1000, got {self.hold!r}")
        if not (isinstance(self.gain, (int, float)) and 0.0 <= float(self.gain) <= 4.0):
            raise SlowError(f"slow_gain must be a number in [0, 4], got {self.gain!r}")

    def var(self) -> VarModel:
        c = self.chol.astype(np.float64)
        return VarModel(self.a.astype(np.float64), c @ c.T, tuple(f"s{i}" for i in range(self.dims)),
                        rate=FPS // self.hold)

    def spectral_radius(self) -> float:
        return self.var().spectral_radius()

    @classmethod
    def from_var(cls, model: VarModel, gain: float = DEFAULT_GAIN, info: dict | None = None) -> "SlowLayer":
        """The layer of a fitted VAR: Cholesky of ``Q`` and of the stacked stationary covariance."""
        p, d = model.A.shape[0], model.dims
        if model.spectral_radius() >= 1.0:
            raise SlowError(f"the VAR is not stable (spectral radius {model.spectral_radius():.4f} >= 1): refit")
        from scipy.linalg import solve_discrete_lyapunov

        qq = np.zeros((p * d, p * d))
        qq[:d, :d] = model.Q
        sig = solve_discrete_lyapunov(model.companion(), qq)
        sig = (sig + sig.T) / 2
        eps = 1e-12 * np.trace(sig) / len(sig)
        init = np.linalg.cholesky(sig + eps * np.eye(len(sig)))
        chol = np.linalg.cholesky(model.Q + eps * np.eye(d))
        meta = {"names": list(model.names), "band_hz": list(model.band), **model.info, **(info or {})}
        return cls(model.A, chol, init, hold=FPS // model.rate, gain=float(gain), info=meta)

    def tensors(self) -> dict[str, torch.Tensor]:
        return {"slow.a": torch.from_numpy(self.a.copy()), "slow.chol": torch.from_numpy(self.chol.copy()),
                "slow.init": torch.from_numpy(self.init.copy())}

    def config(self) -> dict:
        return {"slow_hold": int(self.hold), "slow_gain": float(self.gain)}

    @classmethod
    def from_tensors(cls, t: dict, config: dict | None = None) -> "SlowLayer":
        config = config or {}
        missing = [n for n in TENSORS if n not in t]
        if missing:
            raise SlowError(f"slow layer tensors missing: {', '.join(missing)} (all three or none)")
        return cls(t["slow.a"].float().numpy(), t["slow.chol"].float().numpy(), t["slow.init"].float().numpy(),
                   hold=int(config.get("slow_hold", STEP)), gain=float(config.get("slow_gain", 1.0)))

    def save(self, path=DEFAULT_PATH) -> Path:
        from safetensors.torch import save_file

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_file(self.tensors(), str(path), metadata={"format": "headmotion-slow-layer", "version": "1",
                                                        "config": json.dumps(self.config()),
                                                        "info": json.dumps(self.info, default=str)})
        return path

    @classmethod
    def load(cls, path=DEFAULT_PATH, gain: float | None = None) -> "SlowLayer":
        from safetensors import safe_open

        path = Path(path)
        if not path.is_file():
            raise SlowError(f"slow layer {path} not found: run `python -m training.slow fit`")
        try:
            with safe_open(str(path), framework="pt") as f:
                meta = dict(f.metadata() or {})
                t = {k: f.get_tensor(k) for k in f.keys()}
        except Exception as e:
            raise SlowError(f"{path} is not a readable safetensors file ({e}): re-run `python -m training.slow fit`")
        cfg = json.loads(meta.get("config", "{}"))
        if gain is not None:
            cfg["slow_gain"] = float(gain)
        layer = cls.from_tensors(t, cfg)
        layer.info = json.loads(meta.get("info", "{}"))
        return layer

    def stream(self, rows: int, width: int, device=None, keys=None, scale: float = 1.0) -> "SlowStream":
        return SlowStream(self, rows, width, device, keys, scale)


class SlowStream:
    """The slow layer of one batch of rows: ``at(t)`` is the offset ``o_t (B, D)`` of frame ``t``
    (visited in non-decreasing order; ``o_0 = 0``). Knots come from the rows' slow keys (:func:`slow_keys`
    of their latent keys; the crate draws the same) or from ``torch.randn`` (training)."""

    def __init__(self, layer: SlowLayer, rows: int, width: int, device=None, keys=None, scale: float = 1.0):
        self.layer, self.rows, self.width = layer, rows, width
        self.device = torch.device(device or "cpu")
        self.amp = float(scale) * float(layer.gain)
        self.keys = None if keys is None else slow_keys(keys)
        p, s = layer.order, layer.dims
        t = {k: v.to(self.device) for k, v in layer.tensors().items()}
        self.a, self.chol, init = t["slow.a"], t["slow.chol"], t["slow.init"]
        if self.keys is None:
            u = torch.randn(rows, p * s, device=self.device)
        else:
            k1 = np.array([_mix(int(k) + 1) for k in self.keys], np.uint64)
            u = torch.from_numpy(prng.latent_normals(k1, 0, p * s)).to(self.device)
        stacked = u @ init.T                                                  # (B, P S)
        self.hist = [stacked[:, i * s:(i + 1) * s] for i in range(p)]        # z_0, z_-1, ..
        self.z0 = self.hist[0]
        self.j = 0                       # index of hist[0]
        self.next = self._draw()         # z_1

    def _draw(self) -> torch.Tensor:
        s = self.layer.dims
        if self.keys is None:
            e = torch.randn(self.rows, s, device=self.device)
        else:
            e = torch.from_numpy(prng.latent_normals(self.keys, self.j + 1, s)).to(self.device)
        z = e @ self.chol.T
        for p, zp in enumerate(self.hist):
            z = z + zp @ self.a[p].T
        return z

    def at(self, t: int) -> torch.Tensor:
        h = self.layer.hold
        j = t // h
        while self.j < j:
            self.hist = [self.next] + self.hist[:-1]
            self.j += 1
            self.next = self._draw()
        w = (t - j * h) / h
        zj = self.hist[0]
        o = self.amp * (zj + w * (self.next - zj) - self.z0)
        if o.shape[1] < self.width:
            o = torch.cat([o, o.new_zeros(self.rows, self.width - o.shape[1])], 1)
        return o

    def detach(self) -> None:
        self.hist = [z.detach() for z in self.hist]
        self.z0, self.next = self.z0.detach(), self.next.detach()

