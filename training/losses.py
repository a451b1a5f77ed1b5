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
