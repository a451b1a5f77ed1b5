"""Reference generators that are not models: a static face and a procedural Perlin/fBm head bob.

These are the rows every report carries next to the trained models (``training.evaluate``): the static
baseline (the reference frame repeated, what an L2 model collapses to) and the head bob a game developer
would write instead of a model: rigid fBm motion of the reference face (translation, roll, scale),
optionally a noise-driven talking mouth and detector-like white jitter, with amplitudes matched to
real_train (:func:`fit_amplitudes`).

Both follow the generator interface of ``training.models.generate``:
``generate(refs (N, 136) normalised, n_frames, seed) -> (N, n_frames, 136)`` frames after the reference.

Motion model of the head bob, per sequence, with ``n(t)`` = 1-D fBm (``octaves`` of Perlin gradient noise,
frequency ``base_hz * lacunarity^o``, amplitude ``persistence^o``) and ``d(t) = n(t) - n(0)``:
    X_t = c_ref + [tx, ty](t) + exp(ls(t)) R(roll(t)) (M_t(X_ref) - c_ref) + jitter_t
where ``M_t`` opens the mouth by ``open(t) = mouth_amp * max(0, n_mouth(t))`` IOD along the face's down
axis (lower lips 1, chin 0.6, lower jaw 0.3), ``c_ref`` the reference's head centre (points 27-47).
"""
from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from . import metrics as M

N_POINTS = 68
# Mouth opening weights along the face's down axis: lower outer lip, lower inner lip, chin and jaw.
_MOUTH_WEIGHTS = np.zeros(N_POINTS)
_MOUTH_WEIGHTS[[55, 56, 57, 58, 59]] = [0.8, 1.0, 1.0, 1.0, 0.8]
_MOUTH_WEIGHTS[[65, 66, 67]] = [0.9, 1.0, 0.9]
_MOUTH_WEIGHTS[[48, 54, 60, 64]] = 0.35
_MOUTH_WEIGHTS[[6, 7, 8, 9, 10]] = [0.4, 0.55, 0.6, 0.55, 0.4]
_MOUTH_WEIGHTS[[4, 5, 11, 12]] = [0.15, 0.3, 0.3, 0.15]


class ProceduralError(ValueError):
    """Bad settings or inputs for a procedural generator; the message names the fix."""


@dataclass
class ProceduralConfig:
    """Settings of the head bob. Amplitudes are RMS deviations from frame 0 over ``match_frames`` frames."""

    amp_tx: float = 0.010        # head-centre x, model units
    amp_ty: float = 0.008        # head-centre y, model units
    amp_log_scale: float = 0.02  # log IOD
    amp_roll: float = 0.02       # radians
    base_hz: float = 0.3         # frequency of the slowest octave
    octaves: int = 4
    persistence: float = 0.5
    lacunarity: float = 2.0
    mouth: bool = False
    mouth_amp: float = 0.0       # IOD units of the opening's RMS
    mouth_hz: float = 3.5        # syllable rate
    jitter: float = 0.0          # std of white per-point jitter, IOD units
    match_frames: int = 40

    def validate(self) -> None:
        for k in ("amp_tx", "amp_ty", "amp_log_scale", "amp_roll", "mouth_amp", "jitter"):
            v = getattr(self, k)
            if not (np.isfinite(v) and 0 <= v < 10):
                raise ProceduralError(f"{k} must be a finite amplitude in [0, 10), got {v}")
        if not (0 < self.base_hz <= 12.5 and 0 < self.mouth_hz <= 12.5):
            raise ProceduralError("base_hz and mouth_hz must lie in (0, 12.5] Hz (the Nyquist limit at 25 fps)")
        if not (1 <= self.octaves <= 8 and 0 < self.persistence <= 1 and self.lacunarity >= 1):
            raise ProceduralError("need 1 <= octaves <= 8, 0 < persistence <= 1 and lacunarity >= 1")
        if self.match_frames < 2:
            raise ProceduralError(f"match_frames must be >= 2, got {self.match_frames}")


def perlin_1d(u: np.ndarray, grads: np.ndarray) -> np.ndarray:
    """1-D Perlin gradient noise. u (..., T) >= 0 lattice coordinates, grads (..., L) gradients in [-1, 1]
    with L > floor(max u) + 1. Quintic fade; value = lerp(g_i f, g_{i+1} (f - 1), fade(f)) x 2, in about
    [-1, 1], 0 on lattice points."""
    i = np.floor(u).astype(np.int64)
    fr = u - i
    g0 = np.take_along_axis(grads, i, -1)
    g1 = np.take_along_axis(grads, i + 1, -1)
    fade = fr * fr * fr * (fr * (fr * 6 - 15) + 10)
    return 2.0 * (g0 * fr + fade * (g1 * (fr - 1) - g0 * fr))


def fbm(n_seq: int, n_frames: int, base_hz: float, octaves: int, persistence: float, lacunarity: float,
        rng: np.random.Generator, channels: int = 1) -> np.ndarray:
    """fBm noise (n_seq, channels, n_frames) at 25 fps with a random phase per sequence, channel, octave."""
    t = np.arange(n_frames) / M.FPS
    out = np.zeros((n_seq, channels, n_frames))
    for o in range(octaves):
        f = base_hz * lacunarity ** o
        phase = rng.uniform(0, 64, (n_seq, channels, 1))
        u = phase + f * t[None, None, :]
        grads = rng.uniform(-1, 1, (n_seq, channels, int(np.ceil(u.max())) + 2))
        out += persistence ** o * perlin_1d(u, grads)
    return out


def _unit_rms(cfg: ProceduralConfig, hz: float, octaves: int, n: int = 2000, seed: int = 12345,
              from_zero: bool = True) -> float:
    """Monte-Carlo RMS of the unit noise (deviation from frame 0 when from_zero) over match_frames frames."""
    rng = np.random.default_rng(seed)
    x = fbm(n, cfg.match_frames + 1, hz, octaves, cfg.persistence, cfg.lacunarity, rng)[:, 0]
    if from_zero:
        return float(np.sqrt(np.mean((x[:, 1:] - x[:, :1]) ** 2)))
    return float(np.sqrt(np.mean(np.maximum(x, 0) ** 2)))


class ProceduralHeadBob:
    """Perlin/fBm head bob of a reference face (the module doc gives the motion model)."""

    def __init__(self, cfg: ProceduralConfig | None = None):
        self.cfg = cfg or ProceduralConfig()
        self.cfg.validate()
        self._k_rigid = 1.0 / max(_unit_rms(self.cfg, self.cfg.base_hz, self.cfg.octaves), 1e-12)
        self._k_mouth = 1.0 / max(_unit_rms(self.cfg, self.cfg.mouth_hz, 2, from_zero=False), 1e-12)

    def generate(self, refs: np.ndarray, n_frames: int, seed: int = 0) -> np.ndarray:
        """refs (N, 136) normalised reference faces -> (N, n_frames, 136) float32 frames after them."""
        refs = _check_refs(refs, n_frames)
        cfg, rng = self.cfg, np.random.default_rng(seed)
        n = len(refs)
        x0 = refs.reshape(n, N_POINTS, 2).astype(np.float64)
        c, dist, roll0, _ = M.rigid_canonical(x0)
        noise = fbm(n, n_frames + 1, cfg.base_hz, cfg.octaves, cfg.persistence, cfg.lacunarity, rng, 4)
        d = (noise - noise[..., :1])[..., 1:] * self._k_rigid  # (N, 4, T), 0 at the reference
        amps = np.array([cfg.amp_tx, cfg.amp_ty, cfg.amp_log_scale, cfg.amp_roll])[None, :, None]
        d = d * amps
        shape = np.broadcast_to(x0[:, None], (n, n_frames, N_POINTS, 2)).copy()
        if cfg.mouth and cfg.mouth_amp > 0:
            mo = fbm(n, n_frames + 1, cfg.mouth_hz, 2, 0.5, 2.0, rng)[:, 0, 1:]
            opening = cfg.mouth_amp * self._k_mouth * np.maximum(mo, 0) * dist[:, None]  # (N, T) model units
            down = np.stack([-np.sin(roll0), np.cos(roll0)], -1)  # the face's +y axis
            shape += opening[..., None, None] * _MOUTH_WEIGHTS[None, None, :, None] * down[:, None, None, :]
        q = shape - c[:, None, None, :]
        s = np.exp(d[:, 2])[..., None]
        cos, sin = np.cos(d[:, 3])[..., None], np.sin(d[:, 3])[..., None]
        rot = np.stack([cos * q[..., 0] - sin * q[..., 1], sin * q[..., 0] + cos * q[..., 1]], -1)
        out = c[:, None, None, :] + np.stack([d[:, 0], d[:, 1]], -1)[:, :, None, :] + s[..., None] * rot
        if cfg.jitter > 0:
            out += rng.normal(0, cfg.jitter, out.shape) * dist[:, None, None, None]
        return out.reshape(n, n_frames, 2 * N_POINTS).astype(np.float32)


class StaticBaseline:
    """The reference frame repeated: no motion at all (the collapse of a mean-regression model)."""

    def generate(self, refs: np.ndarray, n_frames: int, seed: int = 0) -> np.ndarray:
        refs = _check_refs(refs, n_frames)
        return np.repeat(refs[:, None, :], n_frames, axis=1).astype(np.float32)


def _check_refs(refs: np.ndarray, n_frames: int) -> np.ndarray:
    r = np.asarray(refs, dtype=np.float64)
    if r.ndim == 3 and r.shape[1:] == (N_POINTS, 2):
        r = r.reshape(len(r), 2 * N_POINTS)
    if r.ndim != 2 or r.shape[1] != 2 * N_POINTS or len(r) < 1:
        raise ProceduralError(f"refs must be (N >= 1, 136) normalised faces, got {np.shape(refs)}")
    if not np.isfinite(r).all():
        raise ProceduralError("refs contain NaN/inf; pass cleaned, normalised reference faces")
    if not (isinstance(n_frames, (int, np.integer)) and 1 <= n_frames <= 1_000_000):
        raise ProceduralError(f"n_frames must be an integer in 1..1000000, got {n_frames}")
    return r


# ------------------------------------------------------------------------------ amplitude matching
def mouth_opening(x: np.ndarray) -> np.ndarray:
    """Inner-lip opening (distance of points 62 and 66) in IOD units, (..., 68, 2) -> (...)."""
    x = M.as_points(x)
    return np.linalg.norm(x[..., 66, :] - x[..., 62, :], axis=-1) / np.maximum(M.iod(x), 1e-12)


def fit_amplitudes(real: np.ndarray, match_frames: int = 40) -> dict:
    """Amplitudes of the head bob from real windows (N, T >= match_frames + 1, 68, 2), normalised from frame 0.

    Rigid channels: RMS of r_t - r_0 over frames 1..match_frames. Mouth: RMS of the opening above each
    window's minimum, the amplitude of a half-wave rectified noise. Jitter: std of the second-difference
    residual ``y_t - (y_{t-1} + y_{t+1}) / 2`` of canonical shapes divided by sqrt(1.5) (the white-noise
    factor): an upper bound, since real expression changes add to it, scaled by 0.5 to stay detector-like.
    """
    x = M.as_sequences(real)
    if x.shape[1] < match_frames + 1:
        raise ProceduralError(f"need windows of >= {match_frames + 1} frames to fit amplitudes, got {x.shape[1]}")
    x = x[:, :match_frames + 1]
    sig = M.rigid_signals(x)
    dev = sig[:, 1:] - sig[:, :1]
    amp = np.sqrt(np.mean(dev ** 2, axis=(0, 1)))
    mo = mouth_opening(x)
    mouth = float(np.sqrt(np.mean((mo - mo.min(1, keepdims=True)) ** 2)))
    _, _, _, y = M.rigid_canonical(x)
    res = y[:, 1:-1] - 0.5 * (y[:, :-2] + y[:, 2:])
    jitter = float(0.5 * np.std(res) / np.sqrt(1.5))
    return {"amp_tx": float(amp[0]), "amp_ty": float(amp[1]), "amp_log_scale": float(amp[2]),
            "amp_roll": float(amp[3]), "mouth_amp": mouth, "jitter": jitter, "match_frames": int(match_frames)}


VARIANTS = ("procedural", "procedural+mouth", "procedural+mouth+jitter")


def make_variant(name: str, amplitudes: dict) -> ProceduralHeadBob:
    """One of :data:`VARIANTS`: head only; with a talking mouth; with mouth and detector-like jitter."""
    if name not in VARIANTS:
        raise ProceduralError(f"unknown procedural variant {name!r}; choose one of {', '.join(VARIANTS)}")
    keys = {f for f in ProceduralConfig.__dataclass_fields__}
    cfg = ProceduralConfig(**{k: v for k, v in amplitudes.items() if k in keys})
    cfg = replace(cfg, mouth="mouth" in name, jitter=cfg.jitter if "jitter" in name else 0.0)
    if not cfg.mouth:
        cfg = replace(cfg, mouth_amp=0.0)
    return ProceduralHeadBob(cfg)


def main(argv=None) -> int:
    """Prints amplitudes fitted on a data folder's train split (what evaluate.py freezes)."""
    ap = argparse.ArgumentParser(description="Fit procedural head-bob amplitudes on real_train and print them.")
    ap.add_argument("--data", default=None, help="data folder with clips.tsv and landmarks/ (default: ../shared/data)")
    ap.add_argument("--windows", type=int, default=2000, help="number of real_train windows to fit on")
    ap.add_argument("--seed", type=int, default=0, help="window sampling seed")
    args = ap.parse_args(argv)
    from . import data
    wins, _ = data.eval_windows(data.load_pieces(args.data, split="train"), 41, args.windows, args.seed)
    print(json.dumps(fit_amplitudes(wins), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
