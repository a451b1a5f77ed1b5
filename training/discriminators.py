"""SUHMo discriminators (SUHMO.md section 5; sizes in :class:`DConfig`, presets :data:`D_PRESETS`), all
taking ``features (B,T,408)`` (``training.losses.features``) and the observed count ``K``:
:class:`FrameD` -> ``(B,T)``, :class:`WindowD` (marginal multi-scale) -> ``(B,)``, :class:`JointWindowD`
(pairs, batch-pool) -> ``(B/2,)``. Every D standardises its input first (:class:`_Scaled`,
:func:`feature_stats`).

Notation of the shape comments: ``training.model_config``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from training.model_config import FEAT, N_COORDS, ModelConfigError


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
        self.net = nn.Sequential(nn.Linear(cfg.d_in, fh), nn.LeakyReLU(0.2), nn.Linear(fh, fh), nn.LeakyReLU(0.2), nn.Linear(fh, 1))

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
        self.score = nn.Linear(cfg.hidden, 1)
        self.proj = nn.Linear(cfg.hidden, cfg.hidden)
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
