"""Long-horizon training (../shared/docs/STATE.md sections 3-4): persistent generator streams, the real
windows the discriminators compare them with, augmentation in state space and the EMA generator (the
objectives of the recipe, the slow D's features and the moments loss are in ``training.losses``).

- :class:`Cohorts`: ``C`` batches of generator streams carried across iterations. Each iteration one
  cohort advances ``window`` frames WITH gradients (truncated back-propagation: the stream is detached
  before the window), so the generator is trained on its own output at every age. A cohort restarts
  from fresh real windows when it reaches its target age, drawn from an exponential distribution with
  mean ``mean_s`` seconds, capped at ``max_s``: ages span 0 to several minutes. Each cohort keeps its
  last ``slow_frames`` states (detached) for the slow D.
- :class:`LaggedSampler`: real windows whose state reference is an EARLIER frame of the same piece (lag
  0 .. ``max_lag``), normalised at that reference and augmented as one stretch, so the pose that the D
  sees is "change since the reference" for real and generated windows alike (a generated window at
  age 60 s is compared with real windows 0-20 s after their reference; real pose change is stationary
  over those lags, STATE.md section 1).
- the slow D reads ``slow_frames`` (8 s) at ``slow_stride`` (5 fps) = 40 samples (``losses.slow_features``),
  the band (0.1-2 Hz) where real head motion keeps most of its power.
- :class:`StateAugment`: differentiable augmentation of real and fake state windows alike (mirror via
  the face model's mode map, small similarity jitter).
- :class:`EMA`: exponential moving average of G's parameters, evaluated and shipped.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch.nn.utils import parametrize

from training import data, generators
from training.stream import Stream
from training import state as face_state


@dataclass
class HorizonConfig:
    """Settings of the long-horizon recipe (the ``training.train`` flags ``--streams`` ... ``--ema``)."""

    cohorts: int = 4             # persistent stream batches (0 = off: the classic 40-frame roll-outs)
    window: int = 40             # frames advanced with gradients per iteration
    mean_s: float = 60.0         # mean stream age at restart (seconds, exponential)
    max_s: float = 300.0         # cap of the target age
    max_lag_s: float = 20.0      # real windows: largest lag between the reference frame and the window
    slow: bool = True            # the slow window D on 8 s at 5 fps
    slow_frames: int = 200
    slow_stride: int = 5
    augment: bool = True         # mirror + similarity jitter of real and fake state windows before every D
    jitter: tuple[float, float, float, float] = (0.02, 0.02, 0.05, 0.05)   # dx, dy, dlog_scale, droll
    ema: float = 0.999           # EMA decay of G's weights (0 = off)
    r1: float = 0.0              # R1 penalty weight on real windows (lazy, every r1_every D steps; 0 = off)
    w_bound: float = 1.0         # G loss on the squared excess beyond the bound knees (in margins)
    r1_every: int = 8


# --------------------------------------------------------------------------------------------------
# real windows with a lagged reference
# --------------------------------------------------------------------------------------------------
class LaggedSampler:
    """Pairs of real windows ``(2n, 1 + length, 136)`` (the frame before the window first), normalised at a
    reference frame ``lag`` frames before the window start (``lag`` uniform in ``0..max_lag`` within the
    piece) and augmented as one stretch; ``ref (2n, 136)`` is the un-augmented reference frame. Windows are
    drawn uniformly over all windows of all pieces, or with ``by_person`` every person weighing the same
    (uniform over that person's windows), so a person with one long clip does not fill the pool."""

    def __init__(self, pieces, length: int, max_lag: int, seed: int, face_size: float = data.FACE_SIZE,
                 by_person: bool = False):
        self.length, self.max_lag, self.face_size = int(length), int(max_lag), face_size
        self.pieces = [p for p in pieces if len(p) >= self.length + 2]
        if not self.pieces:
            raise data.DataError(f"no piece has {self.length + 2} frames for {self.length}-frame windows; "
                                 "use a shorter window or more data")
        self.rng = np.random.default_rng(seed)
        n = np.array([len(p) - self.length - 1 for p in self.pieces], dtype=np.float64)
        if by_person:
            who = [p.person for p in self.pieces]
            per = {w: sum(k for k, v in zip(n, who) if v == w) for w in set(who)}
            n = np.array([k / per[w] for k, w in zip(n, who)])
        self.p = n / n.sum()

    def sample(self, n_pairs: int) -> dict:
        rows = 2 * n_pairs
        pos = np.empty((rows, self.length, 136), np.float32)
        vel0 = np.empty((rows, 136), np.float32)
        ref = np.empty((rows, 136), np.float32)
        ref_aug = np.empty((rows, 136), np.float32)
        for r in range(rows):
            pc = self.pieces[int(self.rng.choice(len(self.pieces), p=self.p))]
            o = int(self.rng.integers(1, len(pc) - self.length))            # window frames o .. o+length-1
            lag = int(self.rng.integers(0, min(self.max_lag, o - 1) + 1)) if o > 1 else 0
            rf = o - lag
            lm = pc.landmarks
            stretch = data.normalise(lm[min(rf, o - 1):o + self.length], data.fit_norm(lm[rf], self.face_size))
            ref[r] = stretch[rf - min(rf, o - 1)].reshape(-1)
            aug = data.augment(stretch, self.rng)
            flat = aug.reshape(len(aug), 136)
            ref_aug[r] = flat[rf - min(rf, o - 1)]
            pos[r] = flat[-self.length:]
            vel0[r] = flat[-self.length] - flat[-self.length - 1]
        return {"pos": pos, "vel0": vel0, "ref": ref, "ref_aug": ref_aug}


def real_centred(gen: generators.Generator, b: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """States of lagged real windows minus their start offset ``C`` (the pose of the AUGMENTED reference
    relative to the un-augmented one, zero modes), and their initial velocity: the D's view.

    The generator's state keeps the augmentation's pose offset (a partner starts smaller or shifted), so
    in ``S`` a drift of the scale looks like a rescaled partner; in ``S - C`` it is a change since the
    row's own start, which real data bounds tightly at every lag (STATE.md section 1)."""
    dev = gen.face.mean.device
    pos, vel0, ref, ref_aug = (torch.from_numpy(b[k]).to(dev) for k in ("pos", "vel0", "ref", "ref_aug"))
    st, v0 = gen.encode_window(pos, vel0, ref)
    rp = gen.face.pose(ref)
    c = gen.face.encode(ref_aug, rp)
    c = torch.cat([c[:, :face_state.POSE], torch.zeros_like(c[:, face_state.POSE:])], -1)
    return st - c[:, None], v0


# --------------------------------------------------------------------------------------------------
# persistent streams
# --------------------------------------------------------------------------------------------------
def detach_stream(s: Stream) -> None:
    """Cut the graph of a stream in place (truncated back-propagation); the Transformer's fused projection
    weights are rebuilt from the current parameters (they would otherwise hold the old ones)."""
    for name in ("s", "v", "s_ref", "shown", "shown_v", "last_state", "ref_pose", "ident", "centre"):
        if hasattr(s, name) and isinstance(getattr(s, name), torch.Tensor):
            setattr(s, name, getattr(s, name).detach())
    st = s.state
    if isinstance(st, tuple):                                           # RNN (h, c, pool)
        s.state = tuple(t.detach() for t in st)
    else:                                                               # Transformer: caches + fused weights
        fresh = s.gen.start(None, s.partner, None)
        s.state = [{**f, **{k: v.detach() for k, v in old.items() if k in ("sk", "sv", "ck", "cv")}}
                   for f, old in zip(fresh, st)]
    s.engaged = s.engaged.detach()
    if getattr(s, "slow", None) is not None:
        s.slow.detach()


class Cohort:
    """One batch of persistent streams: the stream, its age (frames), target age, slow-D history."""

    def __init__(self):
        self.stream: Stream | None = None
        self.age = 0
        self.target = 0
        self.history: list[torch.Tensor] = []                           # detached states (B, D), oldest first
        self.restarts = 0


class Cohorts:
    """``cfg.cohorts`` persistent stream batches, advanced round-robin (see the module doc)."""

    def __init__(self, gen: generators.Generator, sampler: data.WindowSampler, n_pairs: int, cfg: HorizonConfig,
                 seed: int, device: torch.device | str = "cpu"):
        self.gen, self.sampler, self.n_pairs, self.cfg = gen, sampler, n_pairs, cfg
        self.device = torch.device(device)                              # where the streams live (G's device)
        # the restart schedule: ``seed`` is the run's seed on every rank of a multi-process run (the data
        # differ per rank through ``sampler``), so every rank restarts on the same iterations and runs the
        # same number of generator passes (spectral norm's power iteration advances on each one)
        self.rng = np.random.default_rng(seed + 4242)
        self.items = [Cohort() for _ in range(cfg.cohorts)]
        self.turn = 0

    def _target(self) -> int:
        mean, cap = self.cfg.mean_s * data.FPS, self.cfg.max_s * data.FPS
        return int(min(cap, max(self.cfg.window, self.rng.exponential(mean))))

    def _restart(self, c: Cohort) -> None:
        b = self.sampler.sample(self.n_pairs)
        pos, vel0, ref = (torch.from_numpy(b[key]).to(self.device) for key in ("pos", "vel0", "ref"))
        k = int(b["observed"])
        with torch.no_grad(), parametrize.cached():   # one spectral-norm pass whatever K is (ranks agree)
            stream, _ = self.gen.begin(pos[:, :k], vel0, ref=ref)
        c.stream, c.age, c.target = stream, 0, self._target()
        c.history = [st.detach() for st in stream.states]
        c.restarts += 1

    def advance(self) -> dict:
        """Advance the next cohort ``window`` frames with gradients. Returns ``state (B, 1+W, D)`` (the
        context frame, detached, then the window), ``state_vel0 (B, D)`` (velocity at the context),
        ``slow`` (``(B, slow_frames, D)`` history + window, or None while the stream is younger), ``age``
        (frames at the window start) and ``engaged`` (bound engagements in the window)."""
        c = self.items[self.turn]
        self.turn = (self.turn + 1) % len(self.items)
        if c.stream is None or c.age >= c.target:
            self._restart(c)
        s = c.stream
        s.gen = self.gen
        detach_stream(s)
        ctx, ctx_v = s.shown, s.shown_v          # what the frames show (the slow layer's sum, SPEC 9.8)
        e0 = s.engaged.clone()
        age = c.age
        with parametrize.cached():
            states, excess = [], []
            for _ in range(self.cfg.window):
                s.advance()
                states.append(s.shown)
                excess.append(s.excess)
        win = torch.stack(states, 1)                                    # (B,W,D)
        full = torch.cat([ctx[:, None], win], 1)
        slow = None
        need = self.cfg.slow_frames - self.cfg.window
        if self.cfg.slow and len(c.history) >= need:
            slow = torch.cat([torch.stack(c.history[-need:], 1), win], 1)
        c.history.extend(st.detach() for st in states)
        c.history = c.history[-self.cfg.slow_frames:]
        c.age += self.cfg.window
        centre = s.centre[:, None]                                      # the D sees S - C (real_centred)
        full = full - centre
        slow = None if slow is None else slow - centre
        return {"state": full, "state_vel0": ctx_v, "slow": slow, "age": age,
                "engaged": float((s.engaged - e0).float().mean()), "excess": torch.stack(excess, 1).mean()}


# --------------------------------------------------------------------------------------------------
# augmentation in state space
# --------------------------------------------------------------------------------------------------
class StateAugment:
    """Mirror (with the point re-indexing, through the face model) and a small similarity jitter, drawn
    per row and applied identically to a window's states (so velocities see the same map)."""

    def __init__(self, face: face_state.FaceState, cfg: HorizonConfig, device: torch.device | str = "cpu"):
        fm = face.model()
        m = fm.mean.reshape(68, 2)
        b = fm.basis.reshape(68, 2, -1)
        # mirror of an aligned shape: negate x, re-index (data.MIRROR): y' = P y
        pb = b[data.MIRROR].copy()
        pb[:, 0] *= -1
        pm = m[data.MIRROR].copy()
        pm[:, 0] *= -1
        self.mode_map = torch.from_numpy(fm.basis.T @ pb.reshape(136, -1)).float().to(device)      # (K,K)
        self.mode_off = torch.from_numpy(fm.basis.T @ (pm - m).reshape(-1)).float().to(device)      # (K,)
        self.jitter = torch.tensor(cfg.jitter, dtype=torch.float32, device=device)
        self.sign = torch.tensor([-1.0, 1.0, 1.0, -1.0], device=device)   # mirror of dx, dy, dlog_scale, droll

    def __call__(self, states: torch.Tensor, v0: torch.Tensor, gen: torch.Generator | None = None):
        """``states (B, T, D)``, ``v0 (B, D)`` -> augmented copies (``gen`` on the states' device)."""
        b = states.shape[0]
        flip = torch.rand(b, generator=gen, device=states.device) < 0.5
        pose, modes = states[..., :4], states[..., 4:]
        sign = self.sign
        fpose = pose * sign
        fmodes = modes @ self.mode_map.T + self.mode_off
        f = flip[:, None, None]
        pose = torch.where(f, fpose, pose)
        modes = torch.where(f, fmodes, modes)
        vp, vm = v0[..., :4], v0[..., 4:]
        vp = torch.where(flip[:, None], vp * sign, vp)
        vm = torch.where(flip[:, None], vm @ self.mode_map.T, vm)
        shift = (torch.rand(b, 4, generator=gen, device=states.device) * 2 - 1) * self.jitter
        pose = pose + shift[:, None]
        return torch.cat([pose, modes], -1), torch.cat([vp, vm], -1)


# --------------------------------------------------------------------------------------------------
# EMA
# --------------------------------------------------------------------------------------------------
class EMA:
    """``p_ema <- d p_ema + (1 - d) p`` after each G update (buffers copied), with the warm-up
    ``d = min(decay, (1 + n) / (10 + n))`` after ``n`` updates so a short run does not keep its random
    start; ``model`` is a deep copy of G in eval mode."""

    def __init__(self, gen: torch.nn.Module, decay: float):
        self.decay = float(decay)
        self.n = 0
        self.model = copy.deepcopy(gen).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, gen: torch.nn.Module) -> None:
        self.n += 1
        d = min(self.decay, (1.0 + self.n) / (10.0 + self.n))
        for pe, p in zip(self.model.parameters(), gen.parameters()):
            pe.mul_(d).add_(p.detach(), alpha=1.0 - d)
        for be, b in zip(self.model.buffers(), gen.buffers()):
            be.copy_(b)


def age_histogram(ages: list[int]) -> dict:
    """Share of windows per age band (seconds) for the logs."""
    a = np.asarray(ages, dtype=np.float64) / data.FPS
    bands = [(0, 10), (10, 30), (30, 60), (60, 120), (120, math.inf)]
    return {f"age_{lo}_{hi if hi != math.inf else 'inf'}s": float(((a >= lo) & (a < hi)).mean()) if len(a) else 0.0
            for lo, hi in bands}
