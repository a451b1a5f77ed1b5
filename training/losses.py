"""Losses of SUHMo and its baselines (SUHMO.md section 6, SPEC.md section 5).

Notation: a batch holds ``B = 2n`` rows (rows ``2i, 2i+1`` are partners), ``K`` observed frames and
``H`` generated frames, so a sequence has ``T = K + H`` frames of 136 coordinates (normalised model
space). The discriminators see per-frame features ``f_t = [p_t, v_t, a_t]`` (408), built by
``training.data.derivatives`` -- the SAME function for real and generated sequences, so the first
velocity of both is the window's ``vel_0`` and ``a_0 = 0``.

Discriminator scores: frame D ``s_F (B, T)``, marginal multi-scale window D ``s_W (B,)``, joint
multi-scale window D on pairs ``s_J (B/2,)``.

Hinge losses (one per discriminator ``D``, real ``r`` and generated ``g`` scores)::

    L_D(D) = mean(relu(1 - D(r))) + mean(relu(1 + D(g)))
    L_G(D) = -mean(D(g))

The frame D is scored on the generated frames ``K..T-1`` only (the observed frames are the same
real frames on both sides and carry no signal).

Generator objective of the ``gan`` and ``delta`` variants::

    L_G = w_F L_G(D_F) + w_W L_G(D_W) + w_J L_G(D_J)          (w = 1, 1, 1)
        + 0.01  * mean((p_gen[K:] - p_real[K:])^2)           (future frames, free running)
        + 0.001 * mean((recon - p_real[1:K])^2)              (one-step predictions of observed frames;
                                                              0 when K = 1)

Discriminator objective: ``L_D = L_D(D_F) + L_D(D_W) + L_D(D_J)`` (unweighted sum).

``l2`` (L2-only baseline): no discriminator at all, ``L_G = 0.01 MSE + 0.001 recon`` (the same two
terms with the same weights, so the size of the gradients is comparable across variants under the
same clip). ``delta``: the ``gan`` losses with a delta-head generator.

Ablations (comma list, recorded in the weights metadata):

- ``no-window-d``: the marginal and joint window D score one window, the full sequence (single scale);
- ``no-joint-d``: the joint D is dropped (``w_J`` term absent in both objectives);
- ``no-pair-g``: the generator runs without pair mixing (``GenConfig.pair_mixing = False``); losses
  unchanged.

Persistent streams (``training.horizon``, ``--streams``): G is scored on a window of its own endless
streams (``K = 1``: the context frame, then the window), the Ds on lagged real windows against it::

    L_G = sum_D w_D L_G(D)(window) + w_slow L_G(D_slow)(8-s window at 5 fps)
        + w_bound * excess                           (mean squared excess beyond the bound knees, in margins)
        + w_moments * L_mom                          (:class:`Moments`: log-RMS ratios of speed and spreads)
    L_D = sum_D L_D(D) + L_D(D_slow) + r1 * R1(D_W)  (R1 lazily, every ``r1_every`` D steps)

(:func:`stream_generator_loss`, :func:`stream_discriminator_loss`). The slow D reads
:func:`slow_features` (the state subsampled at 5 fps, its velocity and acceleration at that rate).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

VARIANTS = ("gan", "l2", "delta")
ABLATIONS = ("no-window-d", "no-joint-d", "no-pair-g")
#: ablations that only change a discriminator (meaningless for the L2-only variant)
D_ABLATIONS = ("no-window-d", "no-joint-d")


class LossConfigError(ValueError):
    """A variant / ablation combination that does not exist."""


def parse_ablation(text: str | tuple[str, ...] | list[str] | None) -> tuple[str, ...]:
    """``"none"`` / ``""`` / ``None`` -> ``()``; ``"no-joint-d,no-pair-g"`` -> sorted unique tuple.

    Raises ``LossConfigError`` naming the allowed values for an unknown name.
    """
    if text is None:
        return ()
    items = text.split(",") if isinstance(text, str) else list(text)
    out = set()
    for item in items:
        item = item.strip()
        if item in ("", "none"):
            continue
        if item not in ABLATIONS:
            raise LossConfigError(
                f"unknown ablation {item!r}: use none or a comma list of {', '.join(ABLATIONS)}")
        out.add(item)
    return tuple(sorted(out))


def ablation_string(ablation: tuple[str, ...]) -> str:
    """The metadata form: ``"none"`` or a comma list."""
    return ",".join(ablation) if ablation else "none"


@dataclass
class LossConfig:
    """Which terms are active and their weights (defaults: SUHMO.md section 6)."""

    variant: str = "gan"
    ablation: tuple[str, ...] = field(default_factory=tuple)
    w_frame: float = 1.0
    w_window: float = 1.0
    w_joint: float = 1.0
    w_mse: float = 0.01
    w_recon: float = 0.001

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise LossConfigError(f"unknown variant {self.variant!r}: use one of {', '.join(VARIANTS)}")
        self.ablation = parse_ablation(self.ablation)
        if self.variant == "l2":
            bad = [a for a in self.ablation if a in D_ABLATIONS]
            if bad:
                raise LossConfigError(
                    f"variant l2 has no discriminator, so ablation {', '.join(bad)} means nothing: "
                    "drop it or use --variant gan")

    @property
    def adversarial(self) -> bool:
        """True when discriminators are trained (``gan`` and ``delta``)."""
        return self.variant != "l2"

    @property
    def joint(self) -> bool:
        """True when the joint (pair) window D is used."""
        return self.adversarial and "no-joint-d" not in self.ablation

    @property
    def single_scale(self) -> bool:
        """True for the "w/o window-based D" ablation."""
        return "no-window-d" in self.ablation

    @property
    def pair_mixing(self) -> bool:
        """Generator pair mixing (False for the "1-sample G" ablation)."""
        return "no-pair-g" not in self.ablation


def hinge_d(real: torch.Tensor, fake: torch.Tensor) -> torch.Tensor:
    """``mean(relu(1 - real)) + mean(relu(1 + fake))``: scores of any shapes, scalar out."""
    return F.relu(1.0 - real).mean() + F.relu(1.0 + fake).mean()


def hinge_g(fake: torch.Tensor) -> torch.Tensor:
    """``-mean(fake)``: the generator side of the hinge loss."""
    return -fake.mean()


def features(pos: torch.Tensor, vel0: torch.Tensor) -> torch.Tensor:
    """``pos (B, T, 136)``, ``vel0 (B, 136)`` -> ``cat(pos, vel, acc) (B, T, 408)`` (SPEC.md section 3)."""
    from training import data

    vel, acc = data.derivatives(pos, vel0)
    return torch.cat([pos, vel, acc], dim=-1)


class Discriminators(nn.Module):
    """The set of discriminators one variant trains: ``frame``, ``window`` and (optionally) ``joint``.

    ``frame``: ``training.models.FrameD``; ``window``: ``WindowD``; ``joint``: ``JointWindowD`` (absent
    for ``no-joint-d``). Each is called as ``D(features (B, T, 408), K)``.
    """

    def __init__(self, frame: nn.Module, window: nn.Module, joint: nn.Module | None):
        super().__init__()
        self.frame = frame
        self.window = window
        self.joint = joint

    def load_feature_stats(self, stats: dict[str, torch.Tensor]) -> None:
        """Load one set of feature statistics (``discriminators.feature_stats``) into every window/frame D (the
        slow D of the long-horizon recipe reads other features and gets its own)."""
        for d in (self.frame, self.window, self.joint):
            if d is not None:
                d.load_feature_stats(stats)

    def scores(self, feats: torch.Tensor, observed: int) -> dict[str, torch.Tensor]:
        """``feats (B, T, 408)`` -> ``{"frame": (B, T-K), "window": (B,), "joint": (B/2,)}``."""
        out = {
            "frame": self.frame(feats, observed)[:, observed:],
            "window": self.window(feats, observed),
        }
        if self.joint is not None:
            out["joint"] = self.joint(feats, observed)
        return out

    def scores_real_fake(self, real: torch.Tensor, fake: torch.Tensor,
                         observed: int) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """Score real and generated ``(B, T, 408)`` in ONE call of each D (batch ``2B``: real rows then
        fake rows, pairs kept), so both sides see the same sampled windows and the sequential LSTM
        encoders run half as many steps. Returns ``(real_scores, fake_scores)`` as :meth:`scores`."""
        b = real.shape[0]
        both = self.scores(torch.cat([real, fake], 0), observed)
        split = {"frame": b, "window": b, "joint": b // 2}
        return ({k: v[:split[k]] for k, v in both.items()}, {k: v[split[k]:] for k, v in both.items()})


def _weights(cfg: LossConfig) -> dict[str, float]:
    w = {"frame": cfg.w_frame, "window": cfg.w_window}
    if cfg.joint:
        w["joint"] = cfg.w_joint
    return w


def discriminator_loss(ds: Discriminators, real_feats: torch.Tensor, fake_feats: torch.Tensor,
                       observed: int, cfg: LossConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """``L_D = sum_D hinge_d(D(real), D(fake))``; ``fake_feats`` must be detached from G. Real and fake
    go through each D in one batch (:meth:`Discriminators.scores_real_fake`: same windows for both).

    Returns the scalar loss and a dict of floats: ``d_frame``, ``d_window``, ``d_joint`` (when used),
    ``d`` (total) and the mean raw scores ``real_*`` / ``fake_*``, for the logs.
    """
    real, fake = ds.scores_real_fake(real_feats, fake_feats, observed)
    total = real_feats.new_zeros(())
    parts: dict[str, float] = {}
    for name in _weights(cfg):
        term = hinge_d(real[name], fake[name])
        total = total + term
        parts[f"d_{name}"] = float(term.detach())
        parts[f"real_{name}"] = float(real[name].detach().mean())
        parts[f"fake_{name}"] = float(fake[name].detach().mean())
    parts["d"] = float(total.detach())
    return total, parts


def reconstruction_terms(out: dict[str, torch.Tensor], real_pos: torch.Tensor,
                         observed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """MSE of the free-running future and of the one-step reconstruction of observed frames.

    ``out["pos"] (B, K+H, 136)`` vs ``real_pos (B, K+H, 136)`` on frames ``K..``; ``out["recon"]
    (B, K-1, 136)`` vs ``real_pos[:, 1:K]`` (zero when ``K = 1``).
    """
    mse = F.mse_loss(out["pos"][:, observed:], real_pos[:, observed:])
    recon = out.get("recon")
    if recon is None or recon.shape[1] == 0:
        rec = mse.new_zeros(())
    else:
        rec = F.mse_loss(recon, real_pos[:, 1:observed])
    return mse, rec


def generator_loss(out: dict[str, torch.Tensor], real_pos: torch.Tensor, vel0: torch.Tensor,
                   observed: int, ds: Discriminators | None,
                   cfg: LossConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """The generator objective of the module doc for one batch.

    ``out``: the generator's dict (``pos``, ``recon``); ``real_pos (B, K+H, 136)``; ``vel0 (B, 136)``;
    ``ds`` is ignored (may be None) for the ``l2`` variant. Returns the scalar loss and the float parts
    ``g_frame``, ``g_window``, ``g_joint``, ``adv``, ``mse``, ``recon``, ``g``.
    """
    mse, rec = reconstruction_terms(out, real_pos, observed)
    total = cfg.w_mse * mse + cfg.w_recon * rec
    parts = {"mse": float(mse.detach()), "recon": float(rec.detach())}
    if cfg.adversarial:
        if ds is None:
            raise LossConfigError(f"variant {cfg.variant} needs discriminators: build them first")
        # the D sees the generator's state (the landmarks themselves for the landmark state)
        fake = ds.scores(features(out.get("state", out["pos"]), out.get("state_vel0", vel0)), observed)
        adv = real_pos.new_zeros(())
        for name, w in _weights(cfg).items():
            term = hinge_g(fake[name])
            adv = adv + w * term
            parts[f"g_{name}"] = float(term.detach())
        total = total + adv
        parts["adv"] = float(adv.detach())
    parts["g"] = float(total.detach())
    return total, parts


# --------------------------------------------------------------------------------------------------
# persistent streams (training.horizon)
# --------------------------------------------------------------------------------------------------
def subsample(x: torch.Tensor, stride: int) -> torch.Tensor:
    """``(B, T, F)`` -> every ``stride``-th frame counted from the last one (so the newest frame is kept)."""
    t = x.shape[1]
    idx = torch.arange(t - 1, -1, -stride, device=x.device).flip(0)
    return x[:, idx]


def slow_features(states: torch.Tensor, stride: int) -> torch.Tensor:
    """Features of a slow window: the state subsampled, its velocity and acceleration at that rate."""
    s = subsample(states, stride)
    v = torch.cat([torch.zeros_like(s[:, :1]), s[:, 1:] - s[:, :-1]], 1)
    a = torch.cat([torch.zeros_like(v[:, :1]), v[:, 1:] - v[:, :-1]], 1)
    return torch.cat([s, v, a], -1)


class Moments:
    """Running real statistics per state dimension and the moment-matching loss of G (``--w-moments``):

    ``speed``: RMS of the per-frame state change; ``spread``: RMS over windows of the std over a window's
    frames (40 frames) and ``slow_spread`` the same over the slow window (8 s). The loss is the mean over
    dimensions of ``(log gen - log real)^2`` of each, with the real values averaged over iterations
    (``decay``) so one batch's noise does not steer G. It pushes against the under-dispersion of a GAN on
    small data (measured: streams at 0.5-0.7 of the real speed, modes at 0.2-0.7 of their real spread,
    ``reports/training/round2.md``); feature matching of Salimans et al. 2016 in spirit."""

    KEYS = ("speed", "spread", "slow_spread")

    def __init__(self, decay: float = 0.98):
        self.decay = decay
        self.real: dict[str, torch.Tensor] = {}

    @staticmethod
    def stats(states: torch.Tensor, slow: torch.Tensor | None) -> dict[str, torch.Tensor]:
        """Mean squares per dimension (D,) of ``states (B, T, D)`` and ``slow (B, T', D)``."""
        v = states[:, 1:] - states[:, :-1]
        out = {"speed": v.pow(2).mean((0, 1)), "spread": states.var(1, unbiased=False).mean(0)}
        if slow is not None:
            out["slow_spread"] = slow.var(1, unbiased=False).mean(0)
        return out

    @torch.no_grad()
    def update(self, states: torch.Tensor, slow: torch.Tensor | None) -> None:
        for k, v in self.stats(states, slow).items():
            old = self.real.get(k)
            self.real[k] = v.detach().clone() if old is None else self.decay * old + (1 - self.decay) * v.detach()

    def loss(self, states: torch.Tensor, slow: torch.Tensor | None) -> tuple[torch.Tensor, dict]:
        parts, total = {}, states.new_zeros(())
        for k, v in self.stats(states, slow).items():
            if k not in self.real:
                continue
            r = (0.5 * (torch.log(v + 1e-12) - torch.log(self.real[k] + 1e-12))).pow(2).mean()   # log RMS ratio^2
            parts[f"mom_{k}"] = float(r.detach())
            parts[f"ratio_{k}"] = float(torch.exp(0.5 * (torch.log(v + 1e-12) - torch.log(self.real[k] + 1e-12))).mean().detach())
            total = total + r
        return total, parts


def r1_penalty(d: torch.nn.Module, feats: torch.Tensor, observed: int) -> torch.Tensor:
    """R1 (Mescheder et al. 2018): ``mean |grad_x D(x)|^2`` on real features."""
    x = feats.detach().requires_grad_(True)
    score = d(x, observed)
    (g,) = torch.autograd.grad(score.sum(), x, create_graph=True)
    return g.pow(2).sum(tuple(range(1, g.dim()))).mean()


def stream_generator_loss(ds: Discriminators, window: torch.Tensor, window_v0: torch.Tensor,
                          slow: torch.Tensor | None, excess: torch.Tensor, cfg: LossConfig, slow_stride: int,
                          w_slow: float, w_bound: float, moments: Moments | None = None, w_moments: float = 0.0,
                          raw: tuple[torch.Tensor, torch.Tensor | None] | None = None
                          ) -> tuple[torch.Tensor, dict[str, float]]:
    """The generator objective of the persistent-stream recipe (module doc) for one cohort window.

    ``window (B, 1+W, D)`` / ``window_v0 (B, D)``: the stream window as every D sees it (augmented);
    ``slow (B, slow_frames, D)`` (augmented) or None while the stream is younger; ``excess``: the window's
    mean squared excess beyond the bound knees; ``raw``: the un-augmented ``(window, slow)`` that
    :class:`Moments` compares with real statistics. Returns the scalar loss and the float parts
    ``g_frame``, ``g_window``, ``g_joint``, ``g_slow``, ``adv``, ``bound_excess``, ``mom_*``, ``ratio_*``, ``g``.
    """
    sc = ds.scores(features(window, window_v0), 1)
    adv = window.new_zeros(())
    parts: dict[str, float] = {}
    for name, w in _weights(cfg).items():
        term = hinge_g(sc[name])
        adv = adv + w * term
        parts[f"g_{name}"] = float(term.detach())
    if slow is not None:
        term = hinge_g(ds.slow(slow_features(slow, slow_stride), 1))
        adv = adv + w_slow * term
        parts["g_slow"] = float(term.detach())
    parts["adv"] = float(adv.detach())
    parts["bound_excess"] = float(excess.detach())
    adv = adv + w_bound * excess
    if moments is not None:
        mom, mparts = moments.loss(*raw)
        parts.update(mparts)
        adv = adv + w_moments * mom
    parts["g"] = float(adv.detach())
    return adv, parts


def stream_discriminator_loss(ds: Discriminators, real: torch.Tensor, real_v0: torch.Tensor, fake: torch.Tensor,
                              fake_v0: torch.Tensor, slow_real: torch.Tensor | None, slow_fake: torch.Tensor | None,
                              cfg: LossConfig, slow_stride: int, r1: float = 0.0
                              ) -> tuple[torch.Tensor, dict[str, float]]:
    """The discriminator objective of the persistent-stream recipe (module doc): lagged real windows
    ``real (B, 1+W, D)`` against the stream window ``fake`` (detached), both as the Ds see them; the slow D
    on ``slow_real`` against ``slow_fake`` when the stream has a slow window; ``r1 > 0`` adds ``r1`` times
    the R1 penalty of the window D on the real windows (the caller passes the lazy weight on the steps it
    is due). Returns the scalar loss and the parts of :func:`discriminator_loss` plus ``d_slow``,
    ``real_slow``, ``fake_slow`` and ``r1``."""
    real_f, fake_f = features(real, real_v0), features(fake, fake_v0)
    loss, parts = discriminator_loss(ds, real_f, fake_f, 1, cfg)
    if slow_fake is not None:
        both = ds.slow(slow_features(torch.cat([slow_real, slow_fake]), slow_stride), 1)
        n = slow_real.shape[0]
        term = hinge_d(both[:n], both[n:])
        loss = loss + term
        parts.update(d_slow=float(term.detach()), real_slow=float(both[:n].detach().mean()),
                     fake_slow=float(both[n:].detach().mean()))
    if r1:
        pen = r1_penalty(ds.window, real_f, 1)
        loss = loss + r1 * pen
        parts["r1"] = float(pen.detach())
    return loss, parts
