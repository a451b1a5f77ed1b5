"""The paper's comparison models: ACTOR-style and HiT-DVAE-style VAEs adapted to head motion.

SUHMo (Airale et al. 2022, Table 1) compares against two VAE motion generators whose action label is
replaced by the observed initial frame(s) (``../shared/docs/SUHMO.md`` section 8). Both live here: their
graphs, losses, training CLI, sampling, and the weights file. They are Python-only (the Rust crate
rejects their ``kind``); the evaluation CLI samples them through :func:`generate`.

Shared conventions (normalised model space of SPEC.md sections 1-3, frames ``(T, 136)`` at 25 fps):
``K`` observed frames ``P_0..P_{K-1}`` (1..5 in training, 1 for a single reference), then ``H`` generated
frames (``horizon``, 40 in training). Offsets are scaled by ``off_scale`` (0.03 ~ the std of a 40-frame
offset in the train split) and velocities by ``vel_scale`` (0.005 ~ the std of a per-frame velocity), so
every network works with unit-sized numbers.

ACTOR-style (``kind = "actor"``, :class:`Actor`, Petrovich et al. ICCV 2021)::

    cond tokens   c_k = cond_embed([(P_k - 0.5) / 0.25, (P_k - P_a) / off_scale]) + PE(k - (K-1)) + type_c
                  (k = 0..K-1, anchor a = K-1, the last observed frame)
    motion tokens m_t = motion_embed((P_{a+t} - P_a) / off_scale) + PE(t)          (t = 1..H)
    encoder       TransformerEncoder([mu_token, logvar_token, c_0..c_{K-1}, m_1..m_H])
                  (post-LN, GELU, ``layers`` layers)  ->  mu = out[0], logvar = out[1]   (latent = embed)
    z             mu + exp(logvar / 2) * eps at training, N(0, I) at sampling
    decoder       queries PE(t), t = 1..H (the requested duration); TransformerDecoder self-attention over
                  the queries, cross-attention to memory [z_proj(z), c_0..c_{K-1}]
                  -> out: Linear(E -> 136):  P_{a+t} = P_a + off_scale * out_t
    loss          MSE(offsets) + vel_weight * MSE(velocities / vel_scale) + beta * KL(q(z) || N(0, I))
                  (MSEs are means over frames and coordinates in scaled units; KL is the mean over latent
                  dimensions and rows)

The decoder's sinusoidal queries only cover durations seen in training, so a request longer than
``horizon`` is generated in chunks of ``horizon`` frames, each conditioned on the last ``observed_max``
frames of the previous one, re-normalised causally (SPEC.md section 2 on those frames) and mapped back:
a fresh latent per chunk. (ACTOR has no notion of "endless"; this is the adaptation that keeps every
chunk in the training distribution.)

HiT-DVAE-style (``kind = "hitdvae"``, :class:`HitDvae`, Bie et al. 2022): a sequence-level latent ``w``
and per-frame latents ``z_t``::

    frame features  u_t = [(P_t - P_0) / off_scale, (P_t - 0.5) / 0.25, V_t / vel_scale]   (408)
                    with V_0 = 0 and V_t = P_t - P_{t-1}
    q(w | x_0:T)    w_enc: TransformerEncoder([w_token, x_embed(u_t) + PE(t)]) -> (mu_w, logvar_w) from out[0]
    q(z_t | x_<=t, w)      q_stack: causal blocks over q_embed(u_t) + q_w(w) -> q_head -> (mu_q, logvar_q)
    p(z_t | z_<t, x_<t, w) trunk: causal blocks over tokens s_t = s_x(u_{t-1}) + s_z(z_{t-1}) + s_w(w)
                    (t >= 1) -> g_t -> prior_head -> (mu_p, logvar_p)
    p(x_t | z_<=t, x_<t, w) dec: MLP([g_t, z_t]) -> velocity / vel_scale, P_t = P_{t-1} + V_t
                    (Gaussian with fixed variance: the mean is the output)
    ELBO loss       MSE(V_t / vel_scale) for t = 1..T-1 (teacher-forced x_<t)
                    + beta_z * mean_t KL(q(z_t) || p(z_t))  + beta_w * KL(q(w) || N(0, I))
                    (KLs: means over latent dimensions)
    sampling        w ~ N(0, I); for the observed frames t < K: z_t ~ q(z_t | x_<=t, w) (their x_t are
                    given); for t >= K: z_t ~ p(z_t | ...), P_t = P_{t-1} + V_t (the decoder mean).

The causal blocks (:class:`CausalBlock`, post-LN, no positional encoding, attention window ``context``) are
exactly reproduced by a per-layer key/value cache of the last ``context`` tokens (:meth:`HitDvae.sample`
uses it; :meth:`CausalBlock.forward` is the full-recompute reference), so sampling 1,500 frames costs one
token per step.

Weights file: the ``headmotion-weights`` v1 safetensors layout of SPEC.md section 7 with ``kind`` =
``actor`` | ``hitdvae``, ``variant`` = ``vae``, ``ablation`` = ``none``, ``config`` = :meth:`VaeConfig.to_meta`
and the tensors of the module's ``state_dict`` (F32). The Rust crate refuses these kinds.

Command line (``python -m training.vae -h``)::

    python -m training.vae train --kind actor --minutes 15 --out runs/actor --export assets/comparison/actor.safetensors
    python -m training.vae sample assets/comparison/actor.safetensors --frames 80 --out runs/actor/sample.png
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

N_COORDS = 136
KINDS = ("actor", "hitdvae")
FORMAT = "headmotion-weights"
VERSION = "1"
VARIANT = "vae"
FACE_SIZE = 0.45
CKPT_VERSION = 1


class VaeError(ValueError):
    """A VAE setting, input or file that cannot work; the message names the fix."""


# --------------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------------
#: CPU presets (parameters, ``count_params``): actor cpu 0.45 M (tiny 14 k), hitdvae cpu 0.32 M (tiny 30 k);
#: one training iteration (64 rows x 45 frames, forward+backward) ~0.24 s / ~0.18 s of one CPU core.
PRESETS: dict[str, dict[str, dict]] = {
    "actor": {
        "cpu": {"embed": 96, "layers": 2, "heads": 4, "ff": 192, "latent": 96},
        "tiny": {"embed": 16, "layers": 1, "heads": 2, "ff": 24, "latent": 8},
    },
    "hitdvae": {
        "cpu": {"embed": 64, "layers": 2, "heads": 4, "ff": 128, "latent": 16, "latent_w": 32, "context": 64},
        "tiny": {"embed": 16, "layers": 1, "heads": 2, "ff": 24, "latent": 4, "latent_w": 4, "context": 8},
    },
}


@dataclass
class VaeConfig:
    """Sizes and fixed constants of one VAE (``latent_w`` and ``context`` are HiT-DVAE only)."""

    kind: str = "actor"
    embed: int = 96          # E: token width of every transformer
    layers: int = 2          # layers per transformer stack
    heads: int = 4           # attention heads (E % heads == 0)
    ff: int = 192            # feed-forward width
    latent: int = 96         # ACTOR: z size; HiT-DVAE: z_t size
    latent_w: int = 32       # HiT-DVAE: w size
    context: int = 64        # HiT-DVAE: causal attention window (tokens); >= training length
    horizon: int = 40        # generated frames per training window (ACTOR: the decoder's chunk)
    observed_max: int = 5    # observed frames K in training are uniform in 1..observed_max
    off_scale: float = 0.03
    vel_scale: float = 0.005

    def __post_init__(self):
        if self.kind not in KINDS:
            raise VaeError(f"unknown VAE kind {self.kind!r}: use one of {', '.join(KINDS)}")
        for name in ("embed", "layers", "heads", "ff", "latent", "latent_w", "context", "horizon",
                     "observed_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 65536:
                raise VaeError(f"size {name} must be an integer in 1..65536, got {v!r}")
        if self.embed % self.heads:
            raise VaeError(f"embed ({self.embed}) must be a multiple of heads ({self.heads})")
        for name in ("off_scale", "vel_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise VaeError(f"{name} must be a positive number, got {v!r}")

    def to_meta(self) -> dict:
        """The weights file's ``config`` object (every field except ``kind``, which has its own key)."""
        d = asdict(self)
        d.pop("kind")
        return d

    @classmethod
    def from_meta(cls, meta: dict, kind: str) -> "VaeConfig":
        if not isinstance(meta, dict):
            raise VaeError(f"VAE config must be a JSON object, got {type(meta).__name__}: re-export the weights")
        names = [f.name for f in fields(cls) if f.name != "kind"]
        missing = [n for n in names if n not in meta]
        if missing:
            raise VaeError(f"VAE config lacks {', '.join(missing)}: re-export the weights with training.vae")
        return cls(kind=kind, **{n: meta[n] for n in names})

    @classmethod
    def preset(cls, kind: str, preset: str = "cpu", **overrides) -> "VaeConfig":
        if kind not in PRESETS:
            raise VaeError(f"unknown VAE kind {kind!r}: use one of {', '.join(KINDS)}")
        if preset not in PRESETS[kind]:
            raise VaeError(f"unknown preset {preset!r}: use one of {', '.join(PRESETS[kind])}")
        return cls(kind=kind, **{**PRESETS[kind][preset], **overrides})


# --------------------------------------------------------------------------------------------------
# small building blocks
# --------------------------------------------------------------------------------------------------
def sinusoid(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal time encoding (Vaswani et al.): ``t (...)`` float -> ``(..., dim)``:
    ``[sin(t w_0), cos(t w_0), sin(t w_1), ...]`` with ``w_i = 10000^(-2i/dim)``."""
    half = (dim + 1) // 2
    w = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) * 2 / dim)
    a = t.to(torch.float32)[..., None] * w
    return torch.stack([a.sin(), a.cos()], -1).flatten(-2)[..., :dim]


def kl_normal(mu_q, logvar_q, mu_p=None, logvar_p=None) -> torch.Tensor:
    """Elementwise ``KL(N(mu_q, e^lv_q) || N(mu_p, e^lv_p))`` (standard normal prior when ``mu_p`` is None):
    ``0.5 * (lv_p - lv_q + (e^lv_q + (mu_q - mu_p)^2) / e^lv_p - 1)``."""
    if mu_p is None:
        return 0.5 * (logvar_q.exp() + mu_q.square() - 1.0 - logvar_q)
    return 0.5 * (logvar_p - logvar_q + (logvar_q.exp() + (mu_q - mu_p).square()) / logvar_p.exp() - 1.0)


def _clamp_lv(lv: torch.Tensor) -> torch.Tensor:
    """Log-variances kept in [-12, 6] so exp never overflows on bad batches."""
    return lv.clamp(-12.0, 6.0)


def _encoder(cfg: VaeConfig, layers: int | None = None) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(cfg.embed, cfg.heads, cfg.ff, dropout=0.1, activation="gelu",
                                       batch_first=True)
    return nn.TransformerEncoder(layer, layers or cfg.layers, enable_nested_tensor=False)


class CausalBlock(nn.Module):
    """Post-LN causal transformer block with a bounded window (no positional encoding).

    ``x (B, T, E)``: ``a = ln1(x + attn(x))`` where token t attends to tokens ``t-W+1 ..= t``
    (``W = window``), scores ``q.k / sqrt(E/heads)``; ``out = ln2(a + ff2(gelu(ff1(a))))``.
    """

    def __init__(self, embed: int, heads: int, ff: int, window: int):
        super().__init__()
        self.heads, self.window = heads, window
        self.qkv = nn.Linear(embed, 3 * embed)
        self.proj = nn.Linear(embed, embed)
        self.ln1 = nn.LayerNorm(embed)
        self.ff1 = nn.Linear(embed, ff)
        self.ff2 = nn.Linear(ff, embed)
        self.ln2 = nn.LayerNorm(embed)
        self.drop = nn.Dropout(0.1)

    def _split(self, x):  # (B, T, E) -> (B, heads, T, E/heads)
        b, t, e = x.shape
        return x.view(b, t, self.heads, e // self.heads).transpose(1, 2)

    def _ff(self, a):
        return self.ln2(a + self.drop(self.ff2(F.gelu(self.ff1(a)))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Full recomputation (training and the reference of :meth:`step`)."""
        b, t, e = x.shape
        q, k, v = (self._split(y) for y in self.qkv(x).chunk(3, -1))
        i = torch.arange(t, device=x.device)
        allowed = (i[None, :] <= i[:, None]) & (i[None, :] > i[:, None] - self.window)   # (Tq, Tk)
        att = F.scaled_dot_product_attention(q, k, v, attn_mask=allowed)
        a = self.ln1(x + self.drop(self.proj(att.transpose(1, 2).reshape(b, t, e))))
        return self._ff(a)

    def step(self, x: torch.Tensor, cache: dict) -> torch.Tensor:
        """One new token ``x (B, E)`` with this block's cache ``{"k", "v": (B, heads, <=W, E/heads)}``
        (updated in place, oldest token dropped beyond ``window``) -> ``(B, E)``; eval mode only."""
        b, e = x.shape
        q, k, v = (self._split(y[:, None]) for y in self.qkv(x).chunk(3, -1))
        if "k" in cache:
            k = torch.cat([cache["k"], k], 2)[:, :, -self.window:]
            v = torch.cat([cache["v"], v], 2)[:, :, -self.window:]
        cache["k"], cache["v"] = k, v
        att = F.scaled_dot_product_attention(q, k, v)                  # (B, heads, 1, E/heads)
        a = self.ln1(x + self.proj(att.reshape(b, e)))
        return self._ff(a)


class CausalStack(nn.Module):
    def __init__(self, cfg: VaeConfig):
        super().__init__()
        self.blocks = nn.ModuleList(CausalBlock(cfg.embed, cfg.heads, cfg.ff, cfg.context)
                                    for _ in range(cfg.layers))

    def forward(self, x):
        for b in self.blocks:
            x = b(x)
        return x

    def step(self, x, caches: list[dict]):
        for b, c in zip(self.blocks, caches):
            x = b.step(x, c)
        return x


def _check_batch(pos, observed: int, need_future: bool = True) -> torch.Tensor:
    if not isinstance(pos, torch.Tensor) or pos.ndim != 3 or pos.shape[-1] != N_COORDS:
        raise VaeError(f"pos must be a (B, T, 136) tensor, got {getattr(pos, 'shape', type(pos).__name__)}")
    if isinstance(observed, bool) or not isinstance(observed, int) or not 1 <= observed <= pos.shape[1]:
        raise VaeError(f"observed must be an integer in 1..{pos.shape[1]} (the frames given), got {observed!r}")
    if need_future and observed >= pos.shape[1]:
        raise VaeError("the training batch has no frame after the observed ones: use a horizon >= 1")
    if not torch.isfinite(pos).all():
        raise VaeError("pos contains NaN/inf: clean the landmarks first")
    return pos.float()


# --------------------------------------------------------------------------------------------------
# ACTOR-style
# --------------------------------------------------------------------------------------------------
class Actor(nn.Module):
    """ACTOR-style transformer VAE conditioned on the observed frames (see the module doc)."""

    def __init__(self, cfg: VaeConfig):
        super().__init__()
        if cfg.kind != "actor":
            raise VaeError(f"Actor needs kind actor, got {cfg.kind}")
        self.cfg = cfg
        e = cfg.embed
        self.cond_embed = nn.Linear(2 * N_COORDS, e)
        self.motion_embed = nn.Linear(N_COORDS, e)
        self.type_cond = nn.Parameter(torch.zeros(e))
        self.mu_token = nn.Parameter(torch.randn(e) * 0.02)
        self.logvar_token = nn.Parameter(torch.randn(e) * 0.02)
        self.encoder = _encoder(cfg)
        self.to_mu = nn.Linear(e, cfg.latent)
        self.to_logvar = nn.Linear(e, cfg.latent)
        self.z_proj = nn.Linear(cfg.latent, e)
        layer = nn.TransformerDecoderLayer(e, cfg.heads, cfg.ff, dropout=0.1, activation="gelu", batch_first=True)
        self.decoder = nn.TransformerDecoder(layer, cfg.layers)
        self.out = nn.Linear(e, N_COORDS)
        with torch.no_grad():   # start near "no motion": offsets ~0
            self.out.weight.mul_(0.1)
            self.out.bias.zero_()

    def condition(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs (B, K, 136)`` -> condition tokens ``(B, K, E)`` (anchor = the last observed frame)."""
        k = obs.shape[1]
        anchor = obs[:, -1:]
        feat = torch.cat([(obs - 0.5) / 0.25, (obs - anchor) / self.cfg.off_scale], -1)
        t = torch.arange(k, device=obs.device) - (k - 1)
        return self.cond_embed(feat) + sinusoid(t, self.cfg.embed) + self.type_cond

    def encode(self, obs: torch.Tensor, future: torch.Tensor, cond: torch.Tensor | None = None):
        """``obs (B,K,136)``, ``future (B,H,136)`` -> ``(mu, logvar)`` each ``(B, latent)``."""
        b, h = future.shape[:2]
        cond = self.condition(obs) if cond is None else cond
        m = self.motion_embed((future - obs[:, -1:]) / self.cfg.off_scale)
        m = m + sinusoid(torch.arange(1, h + 1, device=future.device), self.cfg.embed)
        toks = torch.cat([self.mu_token.expand(b, 1, -1), self.logvar_token.expand(b, 1, -1), cond, m], 1)
        out = self.encoder(toks)
        return self.to_mu(out[:, 0]), _clamp_lv(self.to_logvar(out[:, 1]))

    def decode(self, z: torch.Tensor, obs: torch.Tensor, horizon: int, cond: torch.Tensor | None = None):
        """``z (B, latent)``, ``obs (B,K,136)`` -> positions of the next ``horizon`` frames ``(B,H,136)``."""
        b = z.shape[0]
        cond = self.condition(obs) if cond is None else cond
        mem = torch.cat([self.z_proj(z)[:, None], cond], 1)
        q = sinusoid(torch.arange(1, horizon + 1, device=z.device), self.cfg.embed).expand(b, -1, -1)
        out = self.out(self.decoder(q, mem))
        return obs[:, -1:] + self.cfg.off_scale * out

    def loss(self, pos: torch.Tensor, observed: int, beta: float = 1e-3, vel_weight: float = 1.0) -> dict:
        """Training loss on ``pos (B, K+H, 136)`` with ``K = observed``: dict of scalar tensors
        (``loss``, ``mse``, ``vel``, ``kl``)."""
        pos = _check_batch(pos, observed)
        obs, fut = pos[:, :observed], pos[:, observed:]
        cond = self.condition(obs)
        mu, lv = self.encode(obs, fut, cond)
        z = mu + (0.5 * lv).exp() * torch.randn_like(mu)
        rec = self.decode(z, obs, fut.shape[1], cond)
        mse = ((rec - fut) / self.cfg.off_scale).square().mean()
        prev_r = torch.cat([obs[:, -1:], rec[:, :-1]], 1)
        prev_f = torch.cat([obs[:, -1:], fut[:, :-1]], 1)
        vel = (((rec - prev_r) - (fut - prev_f)) / self.cfg.vel_scale).square().mean()
        kl = kl_normal(mu, lv).mean()
        return {"loss": mse + vel_weight * vel + beta * kl, "mse": mse, "vel": vel, "kl": kl}

    @torch.no_grad()
    def sample_chunk(self, obs: torch.Tensor, horizon: int, gen: torch.Generator | None = None) -> torch.Tensor:
        """Prior sample: ``obs (B, K, 136)`` -> ``(B, horizon, 136)`` with ``z ~ N(0, I)``."""
        z = torch.randn(obs.shape[0], self.cfg.latent, generator=gen).to(obs.device)   # CPU draws: same on any device
        return self.decode(z, obs, horizon)


# --------------------------------------------------------------------------------------------------
# HiT-DVAE-style
# --------------------------------------------------------------------------------------------------
class HitDvae(nn.Module):
    """HiT-DVAE-style hierarchical transformer dynamical VAE (see the module doc)."""

    def __init__(self, cfg: VaeConfig):
        super().__init__()
        if cfg.kind != "hitdvae":
            raise VaeError(f"HitDvae needs kind hitdvae, got {cfg.kind}")
        self.cfg = cfg
        e, dz, dw = cfg.embed, cfg.latent, cfg.latent_w
        nf = 3 * N_COORDS
        # q(w | x)
        self.w_token = nn.Parameter(torch.randn(e) * 0.02)
        self.w_embed = nn.Linear(nf, e)
        self.w_enc = _encoder(cfg)
        self.w_head = nn.Linear(e, 2 * dw)
        # q(z_t | x_<=t, w)
        self.q_embed = nn.Linear(nf, e)
        self.q_w = nn.Linear(dw, e)
        self.q_stack = CausalStack(cfg)
        self.q_head = nn.Linear(e, 2 * dz)
        # p(z_t | z_<t, x_<t, w) and p(x_t | z_<=t, x_<t, w)
        self.s_x = nn.Linear(nf, e)
        self.s_z = nn.Linear(dz, e)
        self.s_w = nn.Linear(dw, e)
        self.trunk = CausalStack(cfg)
        self.prior_head = nn.Linear(e, 2 * dz)
        self.dec1 = nn.Linear(e + dz, cfg.ff)
        self.dec2 = nn.Linear(cfg.ff, N_COORDS)
        with torch.no_grad():
            self.dec2.weight.mul_(0.1)
            self.dec2.bias.zero_()

    def features(self, pos: torch.Tensor) -> torch.Tensor:
        """``pos (B, T, 136)`` -> ``u (B, T, 408)`` (``V_0 = 0``; offsets from frame 0)."""
        c = self.cfg
        vel = torch.cat([torch.zeros_like(pos[:, :1]), pos[:, 1:] - pos[:, :-1]], 1)
        return torch.cat([(pos - pos[:, :1]) / c.off_scale, (pos - 0.5) / 0.25, vel / c.vel_scale], -1)

    def encode_w(self, u: torch.Tensor):
        b, t = u.shape[:2]
        x = self.w_embed(u) + sinusoid(torch.arange(t, device=u.device), self.cfg.embed)
        out = self.w_enc(torch.cat([self.w_token.expand(b, 1, -1), x], 1))[:, 0]
        mu, lv = self.w_head(out).chunk(2, -1)
        return mu, _clamp_lv(lv)

    def encode_z(self, u: torch.Tensor, w: torch.Tensor):
        """``q(z_t | x_<=t, w)`` for every t: ``(mu, logvar)`` each ``(B, T, latent)``."""
        h = self.q_stack(self.q_embed(u) + self.q_w(w)[:, None])
        mu, lv = self.q_head(h).chunk(2, -1)
        return mu, _clamp_lv(lv)

    def _token(self, u_prev, z_prev, w):
        return self.s_x(u_prev) + self.s_z(z_prev) + self.s_w(w)

    def _prior(self, g):
        mu, lv = self.prior_head(g).chunk(2, -1)
        return mu, _clamp_lv(lv)

    def _decode(self, g, z):
        return self.cfg.vel_scale * self.dec2(F.gelu(self.dec1(torch.cat([g, z], -1))))

    def loss(self, pos: torch.Tensor, observed: int = 1, beta: float = 1.0, beta_w: float | None = None,
             vel_weight: float = 1.0) -> dict:
        """Negative ELBO on ``pos (B, T, 136)`` (every frame after the first is modelled; ``observed``
        only checks the shape): dict ``loss``, ``mse`` (velocity MSE in ``vel_scale`` units), ``kl_z``,
        ``kl_w``. ``beta`` weights both KLs unless ``beta_w`` is given. ``vel_weight`` scales the MSE."""
        pos = _check_batch(pos, observed)
        u = self.features(pos)
        mu_w, lv_w = self.encode_w(u)
        w = mu_w + (0.5 * lv_w).exp() * torch.randn_like(mu_w)
        mu_q, lv_q = self.encode_z(u, w)
        z = mu_q + (0.5 * lv_q).exp() * torch.randn_like(mu_q)                 # (B, T, dz)
        g = self.trunk(self._token(u[:, :-1], z[:, :-1], w[:, None]))          # (B, T-1, E): frames 1..T-1
        mu_p, lv_p = self._prior(g)
        v = self._decode(g, z[:, 1:])
        real_v = pos[:, 1:] - pos[:, :-1]
        mse = ((v - real_v) / self.cfg.vel_scale).square().mean()
        kl_z = kl_normal(mu_q[:, 1:], lv_q[:, 1:], mu_p, lv_p).mean()
        kl_w = kl_normal(mu_w, lv_w).mean()
        bw = beta if beta_w is None else beta_w
        return {"loss": vel_weight * mse + beta * kl_z + bw * kl_w, "mse": mse, "kl_z": kl_z, "kl_w": kl_w}

    @torch.no_grad()
    def sample(self, obs: torch.Tensor, n_frames: int, gen: torch.Generator | None = None) -> torch.Tensor:
        """``obs (B, K, 136)`` -> the ``n_frames`` frames after them ``(B, n_frames, 136)``: w from the
        prior, z_t of the observed frames from q, then z_t from the prior and the decoder mean, with a
        per-layer key/value cache (window ``context``)."""
        b, k = obs.shape[:2]
        u_obs = self.features(obs)
        w = torch.randn(b, self.cfg.latent_w, generator=gen).to(obs.device)     # CPU draws: same on any device
        mu_q, lv_q = self.encode_z(u_obs, w)
        z_obs = mu_q + (0.5 * lv_q).exp() * torch.randn(mu_q.shape, generator=gen).to(obs.device)
        caches = [dict() for _ in self.trunk.blocks]
        out = []
        p0, prev_p = obs[:, 0], obs[:, -1]
        prev_u, prev_z = u_obs[:, 0], z_obs[:, 0]
        for t in range(1, k + n_frames):
            g = self.trunk.step(self._token(prev_u, prev_z, w), caches)
            if t < k:                                    # observed: x_t given, z_t from the posterior
                prev_u, prev_z, prev_p = u_obs[:, t], z_obs[:, t], obs[:, t]
                continue
            mu_p, lv_p = self._prior(g)
            z = mu_p + (0.5 * lv_p).exp() * torch.randn(mu_p.shape, generator=gen).to(obs.device)
            v = self._decode(g, z)
            p = prev_p + v
            out.append(p)
            c = self.cfg
            prev_u = torch.cat([(p - p0) / c.off_scale, (p - 0.5) / 0.25, v / c.vel_scale], -1)
            prev_z, prev_p = z, p
        if not out:
            return obs.new_zeros(b, 0, N_COORDS)
        return torch.stack(out, 1)


def build(cfg: VaeConfig) -> nn.Module:
    """The module of ``cfg.kind``."""
    return Actor(cfg) if cfg.kind == "actor" else HitDvae(cfg)


def count_params(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


# --------------------------------------------------------------------------------------------------
# sampling (the evaluation's call shape)
# --------------------------------------------------------------------------------------------------
def renorm_params(obs: torch.Tensor, face_size: float = FACE_SIZE):
    """Causal normalisation of SPEC.md section 2 fitted on ``obs (B, K, 136)`` (already in some normalised
    space): returns ``(c (B,1,2), scale (B,1,1))`` with ``u' = 0.5 + (u - c) * scale``."""
    pts = obs.reshape(obs.shape[0], obs.shape[1], 68, 2)
    lo, hi = pts.min(2).values, pts.max(2).values                       # (B, K, 2)
    c = ((lo + hi) / 2).mean(1, keepdim=True)                           # (B, 1, 2)
    size = (hi - lo).max(-1).values.mean(1)                             # (B,)
    scale = face_size / size.clamp_min(1e-6)
    return c, scale[:, None, None]


def _apply(seq, c, scale):
    b, t = seq.shape[:2]
    return (0.5 + (seq.reshape(b, t, 68, 2) - c[:, None]) * scale[:, None]).reshape(b, t, N_COORDS)


def _unapply(seq, c, scale):
    b, t = seq.shape[:2]
    return (c[:, None] + (seq.reshape(b, t, 68, 2) - 0.5) / scale[:, None]).reshape(b, t, N_COORDS)


def _check_refs(refs, n_frames) -> np.ndarray:
    r = np.asarray(refs, dtype=np.float32)
    if r.ndim != 2 or r.shape[1] != N_COORDS or r.shape[0] < 1:
        raise VaeError(f"refs must be (N>=1, 136) normalised faces, got shape {r.shape}")
    if not np.isfinite(r).all():
        raise VaeError("refs contain NaN/inf: clean the landmarks first")
    if r.min() < -1.0 or r.max() > 2.0:
        raise VaeError("refs are not normalised (coordinates outside [-1, 2]): normalise them first "
                       "(SPEC.md section 2)")
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 0:
        raise VaeError(f"n_frames must be an integer >= 0, got {n_frames!r}")
    return r


def generate_from(model: nn.Module, obs, n_frames: int, seed: int = 0, batch: int = 256) -> np.ndarray:
    """``obs (N, K, 136)`` normalised observed frames -> the ``n_frames`` frames after them
    ``(N, n_frames, 136)`` f32, latents from the prior (one ``torch.Generator(seed)``, rows in chunks of
    ``batch``). ACTOR beyond its ``horizon``: chunks conditioned on the re-normalised last frames."""
    o = torch.as_tensor(np.asarray(obs, np.float32))
    o = o.to(next(model.parameters()).device)                        # the model's device
    if o.ndim != 3 or o.shape[-1] != N_COORDS or o.shape[1] < 1:
        raise VaeError(f"observed frames must be (N, K>=1, 136), got {tuple(o.shape)}")
    n_frames = int(n_frames)
    gen = torch.Generator().manual_seed(int(seed))
    was = model.training
    model.eval()
    outs = []
    try:
        with torch.no_grad():
            for i in range(0, o.shape[0], batch):
                outs.append(_generate_rows(model, o[i:i + batch], n_frames, gen))
    finally:
        model.train(was)
    return torch.cat(outs).cpu().numpy().astype(np.float32)


def _generate_rows(model, obs, n_frames, gen):
    if isinstance(model, HitDvae):
        return model.sample(obs, n_frames, gen)
    cfg = model.cfg
    seq = obs
    out = []
    done = 0
    while done < n_frames:
        h = min(cfg.horizon, n_frames - done)
        cond = seq[:, -cfg.observed_max:]
        c, s = renorm_params(cond)
        chunk = model.sample_chunk(_apply(cond, c, s), h, gen)
        chunk = _unapply(chunk, c, s)
        out.append(chunk)
        seq = torch.cat([seq[:, -cfg.observed_max:], chunk], 1)
        done += h
    if not out:
        return obs.new_zeros(obs.shape[0], 0, N_COORDS)
    return torch.cat(out, 1)


def generate(model: nn.Module, refs, n_frames: int, seed: int = 0) -> np.ndarray:
    """The evaluation's call: ``refs (N, 136)`` normalised single faces -> frames ``1..n_frames`` after
    each ``(N, n_frames, 136)`` f32 (K = 1, the reference itself is not included); ``seed`` fixes the
    latent draws, different seeds give different motions."""
    r = _check_refs(refs, n_frames)
    return generate_from(model, r[:, None], int(n_frames), seed)


# --------------------------------------------------------------------------------------------------
# weights file
# --------------------------------------------------------------------------------------------------
def save(model: nn.Module, path, train_info: dict | None = None) -> dict[str, str]:
    """Write ``model`` as a ``headmotion-weights`` v1 file with ``kind`` actor/hitdvae (F32)."""
    from training.export import write_safetensors

    if not isinstance(model, (Actor, HitDvae)):
        raise VaeError(f"save needs an Actor or HitDvae, got {type(model).__name__}")
    tensors = {}
    for k, t in model.state_dict().items():
        t = t.detach().float().contiguous()
        if not torch.isfinite(t).all():
            raise VaeError(f"tensor {k} has NaN/inf values: export an earlier (good) checkpoint")
        tensors[k] = t
    try:
        train = json.dumps(train_info or {}, sort_keys=True, default=str)
    except (TypeError, ValueError) as e:
        raise VaeError(f"train_info is not JSON-serialisable ({e}): pass plain numbers and strings") from e
    meta = {"format": FORMAT, "version": VERSION, "kind": model.cfg.kind, "variant": VARIANT,
            "ablation": "none", "config": json.dumps(model.cfg.to_meta(), sort_keys=True),
            "norm": json.dumps({"face_size": FACE_SIZE}), "fps": "25", "landmarks": "68", "train": train}
    write_safetensors(path, tensors, meta)
    return meta


def load_with_meta(path) -> tuple[nn.Module, dict[str, str]]:
    """Read a weights file written by :func:`save`: ``(model in eval mode, metadata)``; every problem is a
    :class:`VaeError` naming the fix."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise VaeError(f"weights file {path} not found: export one with `python -m training.vae train --export`")
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = dict(f.metadata() or {})
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:
        raise VaeError(f"{path} is not a readable safetensors file ({e}); re-export it") from e
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise VaeError(f"{path}: format/version {meta.get('format')!r}/{meta.get('version')!r}, expected "
                       f"{FORMAT!r}/{VERSION!r}: re-export with training.vae")
    kind = meta.get("kind")
    if kind not in KINDS:
        raise VaeError(f"{path}: kind {kind!r} is not a VAE ({', '.join(KINDS)}); SUHMo weights load with "
                       "training.export.load")
    try:
        cfg = VaeConfig.from_meta(json.loads(meta.get("config", "")), kind)
    except json.JSONDecodeError as e:
        raise VaeError(f"{path}: metadata 'config' is not JSON ({e}): re-export the weights") from e
    model = build(cfg)
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    if set(tensors) != set(expected):
        missing, extra = sorted(set(expected) - set(tensors)), sorted(set(tensors) - set(expected))
        raise VaeError(f"{path}: tensor names do not match the {kind} config (missing {missing[:5]}, "
                       f"unexpected {extra[:5]}): re-export the weights")
    for k, t in tensors.items():
        if t.dtype not in (torch.float32, torch.float16):
            raise VaeError(f"{path}: tensor {k} has dtype {t.dtype}: only F32 and F16 are allowed")
        if tuple(t.shape) != expected[k]:
            raise VaeError(f"{path}: tensor {k} has shape {tuple(t.shape)}, the config needs {expected[k]}: "
                           "re-export the weights")
    model.load_state_dict({k: t.float() for k, t in tensors.items()})
    return model.eval(), meta


def load(path) -> nn.Module:
    return load_with_meta(path)[0]


# --------------------------------------------------------------------------------------------------
# training
# --------------------------------------------------------------------------------------------------
@dataclass
class TrainConfig:
    """Every setting of a VAE run (the CLI flags)."""

    kind: str = "actor"
    preset: str = "cpu"
    data: str = ""
    seed: int = 0
    minutes: float = 15.0
    max_iters: int = 0
    batch: int = 64               # rows per batch (pairs are irrelevant to a VAE: 2 rows per sampler pair)
    lr: float = 5e-4
    beta: float = 1e-3            # KL weight (ACTOR: on z; HiT-DVAE: on z_t and w)
    vel_weight: float = 1.0
    clip: float = 1.0
    threads: int = 1
    device: str = "cpu"           # auto | cpu | cuda (training.devices); the CLI's default is auto
    val_every: int = 200
    val_n: int = 128
    val_frames: int = 80
    log_every: int = 10
    out: str = ""
    export: str = ""
    resume: bool = False
    progress: bool = True

    def __post_init__(self):
        if self.kind not in KINDS:
            raise VaeError(f"unknown --kind {self.kind!r}: use one of {', '.join(KINDS)}")
        if self.preset not in PRESETS[self.kind]:
            raise VaeError(f"unknown --preset {self.preset!r}: use one of {', '.join(PRESETS[self.kind])}")
        ints = {"batch": (2, 4096), "threads": (1, 256), "val_every": (1, 10**9), "val_n": (4, 100000),
                "val_frames": (2, 100000), "log_every": (1, 10**9), "max_iters": (0, 10**9)}
        for name, (lo, hi) in ints.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise VaeError(f"--{name.replace('_', '-')} must be an integer in {lo}..{hi}, got {v!r}")
        for name in ("lr", "clip", "minutes"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise VaeError(f"--{name.replace('_', '-')} must be a positive number, got {v!r}")
        for name in ("beta", "vel_weight"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise VaeError(f"--{name.replace('_', '-')} must be a number >= 0, got {v!r}")
        if not self.out:
            self.out = str(Path(__file__).resolve().parents[1] / "runs" / f"{self.kind}-{self.preset}-s{self.seed}")
        if self.export and not self.export.endswith(".safetensors"):
            raise VaeError(f"--export {self.export!r} must name a .safetensors file")
        from training import devices

        if self.device not in devices.DEVICES:
            raise VaeError(f"unknown --device {self.device!r}: use one of {', '.join(devices.DEVICES)}")


def model_loss(model, pos: torch.Tensor, k: int, cfg: TrainConfig) -> dict:
    """The model's training loss with the run's ``beta`` and ``vel_weight``."""
    return model.loss(pos, k, beta=cfg.beta, vel_weight=cfg.vel_weight)


def _jsonable(v):
    if isinstance(v, torch.Tensor):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


class Trainer:
    """One VAE run: data, model, Adam, validation, checkpoints (``last.pt``/``best.pt``), log, plots."""

    def __init__(self, cfg: TrainConfig, train_pieces=None, val_pieces=None):
        from training import data, devices
        from training import train as T

        self.cfg = cfg
        try:
            self.device = devices.resolve(cfg.device)
        except devices.DeviceError as e:
            raise VaeError(str(e)) from e
        torch.manual_seed(cfg.seed)
        torch.set_num_threads(cfg.threads)
        d = cfg.data or None                 # None: the default folders (data.data_folders)
        self.train_pieces = train_pieces if train_pieces is not None else data.load_pieces(d, split="train")
        self.val_pieces = val_pieces if val_pieces is not None else data.load_pieces(d, split="val")
        if not self.train_pieces or not self.val_pieces:
            raise VaeError(f"no usable train/val pieces in {data.describe_data(d)}: check --data")
        self.vcfg = VaeConfig.preset(cfg.kind, cfg.preset)
        self.model = build(self.vcfg).to(self.device)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr)
        self.sampler = data.WindowSampler(self.train_pieces, horizon=self.vcfg.horizon,
                                          observed=(1, self.vcfg.observed_max), augment=True, seed=cfg.seed)
        self.validator = T.Validator(self.val_pieces, cfg.val_n, cfg.val_frames, cfg.seed)
        self.it, self.best, self.cpu_s = 0, math.inf, 0.0
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        if cfg.resume:
            self._resume()

    def _resume(self):
        p = self.out / "last.pt"
        if not p.is_file():
            raise VaeError(f"--resume: {p} not found; start without --resume")
        ck = torch.load(p, map_location="cpu", weights_only=False)
        if ck.get("vae_config", {}).get("kind") != self.cfg.kind:
            raise VaeError(f"--resume: {p} holds a {ck.get('vae_config', {}).get('kind')} run, not {self.cfg.kind}")
        self.model.load_state_dict(ck["model"])
        self.opt.load_state_dict(ck["opt"])
        self.it, self.best, self.cpu_s = ck["iter"], ck["best"], ck.get("cpu_s", 0.0)
        self.sampler.rng = ck["sampler_rng"]
        torch.set_rng_state(ck["torch_rng"])
        if self.device.type == "cuda" and "cuda_rng" in ck:
            torch.cuda.set_rng_state(ck["cuda_rng"])

    def state(self) -> dict:
        return {"version": CKPT_VERSION, "vae_config": asdict(self.vcfg), "train_config": asdict(self.cfg),
                "model": self.model.state_dict(), "opt": self.opt.state_dict(), "iter": self.it,
                "best": self.best, "cpu_s": self.cpu_s, "sampler_rng": self.sampler.rng,
                "torch_rng": torch.get_rng_state(),
                **({"cuda_rng": torch.cuda.get_rng_state()} if self.device.type == "cuda" else {})}

    def _save(self, name: str):
        from training import train as T

        tmp = self.out / (name + ".tmp")
        torch.save(T._to_cpu(self.state()), tmp)                     # CPU tensors: loads on any machine
        os.replace(tmp, self.out / name)

    def log(self, rec: dict):
        with open(self.out / "log.jsonl", "a") as f:
            f.write(json.dumps({k: _jsonable(v) for k, v in rec.items()}) + "\n")

    def step(self) -> dict | None:
        b = self.sampler.sample(self.cfg.batch // 2)
        pos = torch.from_numpy(b["pos"]).to(self.device)             # the one host-to-device copy
        self.model.train()
        parts = model_loss(self.model, pos, int(b["observed"]), self.cfg)
        if not torch.isfinite(parts["loss"]):
            return None
        self.opt.zero_grad(set_to_none=True)
        parts["loss"].backward()
        gn = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.clip)
        if not torch.isfinite(gn):
            self.opt.zero_grad(set_to_none=True)
            return None
        self.opt.step()
        return {k: float(v.detach()) for k, v in parts.items()} | {"grad_norm": float(gn)}

    def validate(self) -> dict:
        v = self.validator
        out = generate(self.model, v.refs, v.frames, seed=v.seed)
        res = v.score_sequences(np.concatenate([v.refs[:, None], out], 1))
        return res | {"fd_floor": v.fd_floor}

    def train_info(self) -> dict:
        from training import data

        return {"kind": self.cfg.kind, "preset": self.cfg.preset, "seed": self.cfg.seed, "iterations": self.it,
                "cpu_minutes": round(self.cpu_s / 60, 2), "batch": self.cfg.batch, "lr": self.cfg.lr,
                "beta": self.cfg.beta, "vel_weight": self.cfg.vel_weight, "best_score": self.best,
                "data": data.describe_data(self.cfg.data or None), "split": "train (val for selection)",
                "params": count_params(self.model)}

    def run(self) -> dict:
        from tqdm import tqdm

        cfg = self.cfg
        (self.out / "config.json").write_text(json.dumps({"train": asdict(cfg), "model": asdict(self.vcfg),
                                                          "params": count_params(self.model)}, indent=1))
        self.log({"type": "start", "iter": self.it, "params": count_params(self.model)})
        t_end = time.time() + 60 * cfg.minutes
        acc: dict[str, list] = {}
        skips = 0
        bar = tqdm(desc=f"{cfg.kind}", disable=not cfg.progress, unit="it", initial=self.it)
        last_val = None
        t_log, c_log = time.time(), time.process_time()
        while time.time() < t_end and (cfg.max_iters == 0 or self.it < cfg.max_iters):
            c0 = time.process_time()
            rec = self.step()
            self.cpu_s += time.process_time() - c0
            self.it += 1
            bar.update(1)
            if rec is None:
                skips += 1
                self.log({"type": "nan", "iter": self.it})
            else:
                for k, v in rec.items():
                    acc.setdefault(k, []).append(v)
            if self.it % cfg.log_every == 0 and acc:
                now, cnow = time.time(), time.process_time()
                m = {k: float(np.mean(v)) for k, v in acc.items()}
                self.log({"type": "train", "iter": self.it, **m, "skips": skips,
                          "sec_per_iter": (now - t_log) / cfg.log_every,
                          "cpu_per_iter": (cnow - c_log) / cfg.log_every})
                bar.set_postfix(loss=f"{m['loss']:.3f}", mse=f"{m['mse']:.3f}")
                acc, t_log, c_log = {}, now, cnow
            if self.it % cfg.val_every == 0:
                last_val = self._validate_and_save()
        bar.close()
        if last_val is None or self.it % cfg.val_every:
            last_val = self._validate_and_save()
        self.log({"type": "end", "iter": self.it, "cpu_minutes": self.cpu_s / 60})
        plot_log(self.out)
        return last_val

    def _validate_and_save(self) -> dict:
        val = self.validate()
        self.log({"type": "val", "iter": self.it, **val})
        if val["score"] < self.best:
            self.best = val["score"]
            self._save("best.pt")
        self._save("last.pt")
        return val

    def export(self, path: str) -> dict:
        """Exports ``best.pt`` (else the current model) to ``path``."""
        p = self.out / "best.pt"
        model = copy.deepcopy(self.model).cpu()
        if p.is_file():
            model = build(self.vcfg)
            model.load_state_dict(torch.load(p, map_location="cpu", weights_only=False)["model"])
        return save(model, path, self.train_info())


def plot_log(out) -> Path | None:
    """``losses.png`` of a run folder: training terms (log scale) and validation score/fd/speed ratio."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    p = out / "log.jsonl"
    if not p.is_file():
        return None
    recs = []
    for line in p.read_text().splitlines():
        try:
            recs.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    tr = [r for r in recs if r.get("type") == "train"]
    va = [r for r in recs if r.get("type") == "val"]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for k in ("loss", "mse", "vel", "kl", "kl_z", "kl_w"):
        pts = [(r["iter"], r[k]) for r in tr if isinstance(r.get(k), (int, float)) and r[k] > 0]
        if pts:
            axes[0].plot(*zip(*pts), lw=1, label=k)
    axes[0].set_yscale("log")
    axes[0].set_title("training terms (scaled units)", fontsize=9)
    for ax, keys in ((axes[1], ("score", "fd", "fd_floor")), (axes[2], ("speed_ratio",))):
        for k in keys:
            pts = [(r["iter"], r[k]) for r in va if isinstance(r.get(k), (int, float))]
            if pts:
                ax.plot(*zip(*pts), "o-", ms=3, lw=1, label=k)
    axes[2].axhline(1.0, color="gray", ls="--", lw=1, label="ideal")
    axes[1].set_title("validation (80 frames from one reference)", fontsize=9)
    for ax in axes:
        if ax.lines:
            ax.legend(fontsize=7, ncol=3)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("iteration")
    fig.tight_layout()
    fig.savefig(out / "losses.png", dpi=90)
    plt.close(fig)
    return out / "losses.png"


def plot_samples(model, refs: np.ndarray, n_frames: int, path, seeds=(0, 1, 2)) -> Path:
    """Head-centre trajectories (x, y over time) of one reference under several seeds, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for s in seeds:
        seq = np.concatenate([refs[:1, None], generate(model, refs[:1], n_frames, seed=s)], 1)[0]
        c = seq.reshape(-1, 68, 2).mean(1)
        axes[0].plot(c[:, 0], label=f"seed {s}")
        axes[1].plot(c[:, 1], label=f"seed {s}")
    axes[0].set_title("head centre x", fontsize=9)
    axes[1].set_title("head centre y", fontsize=9)
    for ax in axes:
        ax.set_xlabel("frame")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)


# --------------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    d = {f.name: f.default for f in fields(TrainConfig)}
    ap = argparse.ArgumentParser(prog="python -m training.vae",
                                 description="ACTOR-style and HiT-DVAE-style comparison models: train, sample.",
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train one VAE on the train split (val split selects best.pt)",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    t.add_argument("--kind", choices=KINDS, default=d["kind"], help="which comparison model")
    t.add_argument("--preset", choices=("cpu", "tiny"), default=d["preset"], help="model sizes")
    t.add_argument("--data", default=d["data"], help="data folder(s) (default ../shared/data + ../shared/data-long)")
    t.add_argument("--seed", type=int, default=d["seed"], help="seed of every random stream")
    t.add_argument("--minutes", type=float, default=d["minutes"], help="wall-clock budget of this invocation")
    t.add_argument("--max-iters", type=int, default=d["max_iters"], help="stop at this iteration (0 = no limit)")
    t.add_argument("--batch", type=int, default=d["batch"], help="rows (sequences) per batch")
    t.add_argument("--lr", type=float, default=d["lr"], help="Adam learning rate")
    t.add_argument("--beta", type=float, default=d["beta"], help="KL weight (per latent dimension)")
    t.add_argument("--vel-weight", type=float, default=d["vel_weight"], help="weight of the velocity MSE")
    t.add_argument("--clip", type=float, default=d["clip"], help="gradient-norm clip")
    t.add_argument("--threads", type=int, default=d["threads"], help="torch threads")
    t.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                   help="auto = cuda when PyTorch sees a GPU, else cpu (training.devices)")
    t.add_argument("--val-every", type=int, default=d["val_every"], help="validate and checkpoint every N iterations")
    t.add_argument("--val-n", type=int, default=d["val_n"], help="validation references")
    t.add_argument("--val-frames", type=int, default=d["val_frames"], help="frames generated per validation reference")
    t.add_argument("--log-every", type=int, default=d["log_every"], help="log means every N iterations")
    t.add_argument("--out", default=d["out"], help="run folder (default runs/KIND-PRESET-sSEED)")
    t.add_argument("--export", default=d["export"], help="write best.pt as this .safetensors at the end")
    t.add_argument("--resume", action="store_true", help="continue OUT/last.pt")
    t.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    s = sub.add_parser("sample", help="plot head-centre trajectories of sampled motions of one reference",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    s.add_argument("weights", help="a .safetensors written by this module")
    s.add_argument("--frames", type=int, default=80, help="frames to generate")
    s.add_argument("--seeds", type=int, default=3, help="number of seeds to overlay")
    s.add_argument("--out", required=True, help="output PNG")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.cmd == "train":
            cfg = TrainConfig(kind=args.kind, preset=args.preset, data=args.data, seed=args.seed,
                              minutes=args.minutes, max_iters=args.max_iters, batch=args.batch, lr=args.lr,
                              beta=args.beta, vel_weight=args.vel_weight, clip=args.clip, threads=args.threads,
                              val_every=args.val_every, val_n=args.val_n, val_frames=args.val_frames,
                              log_every=args.log_every, out=args.out, export=args.export, resume=args.resume,
                              progress=not args.no_progress, device=args.device)
            tr = Trainer(cfg)
            val = tr.run()
            print(f"{cfg.kind}: {tr.it} iterations, {tr.cpu_s / 60:.1f} CPU min, last val {val}")
            if cfg.export:
                tr.export(cfg.export)
                print(f"wrote {cfg.export}")
        else:
            model = load(args.weights)
            ref = _reference_face()
            plot_samples(model, ref[None], args.frames, args.out, seeds=tuple(range(args.seeds)))
            print(f"wrote {args.out}")
    except VaeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


def _reference_face() -> np.ndarray:
    """A shipped face of ``assets/faces`` (``{"points": [[x, y], ...]}``, 68 normalised points), else a
    val-split frame."""
    p = Path(__file__).resolve().parents[1] / "assets" / "faces"
    for cand in (sorted(p.glob("*.json")) if p.is_dir() else []):
        try:
            a = np.asarray(json.loads(cand.read_text())["points"], np.float32).reshape(-1)
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if a.shape == (N_COORDS,) and np.isfinite(a).all():
            return a
    from training import data

    win, _ = data.eval_windows(data.load_pieces(split="val"), 1, 1, seed=0)
    return win.reshape(-1)


if __name__ == "__main__":
    raise SystemExit(main())
