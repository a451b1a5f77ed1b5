"""The validation of a training run (``training.train``, ``--val-every``): a fixed set of real windows and
the score that selects ``best.pt``.

``--val-n`` fixed windows of the val split (``data.eval_windows``, normalised from their first frame), one
reference frame each, rolled out ``--val-frames`` frames with the reference inference of SPEC.md section 6
(``reference.generate``: augmented partner, random initial velocity, default noise, fixed seed). Metrics,
on the reference frame plus the roll-out, generated vs real:

- ``speed_ratio`` = mean |p_t - p_{t-1}| (over points and frames) of generated / of real (ideal 1);
- ``fd``: Frechet distance (``metrics.frechet_distance`` with ``eps`` :data:`FD_EPS`) of per-window
  descriptors (:func:`window_descriptors`: DCT-II coefficients 1..8 of the head-centre trajectory, 1..4 of
  the log face size, per-region log mean / log std of point speed and log mean non-rigid speed), z-scored
  with the real windows' mean and std;
- ``score = fd + |ln speed_ratio|`` (lower is better; ``inf`` when the roll-out is not finite) selects
  ``best.pt``. ``fd_floor`` (logged once): the same FD between two disjoint halves of the real windows.

``--val-long-s`` adds the same scores of the windows that many seconds into the roll-out (``late_*``),
summed into ``score``.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import fft as sfft

from training import data, reference
from training import metrics as M

REGION_SLICES = {"jaw": slice(0, 17), "brows": slice(17, 27), "nose": slice(27, 36),
                 "eyes": slice(36, 48), "mouth": slice(48, 68)}
_EPS = 1e-5
FD_EPS = 1e-9
"""The regulariser of the descriptors' covariance in the FD (``metrics.frechet_from_stats``)."""


def window_descriptors(seq: np.ndarray) -> np.ndarray:
    """Per-window motion descriptors: ``seq (N, T, 136 or 68x2)`` normalised -> ``(N, 35)`` float64.

    - head centre ``c_t`` (mean of the 68 points) minus its window mean, orthonormal DCT-II along time,
      coefficients 1..8 of x and y (16);
    - ``log(size_t / mean size)`` (bounding-box ``max(w, h)``), DCT coefficients 1..4 (4);
    - per region (jaw, brows, nose, eyes, mouth) of point speed ``|p_t - p_{t-1}|``: ``log(mean + eps)``,
      ``log(std over time of the region mean + eps)``, and the log mean of the non-rigid speed (point
      velocity minus the mean velocity of all 68 points) (15). ``eps = 1e-5``.
    """
    x = np.asarray(seq, dtype=np.float64)
    n, t = x.shape[:2]
    x = x.reshape(n, t, 68, 2)
    kc = min(8, t - 1)
    c = x.mean(2)
    c = c - c.mean(1, keepdims=True)
    dc = sfft.dct(c, type=2, norm="ortho", axis=1)[:, 1:1 + kc].reshape(n, -1)
    dc = np.pad(dc, ((0, 0), (0, 16 - dc.shape[1])))
    size = np.maximum(np.ptp(x[..., 0], axis=2), np.ptp(x[..., 1], axis=2))
    ls = np.log(np.maximum(size, 1e-9))
    ls = ls - ls.mean(1, keepdims=True)
    ks = min(4, t - 1)
    ds = sfft.dct(ls, type=2, norm="ortho", axis=1)[:, 1:1 + ks]
    ds = np.pad(ds, ((0, 0), (0, 4 - ds.shape[1])))
    v = np.diff(x, axis=1)                                   # (N, T-1, 68, 2)
    sp = np.linalg.norm(v, axis=-1)                          # (N, T-1, 68)
    nr = np.linalg.norm(v - v.mean(2, keepdims=True), axis=-1)
    reg = []
    for sl in REGION_SLICES.values():
        r = sp[:, :, sl].mean(2)                             # (N, T-1)
        reg += [np.log(r.mean(1) + _EPS), np.log(r.std(1) + _EPS), np.log(nr[:, :, sl].mean((1, 2)) + _EPS)]
    return np.concatenate([dc, ds, np.stack(reg, 1)], 1)


class Validator:
    """The fixed validation set of a run and its score (see the module doc)."""

    def __init__(self, pieces, n: int, frames: int, seed: int, long_frames: int = 0):
        self.long_frames = int(long_frames)
        win, _ = data.eval_windows(pieces, length=frames + 1, n=n, seed=seed + 1000)
        self.real = win.reshape(n, frames + 1, 136)                # (N, 1+frames, 136)
        self.refs = self.real[:, 0]
        self.frames, self.seed = frames, seed + 2000
        d = window_descriptors(self.real)
        self.mu, self.sd = d.mean(0), d.std(0) + 1e-6
        self.real_desc = (d - self.mu) / self.sd
        self.real_speed = float(np.abs(np.diff(self.real.reshape(n, frames + 1, 68, 2), axis=1)).sum(-1).mean())
        h = n // 2
        self.fd_floor = M.frechet_distance(self.real_desc[:h], self.real_desc[h:2 * h], eps=FD_EPS)

    def score_sequences(self, gen_seq: np.ndarray) -> dict:
        """``gen_seq (N, 1+frames, 136)`` -> ``{score, fd, speed_ratio, finite}``."""
        n = gen_seq.shape[0]
        if not np.isfinite(gen_seq).all():
            return {"score": math.inf, "fd": math.inf, "speed_ratio": math.nan, "finite": 0.0}
        g = gen_seq.reshape(n, -1, 68, 2)
        speed = float(np.abs(np.diff(g, axis=1)).sum(-1).mean())
        ratio = speed / max(self.real_speed, 1e-12)
        desc = (window_descriptors(gen_seq) - self.mu) / self.sd
        fd = M.frechet_distance(desc, self.real_desc, eps=FD_EPS)
        score = fd + abs(math.log(max(ratio, 1e-12)))
        if not math.isfinite(score):
            score = math.inf
        return {"score": score, "fd": fd, "speed_ratio": ratio, "finite": 1.0}

    def __call__(self, gen) -> dict:
        out = reference.generate(gen, self.refs, self.frames + self.long_frames, reference.NoiseSettings(), seed=self.seed)
        seq = np.concatenate([self.refs[:, None], out[:, :self.frames]], 1)
        res = self.score_sequences(seq)
        if self.long_frames:
            # the same scores on the windows long_frames into the stream (drift, growth, slowing down)
            late = self.score_sequences(out[:, self.long_frames - 1:])
            res.update({f"late_{k}": v for k, v in late.items()})
            res["score"] = res["score"] + late["score"]
        return res
