"""The model-space conventions of docs/SPEC.md sections 1-3, in numpy and torch: the 68-point landmark order
(:data:`REGIONS`, the mirror permutation :data:`MIRROR`), the frame rate, the one causal, invertible
pixel <-> model mapping (:func:`fit_norm`, :func:`normalise`, :func:`denormalise`), velocities and
accelerations (:func:`derivatives`, THE function for real and generated sequences), and the mirror and
augmentation of a normalised sequence (:func:`flip`, :func:`augment`).

``training.data`` (the dataset) re-exports every name, so ``data.normalise`` and friends keep working.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

FPS = 25
"""Frame rate of every piece, window and model (SPEC.md section 1)."""
N_POINTS = 68
FACE_SIZE = 0.45
"""Default normalised face size (SPEC.md section 2, weights metadata ``norm.face_size``)."""

REGIONS: dict[str, np.ndarray] = {
    "jaw": np.arange(0, 17),
    "right_brow": np.arange(17, 22),
    "left_brow": np.arange(22, 27),
    "nose_bridge": np.arange(27, 31),
    "nose_base": np.arange(31, 36),
    "right_eye": np.arange(36, 42),
    "left_eye": np.arange(42, 48),
    "outer_lips": np.arange(48, 60),
    "inner_lips": np.arange(60, 68),
}
"""iBUG/dlib 68-point regions ("right" = the subject's right = image left), SPEC.md section 1."""


def _mirror_permutation() -> np.ndarray:
    """Point i of a horizontally flipped face is point ``MIRROR[i]`` of the original (an involution)."""
    pairs = [(i, 16 - i) for i in range(8)]                       # jaw 0..16, chin 8 fixed
    pairs += [(17 + i, 26 - i) for i in range(5)]                 # brows 17-21 <-> 26-22
    pairs += [(31, 35), (32, 34)]                                 # nose base, 33 fixed; bridge fixed
    pairs += [(36, 45), (37, 44), (38, 43), (39, 42), (40, 47), (41, 46)]  # eyes
    pairs += [(48, 54), (49, 53), (50, 52), (55, 59), (56, 58)]   # outer lips, 51 and 57 fixed
    pairs += [(60, 64), (61, 63), (65, 67)]                       # inner lips, 62 and 66 fixed
    m = np.arange(N_POINTS)
    for a, b in pairs:
        m[a], m[b] = b, a
    return m


MIRROR: np.ndarray = _mirror_permutation()
"""Mirror permutation (68,): a flipped face is ``x -> 1 - x`` then ``new[i] = old[MIRROR[i]]``."""


class DataError(ValueError):
    """Bad data or arguments: the message says what was wrong and how to fix it."""


# --------------------------------------------------------------------------------------------------
# normalisation (SPEC.md section 2)
# --------------------------------------------------------------------------------------------------
@dataclass
class NormParams:
    """Constants of the causal normalisation: ``u = 0.5 + (x - cx) * scale`` (same for y with cy)."""

    cx: float
    cy: float
    scale: float
    face_size: float = FACE_SIZE

    def to_dict(self) -> dict:
        return asdict(self)


def fit_norm(obs_px: np.ndarray, face_size: float = FACE_SIZE) -> NormParams:
    """Fit the normalisation on the observed frames only.

    obs_px (K, 68, 2) or (68, 2) pixels, K >= 1. Per frame the bounding box of the 68 points gives a centre
    (bx, by) and size max(w, h); cx, cy = mean centre, s = mean size, scale = face_size / s.
    """
    obs = np.asarray(obs_px, dtype=np.float64)
    if obs.ndim == 2:
        obs = obs[None]
    if obs.ndim != 3 or obs.shape[1:] != (N_POINTS, 2) or obs.shape[0] < 1:
        raise DataError(f"fit_norm needs observed frames of shape (K>=1, 68, 2), got {obs.shape}")
    if not np.isfinite(obs).all():
        raise DataError("fit_norm: observed frames contain NaN/inf; clean the clip first (load_pieces)")
    if not (math.isfinite(face_size) and face_size > 0):
        raise DataError(f"face_size must be a positive number, got {face_size}")
    lo, hi = obs.min(axis=1), obs.max(axis=1)            # (K, 2)
    centre = (lo + hi) / 2.0
    s = float(np.max(hi - lo, axis=1).mean())
    if not s > 1e-9:
        raise DataError("fit_norm: the observed face has zero size (all points equal); check the landmarks")
    return NormParams(cx=float(centre[:, 0].mean()), cy=float(centre[:, 1].mean()), scale=face_size / s,
                      face_size=float(face_size))


def normalise(seq_px: np.ndarray, params: NormParams) -> np.ndarray:
    """(..., 68, 2) pixels -> model space: ``0.5 + (p - c) * scale``. float32 out."""
    seq = np.asarray(seq_px, dtype=np.float64)
    c = np.array([params.cx, params.cy])
    return (0.5 + (seq - c) * params.scale).astype(np.float32)


def denormalise(seq_norm: np.ndarray, params: NormParams) -> np.ndarray:
    """(..., 68, 2) model space -> pixels: ``c + (u - 0.5) / scale``. float32 out."""
    seq = np.asarray(seq_norm, dtype=np.float64)
    c = np.array([params.cx, params.cy])
    return (c + (seq - 0.5) / params.scale).astype(np.float32)


# --------------------------------------------------------------------------------------------------
# derivatives (SPEC.md section 3)
# --------------------------------------------------------------------------------------------------
def derivatives(pos, vel0):
    """Velocities and accelerations: THE function for real and generated sequences.

    pos (..., T, 136), vel0 (..., 136) numpy arrays or torch tensors (the same type comes back):
    ``vel_0 = vel0``, ``vel_t = pos_t - pos_{t-1}``; ``acc_0 = 0``, ``acc_t = vel_t - vel_{t-1}``.
    """
    if isinstance(pos, np.ndarray):
        vel0 = np.asarray(vel0, dtype=pos.dtype)
        vel = np.concatenate([vel0[..., None, :], pos[..., 1:, :] - pos[..., :-1, :]], axis=-2)
        acc = np.concatenate([np.zeros_like(vel[..., :1, :]), vel[..., 1:, :] - vel[..., :-1, :]], axis=-2)
        return vel, acc
    import torch

    if not isinstance(pos, torch.Tensor):
        raise DataError(f"derivatives: pos must be a numpy array or a torch tensor, got {type(pos).__name__}")
    vel0 = torch.as_tensor(vel0, dtype=pos.dtype, device=pos.device)
    vel = torch.cat([vel0.unsqueeze(-2), pos[..., 1:, :] - pos[..., :-1, :]], dim=-2)
    acc = torch.cat([torch.zeros_like(vel[..., :1, :]), vel[..., 1:, :] - vel[..., :-1, :]], dim=-2)
    return vel, acc


# --------------------------------------------------------------------------------------------------
# flip, augmentation, windows
# --------------------------------------------------------------------------------------------------
def flip(seq):
    """Mirror in normalised coordinates: ``x -> 1 - x`` then re-index with :data:`MIRROR`.

    seq (..., 68, 2) or (..., 136), numpy or torch; the same shape and type come back.
    """
    flat = seq.shape[-1] == 2 * N_POINTS
    if not flat and tuple(seq.shape[-2:]) != (N_POINTS, 2):
        raise DataError(f"flip needs (..., 68, 2) or (..., 136), got {tuple(seq.shape)}")
    s = seq.reshape(*seq.shape[:-1], N_POINTS, 2) if flat else seq
    if isinstance(s, np.ndarray):
        out = s[..., MIRROR, :].copy()
    else:
        import torch

        out = s[..., torch.as_tensor(MIRROR, device=s.device), :].clone()
    out[..., 0] = 1.0 - out[..., 0]
    return out.reshape(seq.shape) if flat else out


def _window_room(seq: np.ndarray, lim: float = 0.99) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis translation room (lo, hi) that keeps every point of seq (..., 68, 2) in [0, lim]."""
    pts = seq.reshape(-1, 2)
    mn, mx = pts.min(axis=0), pts.max(axis=0)
    return -mn, lim - mx      # allowed offsets: [-mn, lim - mx] (empty where mn < 0 or mx > lim)


def augment(seq: np.ndarray, rng: np.random.Generator, rescale: tuple[float, float] = (0.7, 1.0),
            translate: bool = True, flip_prob: float = 0.5) -> np.ndarray:
    """One augmentation, constant over the sequence (SUHMO.md section 2). seq (T, 68, 2) normalised.

    1. rescale about (0.5, 0.5) by a factor uniform in ``rescale``;
    2. mirror (:func:`flip`) with probability ``flip_prob``;
    3. translate by an offset uniform, per axis, in the room that keeps the whole sequence inside
       [0, 0.99]^2 (no translation on an axis where the sequence does not fit).
    Flipping before translating (the brief lists it after) is the same distribution of faces and motions
    and keeps the [0, 0.99] guarantee (x -> 1 - x would map 0.99 to 0.01 but 0 to 1).
    """
    lo, hi = float(rescale[0]), float(rescale[1])
    if not (0 < lo <= hi) or not (0 <= flip_prob <= 1):
        raise DataError(f"augment: need 0 < rescale[0] <= rescale[1] and 0 <= flip_prob <= 1, "
                        f"got rescale={rescale}, flip_prob={flip_prob}")
    out = np.asarray(seq, dtype=np.float64)
    f = rng.uniform(lo, hi)
    out = 0.5 + (out - 0.5) * f
    if rng.random() < flip_prob:
        out = flip(out)
    if translate:
        rlo, rhi = _window_room(out)
        u = rng.random(2)
        off = np.where(rhi >= rlo, rlo + u * (rhi - rlo), 0.0)
        out = out + off
    return out.astype(np.float32)
