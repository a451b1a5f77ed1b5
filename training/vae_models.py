"""The paper's comparison models: ACTOR-style and HiT-DVAE-style VAEs adapted to head motion.

SUHMo (Airale et al. 2022, Table 1) compares against two VAE motion generators whose action label is
replaced by the observed initial frame(s) (``../shared/docs/SUHMO.md`` section 8). Both live here: their
graphs, losses, sampling and the weights file (their training and command line: ``training.vae``). They
are Python-only (the Rust crate rejects their ``kind``); the evaluation CLI samples them through
:func:`generate`.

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
"""
from __future__ import annotations

import json
import math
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
