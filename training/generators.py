"""SUHMo generators (SPEC.md section 4), both autoregressive, one frame per step (``build_generator``):

- :class:`SuhmoRNN`: init MLP on ``X_0`` -> ``h_0, c_0``; LSTM on ``[X_t, pool_t]``; pair max-pool
  ``pool_{t+1} = max(h_{t+1}, h_{t+1}[partner])``; deep-output MLP (LayerNorm, spectral norm during
  training) on ``[h_{t+1}, X_t]``.
- :class:`SuhmoTransformer`: embedding, post-LN blocks of causal windowed self-attention, batch-cross
  attention to the partner's post-ln1 states, feed-forward; no positional encoding; a KV cache per
  layer bounded to ``context`` tokens equals the full recomputation (:meth:`SuhmoTransformer.full`).

Head (``GenConfig.output``): ``velocity`` (``V_{t+1} = G``, ``P_{t+1} = P_t + V_{t+1}``) or ``delta``
(``P_{t+1} = P_ref + G``, ``V_{t+1} = P_{t+1} - P_t``). Observed frames are teacher forced.

Every generator exposes the same stepping API (used by training, the reference inference and the
fixtures, so they cannot drift apart):

- ``gen(frames_obs (B,K,136), vel0 (B,136), horizon) -> {"pos": (B,K+horizon,136), "recon": (B,K-1,136)}``
- ``gen.begin(frames_obs, vel0, trace=None, trace_steps=0) -> (Stream, recon)``; ``Stream.advance()``
  returns the next free-running frame ``(B,136)``, endlessly (``training.stream``).

Notation of the shape comments: ``training.model_config``.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils import parametrize

from training import state as face_state
from training.model_config import N_COORDS, GenConfig, ModelConfigError, partner_index
from training.stream import Stream


IO_BUFFERS = ("io_shift", "io_scale", "out_scale")   # every generator has them (identity when unset)
IO_KEYS = IO_BUFFERS + ("head_basis",)               # + the motion basis of GenConfig.basis > 0


class Generator(nn.Module):
    """Base of both generators: the rollout of SPEC.md section 4 over ``start`` / ``step``.

    Input/output standardisation (training only, folded into the weights at export): the step input
    ``X = [P, V]`` enters the network as ``(X - io_shift) * io_scale`` and the head output is multiplied
    by ``out_scale``. Positions sit near 0.5 with a spread of ~0.17 while velocities are ~0.004, so
    without it the network barely sees its own velocity and its head must emit values 100x smaller
    than its activations. ``set_io`` sets them from data statistics; the identity (shift 0, scales 1)
    is the default and is what :func:`training.export.load` builds, because :meth:`export_tensors`
    folds the affine maps into the first layers and the head (exact algebra, so the SPEC.md graphs
    and the Rust crate are unchanged).

    Motion basis (``GenConfig.basis = k > 0``, training only): the head's last linear layer emits ``k``
    coefficients and the velocity is ``out_scale * head_basis @ g`` with ``head_basis (136, k)`` the
    leading principal directions of real velocities (``set_basis``), so every generated frame moves
    along coherent face motions (head translation, rotation, scale, mouth, brows, blinks) instead of
    136 independent coordinates. The export folds it as well (``W <- head_basis @ W``): the file has
    the ordinary ``(136, M)`` head.
    """

    cfg: GenConfig

    def _init_io(self) -> None:
        step_in = 2 * self.cfg.width
        self.register_buffer("io_shift", torch.zeros(step_in))
        self.register_buffer("io_scale", torch.ones(step_in))
        # one output scale (landmarks) or one per state coordinate (semantic: pose and modes differ 10x)
        self.register_buffer("out_scale", torch.ones(self.cfg.width) if self.cfg.semantic else torch.ones(()))
        if self.cfg.basis:
            self.register_buffer("head_basis", torch.eye(N_COORDS)[:, :self.cfg.basis].clone())
        if self.cfg.semantic:
            self.face = face_state.FaceState(self.cfg.modes)

    def set_face_model(self, fm: "face_state.FaceModel") -> None:
        """The semantic state's face model (SPEC 9.2): mean shape, modes, bounds."""
        if not self.cfg.semantic:
            raise ModelConfigError("set_face_model needs a generator built with state='semantic'")
        self.face.load_model(fm)

    slow_layer = None
    """The slow layer (SPEC 9.8, ``training.slow_layer.SlowLayer``) or None; not a parameter (fitted, not trained)."""

    def set_slow_layer(self, layer) -> None:
        """Add (or with None remove) the slow layer: its offset is added to every new state before the bound."""
        if layer is not None:
            if not self.cfg.semantic:
                raise ModelConfigError("the slow layer (SPEC 9.8) needs a generator built with state='semantic'")
            layer.validate(self.cfg.width)
        self.slow_layer = layer

    def head_map(self, g: torch.Tensor) -> torch.Tensor:
        """Head output ``(..., head_out)`` -> velocity (or delta) ``(..., 136)``: through the motion basis
        when there is one, then times ``out_scale``."""
        if self.cfg.basis:
            g = g @ self.head_basis.T
        return g * self.out_scale

    def set_basis(self, basis: torch.Tensor) -> None:
        """The motion basis ``(136, basis)``: column ``j`` is the velocity (in units of ``out_scale``)
        that head output ``j = 1`` produces (``training.train.standardise``: principal directions of real
        velocities scaled by their spread)."""
        if not self.cfg.basis:
            raise ModelConfigError("set_basis needs a generator built with GenConfig.basis > 0")
        if tuple(basis.shape) != (N_COORDS, self.cfg.basis) or not torch.isfinite(basis).all():
            raise ModelConfigError(f"motion basis must be finite (136, {self.cfg.basis}), got {tuple(basis.shape)}")
        with torch.no_grad():
            self.head_basis.copy_(basis.float())

    def norm_in(self, x: torch.Tensor) -> torch.Tensor:
        """Raw step inputs ``(..., 272)`` -> what the first layers see."""
        return (x - self.io_shift) * self.io_scale

    def set_io_vectors(self, shift: torch.Tensor, std: torch.Tensor, out_std: torch.Tensor) -> None:
        """Per-coordinate standardisation (semantic state): the step input ``[S, V] (2D)`` enters as
        ``(X - shift) / std`` and the head emits ``out_std (D,)`` units."""
        d = self.cfg.width
        ok = (tuple(shift.shape) == (2 * d,) and tuple(std.shape) == (2 * d,)
              and tuple(out_std.reshape(-1).shape) == (tuple(self.out_scale.reshape(-1).shape)[0],))
        if not ok or not all(torch.isfinite(t).all() for t in (shift, std, out_std)) or \
                float(std.min()) <= 0 or float(out_std.min()) <= 0:
            raise ModelConfigError("set_io_vectors needs finite shift/std (2D,), out_std like out_scale, positive spreads")
        with torch.no_grad():
            self.io_shift.copy_(shift.float())
            self.io_scale.copy_(1.0 / std.float())
            self.out_scale.copy_(out_std.float().reshape(self.out_scale.shape))

    def set_io(self, pos_centre: float, pos_std: float, vel_std: float, out_std: float) -> None:
        """Standardise positions as ``(P - pos_centre) / pos_std``, velocities as ``V / vel_std``, and
        emit head outputs in units of ``out_std`` (all positive finite except the centre)."""
        vals = (pos_centre, pos_std, vel_std, out_std)
        if not all(math.isfinite(v) for v in vals) or min(pos_std, vel_std, out_std) <= 0:
            raise ModelConfigError(f"set_io needs finite statistics and positive spreads, got {vals}")
        d = self.cfg.width
        with torch.no_grad():
            self.io_shift.zero_()
            self.io_shift[:d] = pos_centre
            self.io_scale[:d] = 1.0 / pos_std
            self.io_scale[d:] = 1.0 / vel_std
            self.out_scale.fill_(out_std)

    def io_meta(self) -> dict:
        """The standardisation as plain numbers (recorded in the weights metadata)."""
        if self.cfg.semantic:
            d = self.cfg.width
            return {"shift": self.io_shift[:d].tolist(), "state_std": (1 / self.io_scale[:d]).tolist(),
                    "vel_std": (1 / self.io_scale[d:]).tolist(), "out_std": self.out_scale.tolist(),
                    "basis": 0, "state": "semantic", "modes": self.cfg.modes}
        return {"pos_centre": float(self.io_shift[0]), "pos_std": float(1 / self.io_scale[0]),
                "vel_std": float(1 / self.io_scale[-1]), "out_std": float(self.out_scale),
                "basis": self.cfg.basis}

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """As ``nn.Module.load_state_dict``; a state without the standardisation buffers (exported
        weights, where they are folded, or checkpoints older than them) loads them as the identity."""
        state = dict(state_dict)
        for key in IO_BUFFERS:
            if key not in state:
                state[key] = torch.ones_like(getattr(self, key)) if key != "io_shift" else torch.zeros_like(self.io_shift)
        if self.cfg.semantic:                                         # exported names -> module buffers
            for name, buf in face_state.FaceState.EXPORT.items():
                if name in state:
                    state[f"face.{buf}"] = state.pop(name)
        return super().load_state_dict(state, strict=strict, assign=assign)

    def _input_layers(self) -> list[tuple[str, int]]:  # pragma: no cover - abstract
        """(weight name, first input column of X) of every layer that reads the step input."""
        raise NotImplementedError

    def _fold_io(self, out: dict[str, torch.Tensor]) -> None:
        """Fold ``norm_in`` into the layers reading ``X`` and ``head_map`` into the head (in place):
        ``W (x - m) s + b = (W diag(s)) x + (b - W (m s))``; ``o U (W h + b) = (o U W) h + o U b``."""
        shift = self.io_shift.double()
        scale = self.io_scale.double()
        step_in = 2 * self.cfg.width
        if (bool((shift == 0).all()) and bool((scale == 1).all()) and bool((self.out_scale == 1).all())
                and not self.cfg.basis):
            return
        for wname, col in self._input_layers():
            bname = wname.replace("weight_ih", "bias_ih").replace(".weight", ".bias")
            w = out[wname].double()
            wx = w[:, col:col + step_in]
            b = out[bname].double() - wx @ (shift * scale)
            w = w.clone()
            w[:, col:col + step_in] = wx * scale[None, :]
            out[wname], out[bname] = w.float().contiguous(), b.float().contiguous()
        hw, hb = self._head_names()
        o = self.out_scale.double().reshape(-1)                       # (1,) or (D,)
        w, b = out[hw].double(), out[hb].double()
        if self.cfg.basis:                                            # (basis, M) -> (136, M)
            w, b = self.head_basis.double() @ w, self.head_basis.double() @ b
        out[hw] = (w * o[:, None]).float().contiguous()
        out[hb] = (b * o).float().contiguous()

    def unfold_io(self, out: dict[str, torch.Tensor]) -> None:
        """The inverse of :meth:`_fold_io` (in place) with this generator's standardisation buffers: the
        exported tensors ``out`` become the weights that, read through ``norm_in`` and ``head_map``,
        compute what the exported ones do (``--init-from`` a weights file). Motion bases cannot be undone."""
        if self.cfg.basis:
            raise ModelConfigError("a generator with a motion basis cannot be unfolded from exported weights")
        shift = self.io_shift.double()
        scale = self.io_scale.double()
        step_in = 2 * self.cfg.width
        for wname, col in self._input_layers():
            bname = wname.replace("weight_ih", "bias_ih").replace(".weight", ".bias")
            w = out[wname].double().clone()
            wx = w[:, col:col + step_in] / scale[None, :]
            b = out[bname].double() + wx @ (shift * scale)
            w[:, col:col + step_in] = wx
            out[wname], out[bname] = w.float().contiguous(), b.float().contiguous()
        hw, hb = self._head_names()
        o = self.out_scale.double().reshape(-1)
        out[hw] = (out[hw].double() / o[:, None]).float().contiguous()
        out[hb] = (out[hb].double() / o).float().contiguous()

    def start(self, x0, partner, trace):  # pragma: no cover - abstract
        raise NotImplementedError

    def step(self, x, state, partner, trace):  # pragma: no cover - abstract
        raise NotImplementedError

    def tensor_names(self) -> list[str]:  # pragma: no cover - abstract
        raise NotImplementedError

    def head_layers(self) -> tuple[nn.LayerNorm, nn.Module]:  # pragma: no cover - abstract
        """The LayerNorm that feeds the output head and the head's final linear layer."""
        raise NotImplementedError

    def export_tensors(self) -> dict[str, torch.Tensor]:
        """The SPEC.md tensors by name, spectral norm folded (``W / sigma`` with the current power
        iteration vectors, as in eval mode) and the input/output standardisation folded
        (:meth:`_fold_io`), detached f32 contiguous copies."""
        was = self.training
        self.eval()
        try:
            with torch.no_grad():
                out = {}
                for name in self.tensor_names():
                    obj = self
                    for part in name.split("."):
                        obj = getattr(obj, part)
                    out[name] = obj.detach().to(torch.float32).contiguous().clone()
                self._fold_io(out)
                out = {k: v.cpu() for k, v in out.items()}                # the writers read host memory
                if self.cfg.semantic:
                    out.update(self.face.export())
                if self.slow_layer is not None:
                    out.update(self.slow_layer.tensors())
        finally:
            self.train(was)
        return out

    def begin(self, frames_obs: torch.Tensor, vel0: torch.Tensor, trace: dict | None = None,
              trace_steps: int = 0, ref: torch.Tensor | None = None, latent_keys: np.ndarray | None = None,
              latent_scale: float = 1.0, slow_scale: float = 1.0, mode_origin: float | None = None,
              bound_origin: float = 0.0, activity_scale: float = 1.0) -> tuple[Stream, torch.Tensor]:
        """Teacher-force the observed frames: ``frames_obs (B,K,136)``, ``vel0 (B,136)`` ->
        (a :class:`Stream` positioned at frame ``K-1``, ``recon (B,K-1,136)``). ``ref (B,136)``: each
        row's reference face for the semantic state's pose (SPEC 9.5; default frame 0; ignored by the
        landmark state). ``latent_keys (B,) uint64`` / ``latent_scale``: the latent of a latent model
        (SPEC 9.7; no keys = ``torch.randn`` knots, as in training). The stream's ``states`` list holds
        the state of every frame so far. ``mode_origin``, ``bound_origin``: see :func:`check_origins`."""
        _check_inputs(frames_obs, vel0)
        b, k, _ = frames_obs.shape
        if ref is not None and tuple(ref.shape) != (b, N_COORDS):
            raise ModelConfigError(f"ref must be ({b}, 136) reference faces, got {tuple(ref.shape)}")
        s = Stream(self, frames_obs[:, 0], vel0, trace, trace_steps, ref=ref, latent_keys=latent_keys,
                   latent_scale=latent_scale, slow_scale=slow_scale, mode_origin=mode_origin,
                   bound_origin=bound_origin, activity_scale=activity_scale)
        s.states = [s.shown]
        s.recon_states = []
        recon = []
        for t in range(1, k):
            recon.append(s.advance(teacher=frames_obs[:, t]))
            s.recon_states.append(s.last_state)
            s.states.append(s.shown)
        rec = torch.stack(recon, 1) if recon else frames_obs.new_zeros(b, 0, N_COORDS)
        return s, rec

    def forward(self, frames_obs: torch.Tensor, vel0: torch.Tensor, horizon: int,
                ref: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """``frames_obs (B,K,136)`` normalised, ``vel0 (B,136)`` -> ``pos (B,K+horizon,136)`` (the observed
        frames then ``horizon`` free-running ones), ``recon (B,K-1,136)`` (one-step predictions of
        observed frames ``1..K-1``), ``state (B,K+horizon,D)`` (the state of every frame: the observed
        ones encoded; equal to ``pos`` for the landmark state), ``state_vel0 (B,D)`` and
        ``engaged (B,)`` (steps on which the bound engaged). ``ref``: see :meth:`begin`. Differentiable."""
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 0:
            raise ModelConfigError(f"horizon must be an integer >= 0, got {horizon!r}")
        with parametrize.cached():                                      # spectral norm once per rollout
            s, rec = self.begin(frames_obs, vel0, ref=ref)
            v0 = s.v if frames_obs.shape[1] == 1 else None
            gen, states = [], list(s.states)
            for _ in range(horizon):
                gen.append(s.advance())
                states.append(s.shown)
        pos = torch.cat([frames_obs, torch.stack(gen, 1)], 1) if gen else frames_obs
        out = {"pos": pos, "recon": rec, "state": torch.stack(states, 1), "engaged": s.engaged}
        out["state_vel0"] = v0 if v0 is not None else self.state_vel0(frames_obs[:, 0], vel0, ref)
        return out

    def state_vel0(self, p0: torch.Tensor, vel0: torch.Tensor, ref: torch.Tensor | None = None) -> torch.Tensor:
        """The initial state velocity ``(B,D)`` of rows starting at ``p0`` with landmark velocity ``vel0``."""
        if not self.cfg.semantic:
            return vel0
        rp = self.face.pose(p0 if ref is None else ref)
        return self.face.encode(p0, rp) - self.face.encode(p0 - vel0, rp)

    def encode_window(self, pos: torch.Tensor, vel0: torch.Tensor, ref: torch.Tensor | None = None
                      ) -> tuple[torch.Tensor, torch.Tensor]:
        """Real windows ``pos (B,T,136)``, ``vel0 (B,136)`` -> their states ``(B,T,D)`` and initial state
        velocity ``(B,D)`` (identity for the landmark state): the D's view of real data."""
        if not self.cfg.semantic:
            return pos, vel0
        rp = self.face.pose(pos[:, 0] if ref is None else ref)
        return self.face.encode(pos, rp[:, None]), self.state_vel0(pos[:, 0], vel0, ref)


def _check_inputs(frames_obs, vel0):
    if not isinstance(frames_obs, torch.Tensor) or frames_obs.dim() != 3 or frames_obs.shape[-1] != N_COORDS \
            or frames_obs.shape[0] < 1 or frames_obs.shape[1] < 1:
        shape = tuple(frames_obs.shape) if isinstance(frames_obs, torch.Tensor) else type(frames_obs).__name__
        raise ModelConfigError(f"frames_obs must be a tensor (B>=1, K>=1, 136), got {shape}")
    if not isinstance(vel0, torch.Tensor) or tuple(vel0.shape) != (frames_obs.shape[0], N_COORDS):
        shape = tuple(vel0.shape) if isinstance(vel0, torch.Tensor) else type(vel0).__name__
        raise ModelConfigError(f"vel0 must be a tensor ({frames_obs.shape[0]}, 136), got {shape}")


def _lin(n_in: int, n_out: int) -> nn.Linear:
    return nn.Linear(n_in, n_out)


# --------------------------------------------------------------------------------------------------
# SUHMo-RNN
# --------------------------------------------------------------------------------------------------
class SuhmoRNN(Generator):
    """SUHMo-RNN (SPEC.md 4.1). Sizes ``hidden`` H, ``mlp`` M.

    State: ``(h (B,H), c (B,H), pool (B,H))``. ``spectral_norm=True`` parametrizes ``out.fc1..fc3``
    (training); exported weights are folded, so ``export.load`` builds with ``spectral_norm=False``.
    Trace stages: ``step0.h0``, ``step0.c0``, ``step0.pool0`` then per step ``x``, ``pool`` (the pool fed
    to this step), ``h``, ``c``, ``out_fc1``, ``out_ln1``, ``out_fc2``, ``out_ln2`` (LayerNorm outputs,
    before the LeakyReLU), ``head``, ``velocity``, ``pos``.
    """

    def __init__(self, cfg: GenConfig, spectral_norm: bool = True):
        super().__init__()
        if cfg.kind != "suhmo-rnn":
            raise ModelConfigError(f"SuhmoRNN needs kind suhmo-rnn, got {cfg.kind}")
        self.cfg = cfg
        h, m = cfg.hidden, cfg.mlp
        step_in = cfg.step_in                                         # X = [S, V, z]
        self.init = nn.Module()
        self.init.fc1 = _lin(2 * cfg.width, 2 * h)                     # the start token [S, V]
        self.init.fc2 = _lin(2 * h, 2 * h)
        self.lstm = nn.LSTMCell(step_in + h, h)
        self.out = nn.Module()
        self.out.fc1 = _lin(h + step_in, m)
        self.out.ln1 = nn.LayerNorm(m, eps=1e-5)
        self.out.fc2 = _lin(m, m)
        self.out.ln2 = nn.LayerNorm(m, eps=1e-5)
        self.out.fc3 = _lin(m, cfg.head_out)
        self._init_io()
        if spectral_norm:
            sn = torch.nn.utils.parametrizations.spectral_norm
            for name in ("fc1", "fc2", "fc3"):
                setattr(self.out, name, sn(getattr(self.out, name)))

    def tensor_names(self) -> list[str]:
        names = [f"init.{l}.{p}" for l in ("fc1", "fc2") for p in ("weight", "bias")]
        names += ["lstm.weight_ih", "lstm.weight_hh", "lstm.bias_ih", "lstm.bias_hh"]
        names += [f"out.{l}.{p}" for l in ("fc1", "ln1", "fc2", "ln2", "fc3") for p in ("weight", "bias")]
        return names

    def head_layers(self) -> tuple[nn.LayerNorm, nn.Module]:
        return self.out.ln2, self.out.fc3

    def _head_names(self) -> tuple[str, str]:
        return "out.fc3.weight", "out.fc3.bias"

    def _input_layers(self) -> list[tuple[str, int]]:
        return [("init.fc1.weight", 0), ("lstm.weight_ih", 0), ("out.fc1.weight", self.cfg.hidden)]

    def start(self, x0, partner, trace):
        hd = self.cfg.hidden
        z = self.init.fc2(F.relu(self.init.fc1(x0)))                  # (B,2H)
        h, c = z[:, :hd], z[:, hd:]                                    # (B,H) each
        pool = torch.maximum(h, h[partner])                            # (B,H)
        if trace is not None:
            trace["h0"], trace["c0"], trace["pool0"] = h, c, pool
        return h, c, pool

    def step(self, x, state, partner, trace):
        h, c, pool = state
        h, c = self.lstm(torch.cat([x, pool], -1), (h, c))             # (B,H) each
        pool_next = torch.maximum(h, h[partner])
        a1 = self.out.fc1(torch.cat([h, x], -1))                       # (B,M)
        n1 = self.out.ln1(a1)
        a2 = self.out.fc2(F.leaky_relu(n1, 0.01))                      # (B,M)
        n2 = self.out.ln2(a2)
        g = self.out.fc3(F.leaky_relu(n2, 0.01))                       # (B,136)
        if trace is not None:
            trace["pool"], trace["h"], trace["c"] = pool, h, c
            trace["out_fc1"], trace["out_ln1"], trace["out_fc2"], trace["out_ln2"] = a1, n1, a2, n2
        return g, (h, c, pool_next)


# --------------------------------------------------------------------------------------------------
# SUHMo-Transformer
# --------------------------------------------------------------------------------------------------
class Attention(nn.Module):
    """Multi-head attention with explicit ``q, k, v, out`` Linear(E -> E) (no packed weights).

    ``attend(q_in (B,Tq,E), k_in, v_in (B,Tk,E) already projected, mask (Tq,Tk) bool True = allowed)``:
    heads split in order, ``softmax(q k^T / sqrt(E/NH))``, heads concatenated, ``out`` projection.
    """

    def __init__(self, embed: int, heads: int):
        super().__init__()
        self.heads, self.hd = heads, embed // heads
        self.q, self.k, self.v, self.out = (_lin(embed, embed) for _ in range(4))

    def split(self, x: torch.Tensor) -> torch.Tensor:
        """(B,T,E) -> (B,NH,T,hd)."""
        b, t, _ = x.shape
        return x.view(b, t, self.heads, self.hd).transpose(1, 2)

    def attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None):
        """q (B,NH,Tq,hd), k, v (B,NH,Tk,hd) -> (B,Tq,E) after the out projection.

        ``softmax(q k^T / sqrt(hd) + mask) v`` (PyTorch's fused ``scaled_dot_product_attention``, the
        same formula as :meth:`attend_naive`)."""
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)    # (B,NH,Tq,hd)
        b, _, tq, _ = o.shape
        return self.out(o.transpose(1, 2).reshape(b, tq, self.heads * self.hd))

    def attend_naive(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None):
        """Reference of :meth:`attend`, written out."""
        s = q @ k.transpose(-1, -2) / math.sqrt(self.hd)               # (B,NH,Tq,Tk)
        if mask is not None:
            s = s.masked_fill(~mask, float("-inf"))
        o = torch.softmax(s, -1) @ v                                   # (B,NH,Tq,hd)
        b, _, tq, _ = o.shape
        return self.out(o.transpose(1, 2).reshape(b, tq, self.heads * self.hd))


class Block(nn.Module):
    """Post-LN block: self-attention, batch-cross attention to the partner's post-ln1 states, FF."""

    def __init__(self, cfg: GenConfig):
        super().__init__()
        e = cfg.embed
        self.self_attn = Attention(e, cfg.heads)
        self.ln1 = nn.LayerNorm(e, eps=1e-5)
        self.cross_attn = Attention(e, cfg.heads)
        self.ln2 = nn.LayerNorm(e, eps=1e-5)
        self.ff1 = _lin(e, cfg.ff)
        self.ff2 = _lin(cfg.ff, e)
        self.ln3 = nn.LayerNorm(e, eps=1e-5)


def band_mask(t_q: int, t_k: int, window: int, device=None) -> torch.Tensor:
    """(Tq,Tk) bool: query ``i`` (absolute position ``Tk - Tq + i``) sees keys ``j`` with
    ``pos - window < j <= pos`` (causal, bounded to ``window`` tokens)."""
    qi = torch.arange(t_q, device=device)[:, None] + (t_k - t_q)
    kj = torch.arange(t_k, device=device)[None, :]
    return (kj <= qi) & (kj > qi - window)


class SuhmoTransformer(Generator):
    """SUHMo-Transformer (SPEC.md 4.2). Sizes ``embed`` E, ``layers`` L, ``heads`` NH, ``ff``,
    ``head_hidden`` M, ``context`` W.

    State: per layer a dict of the last ``W`` tokens' self keys/values ``sk, sv`` and cross keys/values
    ``ck, cv`` (projections of the PARTNER's post-ln1 states), each ``(B,NH,n,hd)``, plus the fused
    projection weights of the rollout. Trace stages per step: ``x``, ``embed``, ``block{l}.self_attn``, ``block{l}.ln1``,
    ``block{l}.cross_attn``, ``block{l}.ln2``, ``block{l}.ff1`` (before the LeakyReLU),
    ``block{l}.ff2``, ``block{l}.ln3``, ``head_fc1``, ``head_ln`` (before the LeakyReLU), ``head``,
    ``velocity``, ``pos``.
    """

    def __init__(self, cfg: GenConfig, spectral_norm: bool = True):
        super().__init__()
        del spectral_norm   # not used by this kind (accepted so both kinds build alike)
        if cfg.kind != "suhmo-transformer":
            raise ModelConfigError(f"SuhmoTransformer needs kind suhmo-transformer, got {cfg.kind}")
        self.cfg = cfg
        self.embed = _lin(cfg.step_in, cfg.embed)
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.layers))
        self.head = nn.Module()
        self.head.fc1 = _lin(cfg.embed, cfg.head_hidden)
        self.head.ln = nn.LayerNorm(cfg.head_hidden, eps=1e-5)
        self.head.fc2 = _lin(cfg.head_hidden, cfg.head_out)
        self._init_io()

    def tensor_names(self) -> list[str]:
        wb = ("weight", "bias")
        names = [f"embed.{p}" for p in wb]
        for l in range(self.cfg.layers):
            for a in ("self_attn", "cross_attn"):
                names += [f"blocks.{l}.{a}.{m}.{p}" for m in ("q", "k", "v", "out") for p in wb]
            names += [f"blocks.{l}.{m}.{p}" for m in ("ln1", "ln2", "ff1", "ff2", "ln3") for p in wb]
        names += [f"head.{m}.{p}" for m in ("fc1", "ln", "fc2") for p in wb]
        return names

    def head_layers(self) -> tuple[nn.LayerNorm, nn.Module]:
        return self.head.ln, self.head.fc2

    def _head_names(self) -> tuple[str, str]:
        return "head.fc2.weight", "head.fc2.bias"

    def _input_layers(self) -> list[tuple[str, int]]:
        return [("embed.weight", 0)]

    def _head(self, x, trace):
        a = self.head.fc1(x)
        n = self.head.ln(a)
        g = self.head.fc2(F.leaky_relu(n, 0.2))
        if trace is not None:
            trace["head_fc1"], trace["head_ln"] = a, n
        return g

    def full(self, xs: torch.Tensor, zs: torch.Tensor | None = None) -> torch.Tensor:
        """Full recomputation with the band mask: raw step inputs ``xs (B,T,272)`` (and the latent
        ``zs (B,T,L)`` of a latent model) -> head outputs ``(B,T,136)`` (after ``out_scale``); row ``t``
        is what :meth:`step` returns at frame ``t`` (the reference for the KV cache, and the causality
        tests)."""
        b, t, _ = xs.shape
        partner = partner_index(b, self.cfg.pair_mixing, xs.device)
        mask = band_mask(t, t, self.cfg.context, xs.device)
        xin = self.norm_in(xs)
        if self.cfg.latent:
            if zs is None or tuple(zs.shape) != (b, t, self.cfg.latent):
                raise ModelConfigError(f"a latent model's full() needs zs ({b}, {t}, {self.cfg.latent})")
            xin = torch.cat([xin, zs], -1)
        x = self.embed(xin)                                            # (B,T,E)
        for blk in self.blocks:
            sa = blk.self_attn
            x = blk.ln1(x + sa.attend(sa.split(sa.q(x)), sa.split(sa.k(x)), sa.split(sa.v(x)), mask))
            ca, xp = blk.cross_attn, x[partner]
            y = blk.ln2(x + ca.attend(ca.split(ca.q(x)), ca.split(ca.k(xp)), ca.split(ca.v(xp)), mask))
            x = blk.ln3(y + blk.ff2(F.leaky_relu(blk.ff1(y), 0.2)))
        return self.head_map(self._head(x, None))

    def start(self, x0, partner, trace):
        # per layer: fused projection weights (one matmul for self q/k/v, one for cross k/v) and the cache
        state = []
        for blk in self.blocks:
            sa, ca = blk.self_attn, blk.cross_attn
            state.append({
                "w_qkv": torch.cat([sa.q.weight, sa.k.weight, sa.v.weight]),
                "b_qkv": torch.cat([sa.q.bias, sa.k.bias, sa.v.bias]),
                "w_kv": torch.cat([ca.k.weight, ca.v.weight]), "b_kv": torch.cat([ca.k.bias, ca.v.bias]),
            })
        return state

    def step(self, x, state, partner, trace):
        """One token per row: ``x (B,272)`` -> head output ``(B,136)``. The cache of layer ``l`` holds
        the self keys/values of the row's last ``W`` tokens (``sk, sv``) and the cross keys/values of
        its PARTNER's last ``W`` post-ln1 states (``ck, cv``), each ``(B,NH,n<=W,hd)``."""
        w, e = self.cfg.context, self.cfg.embed

        def push(old, new):                                            # append, keep the last W tokens
            full = new if old is None else torch.cat([old, new], 2)
            return full[:, :, -w:] if full.shape[2] > w else full

        h = self.embed(x)[:, None]                                     # (B,1,E)
        if trace is not None:
            trace["embed"] = h[:, 0]
        new_state = []
        for l, blk in enumerate(self.blocks):
            st = state[l]
            sa, ca = blk.self_attn, blk.cross_attn
            q, k, v = F.linear(h, st["w_qkv"], st["b_qkv"]).split(e, -1)          # (B,1,E) each
            sk, sv = push(st.get("sk"), sa.split(k)), push(st.get("sv"), sa.split(v))
            a = sa.attend(sa.split(q), sk, sv, None)                   # (B,1,E)
            h1 = blk.ln1(h + a)
            k, v = F.linear(h1[partner], st["w_kv"], st["b_kv"]).split(e, -1)     # partner's keys/values
            ck, cv = push(st.get("ck"), ca.split(k)), push(st.get("cv"), ca.split(v))
            c = ca.attend(ca.split(ca.q(h1)), ck, cv, None)
            h2 = blk.ln2(h1 + c)
            f1 = blk.ff1(h2)
            f2 = blk.ff2(F.leaky_relu(f1, 0.2))
            h = blk.ln3(h2 + f2)
            new_state.append({**st, "sk": sk, "sv": sv, "ck": ck, "cv": cv})
            if trace is not None:
                p = f"block{l}."
                for name, val in (("self_attn", a), ("ln1", h1), ("cross_attn", c), ("ln2", h2),
                                  ("ff1", f1), ("ff2", f2), ("ln3", h)):
                    trace[p + name] = val[:, 0]
        return self._head(h[:, 0], trace), new_state


def build_generator(cfg: GenConfig, spectral_norm: bool = True) -> Generator:
    """:class:`SuhmoRNN` or :class:`SuhmoTransformer` for ``cfg.kind`` (f32, CPU, train mode)."""
    if not isinstance(cfg, GenConfig):
        raise ModelConfigError(f"build_generator needs a GenConfig, got {type(cfg).__name__}")
    cls = SuhmoRNN if cfg.kind == "suhmo-rnn" else SuhmoTransformer
    return cls(cfg, spectral_norm=spectral_norm)


def count_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
