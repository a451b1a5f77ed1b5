"""Reference inference (SPEC.md section 6): :class:`NoiseSettings`, :func:`make_pair` (the augmented
partner and the initial velocities of one reference face), :class:`ReferenceAnimator` (one reference,
endless ``step()``) and :func:`generate` (batched).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch.nn.utils import parametrize

from training import data
from training.model_config import N_COORDS, ModelConfigError
from training.prng import latent_key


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
