"""The semantic state (docs/SPEC.md section 9): head pose plus K expression modes, fitted on the train split.

A frame ``x`` (68 normalised points) is described by its similarity pose ``P = (cx, cy, ls, th)``
(centroid, log-scale, roll; Procrustes alignment to the mean shape ``m``) and the coefficients
``a = B^T (y - m)`` of its aligned shape ``y`` in the orthonormal mode basis ``B (136, K)``. The state
of a frame is ``s = [P - P_ref, a]`` (pose relative to the row's reference pose, roll wrapped), width
``D = 4 + K``. A row decodes as ``x = T(P_ref + s_pose)(I + B a)`` with the identity
``I = y_0 - B a_0`` of its own frame 0, so frame 0 decodes to itself and no state changes who the face is.
Every new state passes a smooth bound at the measured real range (identity inside the knees, ``tanh``
outside); how often it engages is counted, and a good model almost never touches it.

- :class:`FaceModel` (numpy, float64): the fit (:func:`fit`), its tensors for the weights file
  (``face.mean``, ``face.basis``, ``face.lambda``, ``bound.lo``, ``bound.hi``, ``bound.margin``).
- Torch functions (batched, differentiable, used by the generators, training and the fixtures):
  :func:`pose`, :func:`encode`, :func:`identity`, :func:`decode`, :func:`bound`.
- ``python -m training.state fit`` fits the model and writes ``assets/state/face_model.safetensors``;
  ``python -m training.state_report`` writes ``reports/state/`` (K chosen and why, reconstruction error
  on the val and test people against the detector's re-extraction noise, the modes figure, the ranges,
  bound engagement on real test streams).

References: Cootes et al. 1995, Active Shape Models (similarity pose + PCA shape); Gower 1975, generalized
Procrustes analysis (the mean shape).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from training import data

N_POINTS = data.N_POINTS
N_COORDS = 2 * N_POINTS
POSE = 4
POSE_NAMES = ("dx", "dy", "dlog_scale", "droll")
STATE_KINDS = ("landmarks", "semantic")
TENSORS = ("face.mean", "face.basis", "face.lambda", "bound.lo", "bound.hi", "bound.margin")
DEFAULT_PATH = data.ROOT / "assets" / "state" / "face_model.safetensors"
"""The committed face model (fitted on the train split of the shared data)."""
DEFAULT_MODES = 24
"""K chosen by measurement (``reports/state/report.md``)."""
KNEE_WIDEN = 0.4
"""Knees: the measured train range widened by this share of its half-width on each side."""
MARGIN = 0.25
"""Bound softness: this share of the half-width of the knee range."""


class StateError(ValueError):
    """A face model or state input that cannot work; the message names the fix."""


# --------------------------------------------------------------------------------------------------
# torch kernels (SPEC.md 9.3-9.4)
# --------------------------------------------------------------------------------------------------
def _pts(x: torch.Tensor) -> torch.Tensor:
    return x.unflatten(-1, (N_POINTS, 2))


def align(x: torch.Tensor, mean: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Procrustes of frames ``x (..., 136)`` to the mean shape ``mean (136,)`` (centroid 0).

    Returns the absolute pose ``(..., 4) = (cx, cy, ls, th)`` and the aligned shape ``y (..., 136)`` with
    ``x_i = c + exp(ls) R(th) y_i`` exactly."""
    p = _pts(x)
    m = _pts(mean)
    c = p.mean(-2)                                                   # (...,2)
    z = p - c[..., None, :]
    n = m.pow(2).sum()
    dot = (z * m).sum((-1, -2))                                      # sum z.m
    crs = (m[:, 0] * z[..., 1] - m[:, 1] * z[..., 0]).sum(-1)        # sum m x z
    ls = torch.log(torch.sqrt(dot * dot + crs * crs) / n)
    th = torch.atan2(crs, dot)
    cos, sin = torch.cos(th)[..., None], torch.sin(th)[..., None]
    k = torch.exp(-ls)[..., None]
    y = torch.stack([(cos * z[..., 0] + sin * z[..., 1]) * k, (-sin * z[..., 0] + cos * z[..., 1]) * k], -1)
    return torch.cat([c, ls[..., None], th[..., None]], -1), y.flatten(-2)


def wrap(a: torch.Tensor) -> torch.Tensor:
    """Angles into ``(-pi, pi]``."""
    return torch.atan2(torch.sin(a), torch.cos(a))


def pose(x: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
    """Absolute pose ``(..., 4)`` of frames ``x (..., 136)``."""
    return align(x, mean)[0]


def encode(x: torch.Tensor, ref_pose: torch.Tensor, mean: torch.Tensor, basis: torch.Tensor) -> torch.Tensor:
    """State ``(..., 4+K)`` of frames ``x (..., 136)`` relative to ``ref_pose`` (broadcastable ``(..., 4)``)."""
    p, y = align(x, mean)
    a = (y - mean) @ basis                                           # (...,K)
    d = p - ref_pose
    d = torch.cat([d[..., :3], wrap(d[..., 3:4])], -1)
    return torch.cat([d, a], -1)


def identity(x0: torch.Tensor, mean: torch.Tensor, basis: torch.Tensor) -> torch.Tensor:
    """Identity ``I = y_0 - B a_0 (..., 136)`` of frames ``x0 (..., 136)``."""
    _, y = align(x0, mean)
    return y - ((y - mean) @ basis) @ basis.T


def decode(s: torch.Tensor, ref_pose: torch.Tensor, ident: torch.Tensor, basis: torch.Tensor) -> torch.Tensor:
    """Landmarks ``(..., 136)`` of states ``s (..., 4+K)``; ``ref_pose (..., 4)`` and ``ident (..., 136)``
    broadcast against ``s``."""
    y = _pts(ident + s[..., POSE:] @ basis.T)                       # (...,68,2)
    k = torch.exp(ref_pose[..., 2] + s[..., 2])[..., None]
    t = ref_pose[..., 3] + s[..., 3]
    cos, sin = torch.cos(t)[..., None], torch.sin(t)[..., None]
    cx = (ref_pose[..., 0] + s[..., 0])[..., None]
    cy = (ref_pose[..., 1] + s[..., 1])[..., None]
    px = cx + k * (cos * y[..., 0] - sin * y[..., 1])
    py = cy + k * (sin * y[..., 0] + cos * y[..., 1])
    return torch.stack([px, py], -1).flatten(-2)


def bound(v: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, margin: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """SPEC 9.4: identity inside ``[lo, hi]``, ``hi + w tanh((v - hi) / w)`` above, mirrored below.

    Returns the bounded values and the per-row engagement ``(...,)`` bool (any coordinate outside).
    The generators bound ``S - C`` (``C`` = the row's frame-0 pose offset, zero modes) and add ``C``
    back (:func:`bound_state`)."""
    over = v > hi
    under = v < lo
    up = hi + margin * torch.tanh((v - hi) / margin)
    dn = lo - margin * torch.tanh((lo - v) / margin)
    out = torch.where(over, up, torch.where(under, dn, v))
    return out, (over | under).any(-1)


def bound_state(s: torch.Tensor, centre: torch.Tensor, lo, hi, margin) -> tuple[torch.Tensor, torch.Tensor]:
    """``C + bound(s - C)``: ``centre (..., D)`` is the row's frame-0 pose offset with zero modes."""
    b, eng = bound(s - centre, lo, hi, margin)
    return b + centre, eng


# --------------------------------------------------------------------------------------------------
# the face model
# --------------------------------------------------------------------------------------------------
@dataclass
class FaceModel:
    """Mean shape ``mean (136,)``, modes ``basis (136, K)``, variances ``lam (K,)``, bound knees
    ``lo, hi (D,)`` and margins ``margin (D,)`` (float64), plus the fit's provenance ``meta``."""

    mean: np.ndarray
    basis: np.ndarray
    lam: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    margin: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.validate()

    @property
    def modes(self) -> int:
        return int(self.basis.shape[1])

    @property
    def width(self) -> int:
        return POSE + self.modes

    def validate(self) -> None:
        """The checks of SPEC 9.2 (the Rust loader makes the same ones)."""
        k = self.basis.shape[1] if self.basis.ndim == 2 else -1
        shapes = {"mean": (self.mean, (N_COORDS,)), "basis": (self.basis, (N_COORDS, k)),
                  "lambda": (self.lam, (k,)), "lo": (self.lo, (POSE + k,)), "hi": (self.hi, (POSE + k,)),
                  "margin": (self.margin, (POSE + k,))}
        for name, (arr, shape) in shapes.items():
            if k < 1 or tuple(arr.shape) != shape:
                raise StateError(f"face model {name} has shape {tuple(arr.shape)}, expected {shape} (K >= 1): "
                                 "refit with python -m training.state fit")
            if not np.isfinite(arr).all():
                raise StateError(f"face model {name} holds NaN/inf: refit with python -m training.state fit")
        if np.abs(self.basis.T @ self.basis - np.eye(k)).max() > 1e-3:
            raise StateError("face model basis is not orthonormal: refit with python -m training.state fit")
        if np.abs(self.mean.reshape(N_POINTS, 2).sum(0)).max() > 1e-3:
            raise StateError("face model mean shape is not centred: refit with python -m training.state fit")
        if (self.lam <= 0).any() or (self.lo >= self.hi).any() or (self.margin <= 0).any():
            raise StateError("face model needs lambda > 0, lo < hi and margin > 0: refit with "
                             "python -m training.state fit")

    def with_modes(self, k: int) -> "FaceModel":
        """The first ``k`` modes (bounds kept for the pose and those modes)."""
        if not 1 <= k <= self.modes:
            raise StateError(f"modes must be in 1..{self.modes}, got {k}")
        keep = np.r_[np.arange(POSE), POSE + np.arange(k)]
        return FaceModel(self.mean, self.basis[:, :k].copy(), self.lam[:k].copy(), self.lo[keep], self.hi[keep],
                         self.margin[keep], {**self.meta, "modes": k})

    def tensors(self) -> dict[str, torch.Tensor]:
        """The SPEC 9.2 tensors (float32)."""
        f = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
        return {"face.mean": f(self.mean), "face.basis": f(self.basis), "face.lambda": f(self.lam),
                "bound.lo": f(self.lo), "bound.hi": f(self.hi), "bound.margin": f(self.margin)}

    @classmethod
    def from_tensors(cls, t: dict, meta: dict | None = None) -> "FaceModel":
        missing = [n for n in TENSORS if n not in t]
        if missing:
            raise StateError(f"face model lacks {', '.join(missing)}: re-export the weights (python -m training.export)")
        g = lambda n: np.asarray(t[n].detach().cpu().double().numpy() if isinstance(t[n], torch.Tensor) else t[n],  # noqa: E731
                                 dtype=np.float64)
        return cls(g("face.mean"), g("face.basis"), g("face.lambda"), g("bound.lo"), g("bound.hi"),
                   g("bound.margin"), dict(meta or {}))

    def save(self, path: str | Path) -> Path:
        from safetensors.torch import save_file

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_file(self.tensors(), str(path), metadata={"format": "headmotion-face-model", "version": "1",
                                                        "meta": json.dumps(self.meta, sort_keys=True)})
        return path

    @classmethod
    def load(cls, path: str | Path = DEFAULT_PATH) -> "FaceModel":
        from safetensors import safe_open

        path = Path(path)
        if not path.exists():
            raise StateError(f"no face model at {path}: run python -m training.state fit")
        with safe_open(str(path), "pt") as f:
            meta = json.loads((f.metadata() or {}).get("meta", "{}"))
            t = {k: f.get_tensor(k) for k in f.keys()}
        return cls.from_tensors(t, meta)

    # numpy conveniences (float64), for reports and tests
    def torch(self, dtype=torch.float64) -> dict[str, torch.Tensor]:
        return {"mean": torch.from_numpy(self.mean).to(dtype), "basis": torch.from_numpy(self.basis).to(dtype),
                "lo": torch.from_numpy(self.lo).to(dtype), "hi": torch.from_numpy(self.hi).to(dtype),
                "margin": torch.from_numpy(self.margin).to(dtype)}

    def encode_seq(self, seq: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
        """Normalised frames ``seq (..., T, 136)`` -> states ``(..., T, D)`` relative to the pose of
        ``ref (..., 136)`` (default: frame 0 of each sequence)."""
        t = self.torch()
        x = torch.from_numpy(np.asarray(seq, np.float64))
        r = x[..., 0, :] if ref is None else torch.from_numpy(np.asarray(ref, np.float64))
        rp = pose(r, t["mean"])[..., None, :]
        return encode(x, rp, t["mean"], t["basis"]).numpy()

    def roundtrip(self, seq: np.ndarray) -> np.ndarray:
        """Encode ``seq (..., T, 136)`` relative to its frame 0 and decode it with frame 0's identity."""
        t = self.torch()
        x = torch.from_numpy(np.asarray(seq, np.float64))
        rp = pose(x[..., 0, :], t["mean"])[..., None, :]
        s = encode(x, rp, t["mean"], t["basis"])
        ident = identity(x[..., 0, :], t["mean"], t["basis"])[..., None, :]
        return decode(s, rp, ident, t["basis"]).numpy()

    def engaged(self, states: np.ndarray) -> np.ndarray:
        """Per-frame engagement of states ``(..., D)`` (any coordinate outside the knees)."""
        s = np.asarray(states)
        return ((s < self.lo) | (s > self.hi)).any(-1)


class FaceState(torch.nn.Module):
    """The face model as buffers of a generator (float32, saved in checkpoints and exported as the SPEC
    9.2 tensors), with the batched operations the generators step with."""

    EXPORT = {"face.mean": "mean", "face.basis": "basis", "face.lambda": "lam", "bound.lo": "lo",
              "bound.hi": "hi", "bound.margin": "margin"}

    def __init__(self, modes: int):
        super().__init__()
        d = POSE + modes
        self.register_buffer("mean", torch.zeros(N_COORDS))
        self.register_buffer("basis", torch.eye(N_COORDS)[:, :modes].clone())
        self.register_buffer("lam", torch.ones(modes))
        self.register_buffer("lo", -torch.ones(d))
        self.register_buffer("hi", torch.ones(d))
        self.register_buffer("margin", torch.ones(d))

    def load_model(self, fm: FaceModel) -> None:
        if fm.modes != self.basis.shape[1]:
            raise StateError(f"face model has K={fm.modes} modes, the generator {self.basis.shape[1]}: "
                             f"build the generator with modes={fm.modes}")
        with torch.no_grad():
            for name, buf in self.EXPORT.items():
                getattr(self, buf).copy_(fm.tensors()[name])

    def model(self) -> FaceModel:
        return FaceModel.from_tensors(self.export())

    def export(self) -> dict[str, torch.Tensor]:
        return {name: getattr(self, buf).detach().float().cpu().contiguous().clone() for name, buf in self.EXPORT.items()}

    def pose(self, x):
        return pose(x, self.mean)

    def encode(self, x, ref_pose):
        return encode(x, ref_pose, self.mean, self.basis)

    def identity(self, x0):
        return identity(x0, self.mean, self.basis)

    def decode(self, s, ref_pose, ident):
        return decode(s, ref_pose, ident, self.basis)

    def bound_state(self, s, centre):
        return bound_state(s, centre, self.lo, self.hi, self.margin)


# --------------------------------------------------------------------------------------------------
# fitting
# --------------------------------------------------------------------------------------------------
def _frames_of(pieces) -> tuple[np.ndarray, np.ndarray]:
    """Every frame of every piece normalised by the piece's first frame: ``(N, 136)`` f64 and the piece
    index of each frame."""
    xs, idx = [], []
    for i, p in enumerate(pieces):
        x = data.normalise(p.landmarks, data.fit_norm(p.landmarks[0])).reshape(len(p), N_COORDS)
        xs.append(x.astype(np.float64))
        idx.append(np.full(len(p), i))
    return np.concatenate(xs), np.concatenate(idx)


def mean_shape(frames: np.ndarray, iters: int = 5) -> np.ndarray:
    """Generalized Procrustes mean of normalised frames ``(N, 136)``: centroid 0, the size and orientation
    of the plain mean of the centred frames (the gauge is fixed by aligning each new mean to it)."""
    x = torch.from_numpy(frames)
    p = _pts(x)
    m0 = (p - p.mean(-2, keepdim=True)).mean(0).flatten()
    m = m0.clone()
    for _ in range(iters):
        _, y = align(x, m)
        new = y.mean(0)
        pg, yg = align(new[None], m0)                                # gauge: similarity of new onto m0
        k, th = math.exp(float(pg[0, 2])), float(pg[0, 3])
        q = _pts(new) - _pts(new).mean(0)
        c, s = math.cos(th), math.sin(th)
        m = torch.stack([k * (c * q[:, 0] - s * q[:, 1]), k * (s * q[:, 0] + c * q[:, 1])], -1).flatten()
    return m.numpy()


def fit(pieces, modes: int = DEFAULT_MODES, max_modes: int = 40, val_pieces=None) -> FaceModel:
    """Fit the face model on ``pieces`` (the train split): mean shape (Procrustes), PCA of the aligned
    shapes with each piece's mean removed (frames and their mirror images, so flipped faces are
    represented), the first ``max_modes`` modes kept; then the bound ranges (:func:`measure_ranges`) and
    ``modes`` of them selected."""
    frames, idx = _frames_of(pieces)
    both = np.concatenate([frames, data.flip(frames.astype(np.float64))])
    bidx = np.concatenate([idx, idx + len(pieces)])
    mean = mean_shape(both)
    _, y = align(torch.from_numpy(both), torch.from_numpy(mean))
    y = y.numpy()
    r = y.copy()
    for i in np.unique(bidx):
        sel = bidx == i
        r[sel] -= r[sel].mean(0)
    cov = r.T @ r / len(r)
    ev, vec = np.linalg.eigh(cov)
    order = np.argsort(ev)[::-1][:max_modes]
    lam, basis = ev[order], vec[:, order]
    # sign convention: the largest-magnitude entry of each mode is positive (reproducible fits)
    sign = np.sign(basis[np.abs(basis).argmax(0), np.arange(basis.shape[1])])
    basis = basis * sign
    full = FaceModel(mean, basis, lam, -np.ones(POSE + max_modes), np.ones(POSE + max_modes),
                     np.ones(POSE + max_modes),
                     {"fit": "train split", "frames": int(len(frames)), "pieces": len(pieces),
                      "people": len({p.person for p in pieces}), "mirrored": True,
                      "variance_share_all": [float(v) for v in np.cumsum(ev[::-1])[:max_modes] / ev.sum()]})
    lo, hi, margin, info = measure_ranges(full, pieces)
    full.lo, full.hi, full.margin = lo, hi, margin
    full.meta["ranges"] = info
    return full.with_modes(modes)


def _pose_states(fm: FaceModel, pieces) -> np.ndarray:
    """States of every frame of every piece relative to the piece's first frame (no augmentation)."""
    out = []
    for p in pieces:
        x = data.normalise(p.landmarks, data.fit_norm(p.landmarks[0])).reshape(len(p), N_COORDS)
        out.append(fm.encode_seq(x[None].astype(np.float64))[0])
    return np.concatenate(out)


def measure_ranges(fm: FaceModel, pieces, n_aug: int = 4000, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Bound knees and margins from the train pieces (SPEC 9.4).

    - Pose: the range of the pose change from a piece's first frame, at any lag (the bound applies to
      a row's pose change from its own frame 0, so the partner's augmentation offset does not widen it;
      the offsets are measured and reported anyway).
    - Modes: the range of the coefficients over all frames and their mirror images.
    Both widened by :data:`KNEE_WIDEN` of the half-width on each side; margin :data:`MARGIN` of the
    widened half-width."""
    s = _pose_states(fm, pieces)                                     # (N, D) no augmentation
    frames, _ = _frames_of(pieces)
    a_all = np.concatenate([s[:, POSE:], fm.encode_seq(data.flip(frames)[None])[0][:, POSE:]])
    rng = np.random.default_rng(seed)
    t = fm.torch()
    offs = []
    for _ in range(n_aug):
        p = pieces[int(rng.integers(len(pieces)))]
        f = int(rng.integers(len(p)))
        x = data.normalise(p.landmarks[f:f + 1], data.fit_norm(p.landmarks[f]))
        xa = data.augment(x, rng, rescale=(0.7, 1.0), translate=True, flip_prob=0.5)
        rp = pose(torch.from_numpy(x.reshape(1, N_COORDS).astype(np.float64)), t["mean"])
        offs.append(encode(torch.from_numpy(xa.reshape(1, N_COORDS).astype(np.float64)), rp, t["mean"],
                           t["basis"])[0, :POSE].numpy())
    offs = np.stack(offs)
    lo = np.r_[s[:, :POSE].min(0), a_all.min(0)]
    hi = np.r_[s[:, :POSE].max(0), a_all.max(0)]
    c, h = (lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-6)
    lo_k, hi_k = c - (1 + KNEE_WIDEN) * h, c + (1 + KNEE_WIDEN) * h
    margin = MARGIN * (1 + KNEE_WIDEN) * h
    pct = np.percentile(s[:, :POSE], [0.1, 1, 50, 99, 99.9], axis=0)
    info = {"pose_change_lo": s[:, :POSE].min(0).tolist(), "pose_change_hi": s[:, :POSE].max(0).tolist(),
            "pose_change_percentiles": {str(q): v.tolist() for q, v in zip((0.1, 1, 50, 99, 99.9), pct)},
            "augment_offset_lo": offs.min(0).tolist(), "augment_offset_hi": offs.max(0).tolist(),
            "modes_lo": a_all.min(0).tolist(), "modes_hi": a_all.max(0).tolist(),
            "knee_widen": KNEE_WIDEN, "margin": MARGIN, "augment_draws": n_aug}
    return lo_k, hi_k, margin, info


# --------------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------------
def _cmd_fit(args) -> int:
    pieces = data.load_pieces(args.data or None, split="train")
    if not pieces:
        print(f"error: no train pieces in {args.data or data.DEFAULT_DATA_DIR}: point --data at the shared data",
              file=sys.stderr)
        return 1
    fm = fit(pieces, modes=args.modes, max_modes=args.max_modes)
    path = fm.save(args.out)
    print(f"face model: K={fm.modes}, {fm.meta['frames']} train frames, {fm.meta['people']} people -> {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m training.state", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fit", help="fit the face model on the train split and save it")
    f.add_argument("--data", default="", help="landmark folder (default: ../shared/data)")
    f.add_argument("--modes", type=int, default=DEFAULT_MODES, help="K, the expression modes kept")
    f.add_argument("--max-modes", type=int, default=40, help="modes computed before choosing K")
    f.add_argument("--out", default=str(DEFAULT_PATH), help="output safetensors file")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return _cmd_fit(args)


if __name__ == "__main__":
    sys.exit(main())
