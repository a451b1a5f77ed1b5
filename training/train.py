"""Train SUHMo generators (and the L2-only / Delta baselines and the ablations) on the CPU or a GPU.

``python -m training.train -h`` lists every flag. One run = one output folder (``--out``):

- ``config.json``  the run's settings, generator / discriminator / loss configs;
- ``log.jsonl``    one JSON object per line: ``{"type": "train", "iter", ...}`` (means over the last
  ``--log-every`` iterations; ``sec_per_iter`` wall clock, ``cpu_per_iter`` process CPU time, the
  uncontended single-thread cost), ``{"type": "val", ...}`` (validation metrics), ``{"type": "nan", ...}``
  (skipped steps, reloads), ``{"type": "start"|"end", ...}``;
- ``last.pt`` / ``best.pt``  checkpoints (``best`` = lowest validation score); never written with
  non-finite weights;
- ``losses.png`` / ``metrics.png``  plots of the log (matplotlib, Agg);
- the weights file of ``--export`` (of ``best.pt``, else ``last.pt``; SPEC.md section 7).

One iteration = ``--d-steps`` D steps then one G step, each on its own batch (default D:G 1:1; the
L2-only variant has only the G step). G and the Ds see standardised coordinates (``standardise``:
statistics of real training windows; folded into the exported weights; ``--no-standardise`` feeds them
raw coordinates). Adam betas (0.5, 0.999), gradient-norm clip 1.0 for each network.

Default learning rates: the paper's (G 2e-5, D 1e-5) are tuned for 50k+ iterations at batch 50; our CPU
budget gives ~2-5k iterations, so the defaults are G 1e-4, D 1e-4 (see the report for the short-run
measurements that chose them).

Validation (every ``--val-every`` iterations and at the end; ``training.validation``): fixed val windows
rolled out with the reference inference; ``score = fd + |ln speed_ratio|`` selects ``best.pt``.

The parts of a run live in their own modules: the settings and flags in ``training.train_config``, the
losses (the classic and the persistent-stream objectives) in ``training.losses``, the persistent streams in
``training.horizon``, starting from a checkpoint or weights file (``--init-from``) in
``training.warm_start``; this module holds the loop, the checkpoints, the logs and ``main``.

NaN survival: a step whose loss or gradient norm is not finite is skipped (no optimiser update) and
counted (``skip`` in the bar, ``nan`` lines in the log); after ``--nan-patience`` consecutive iterations
with a skipped step the networks and optimisers are reloaded from the last good checkpoint (in memory)
and both learning rates are halved (the iteration counter keeps counting).

Resume (``--resume``): reads ``OUT/last.pt`` and continues its iteration count, RNG streams, optimiser
states, learning-rate scale and best score; the model-defining settings (kind, variant, ablation,
preset, horizon, seed, data) come from the checkpoint and must not contradict the flags. ``--minutes``
is the budget of this invocation; ``--max-iters`` is the total iteration count. A run may resume on another
device (checkpoints hold CPU tensors); on the CPU a resumed run is bit-identical to an uninterrupted one.

Device and processes (``training.devices``): ``--device auto|cpu|cuda`` (CLI default ``auto``: CUDA when
PyTorch sees a GPU, else the CPU; the Python API's ``TrainConfig`` defaults to ``cpu``). Networks, optimiser
states, stream cohorts and face buffers live on the device; each sampled batch is moved there once and the
loop reads back only scalar losses. ``torchrun --nproc_per_node N -m training.train ...`` trains with N
processes: each draws its own data stream (seed + rank; rank 0's is the single-process stream), the
gradients of every update are averaged over the ranks (``training.devices.average_gradients``), so
``--batch-pairs`` is per process; rank 0 alone validates and writes checkpoints, logs, plots and the
export; the checkpoint holds every rank's RNG state, so a resume with the same N continues each stream.
"""
from __future__ import annotations

import contextlib
import copy
import json
import math
import os
import random
import sys
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from training import data, devices, discriminators, generators, horizon, losses, model_config
from training import state as state_mod
from training.train_config import (  # noqa: F401  (TrainConfig, build_parser: the API of this module too)
    TrainConfig, TrainError, build_discriminators, build_parser, config_from_args, d_config, gen_config,
    load_checkpoint)
from training.validation import Validator
from training.warm_start import init_from, settle_spectral_norm  # noqa: F401

CKPT_VERSION = 1


# --------------------------------------------------------------------------------------------------
# the trainer
# --------------------------------------------------------------------------------------------------
def _finite_module(m: torch.nn.Module | None) -> bool:
    if m is None:
        return True
    return all(torch.isfinite(t).all() for t in m.state_dict().values() if t.is_floating_point())


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else (1e308 if obj > 0 else -1e308)
    if isinstance(obj, (np.floating, np.integer)):
        return _jsonable(obj.item())
    if isinstance(obj, Path):
        return str(obj)
    return obj


def quiet_head(gen: torch.nn.Module, gain: float) -> None:
    """Set the LayerNorm feeding the generator's head to ``gain`` and zero the head bias.

    The bias: PyTorch's default init (uniform +-1/sqrt(M)) is a constant velocity, i.e. a drift.
    The gain (``--head-gain``, 0 = auto): with the standardised output (``standardise``) the head emits
    velocities in units of the real velocity spread, so gain 1 (auto) is the natural scale. The RNN
    head carries spectral norm (gain <= 1), which bounds the per-frame output norm by about
    ``gain * sqrt(M)``, so a small gain also bounds the initial speed. (Measured: gain 0.1 and gain 1
    both stayed near speed ratio 0.13 for the first 300-1,000 iterations without the motion basis;
    the basis, not the gain, is what got the speed up.) With raw coordinates (``--no-standardise``) a
    unit gain moves faces ~1 per frame, so auto is 0.005 there. The graph is unchanged (the exported
    LayerNorm weight carries the value)."""
    if not 0.0 < gain <= 1.0:
        raise TrainError(f"--head-gain must be in (0, 1] (or 0 for auto), got {gain}")
    ln, last = gen.head_layers()
    with torch.no_grad():
        ln.weight.fill_(gain)
        last.bias.zero_()   # default init is uniform +-1/sqrt(M): a constant drift of ~0.05 per frame


def standardise(gen: generators.Generator, ds: losses.Discriminators | None, pieces, cfg: "TrainConfig") -> dict:
    """Set G's input/output standardisation and every D's feature standardisation from real training
    windows (512 rows of a sampler with its own seed, so the training batches are not disturbed).

    G: positions ``(P - mean) / std`` and velocities ``V / std`` (scalars over all coordinates), head
    output in units of the velocity spread (``delta`` head: the spread of ``P_t - P_0``). D: per-channel
    mean and per-block spread of ``[P, V, A]`` (``discriminators._Scaled``). Returns the numbers (logged)."""
    sampler = data.WindowSampler(pieces, horizon=cfg.horizon, observed=(1, cfg.observed_max), augment=True,
                                 seed=cfg.seed + 7919)
    b = sampler.sample(256)
    pos, vel0 = torch.from_numpy(b["pos"]), torch.from_numpy(b["vel0"])
    if gen.cfg.semantic:
        return _standardise_state(gen, ds, pos, vel0, torch.from_numpy(b["ref"]))
    vel, _ = data.derivatives(pos, vel0)
    centre = float(pos.mean())
    pos_std, vel_std = float(pos.std()), float(vel.std())
    target = (pos[:, 1:] - pos[:, :1]) if gen.cfg.output == "delta" else vel       # what the head emits
    out_std = float(target.std())
    gen.set_io(centre, pos_std, vel_std, out_std)
    if gen.cfg.basis:
        # principal directions of the (uncentred) second moment, each scaled by its spread
        t = target.reshape(-1, model_config.N_COORDS).double()
        ev, vec = torch.linalg.eigh(t.T @ t / len(t))
        top = torch.argsort(ev, descending=True)[:gen.cfg.basis]
        gen.set_basis(vec[:, top] * ev[top].clamp_min(0).sqrt() / out_std)
    if ds is not None:
        ds.load_feature_stats(discriminators.feature_stats(losses.features(pos, vel0)))
    return gen.io_meta()


def _standardise_state(gen: generators.Generator, ds, pos, vel0, ref) -> dict:
    """Semantic state: per-coordinate statistics of real states ``S`` and velocities ``V`` (the step
    input), of what the head emits (``V``, or ``S_t - S_0`` for the delta head), and of the D features."""
    with torch.no_grad():
        st, sv0 = gen.encode_window(pos, vel0, ref)                  # (N,T,D), (N,D)
    vel, _ = data.derivatives(st, sv0)
    d = gen.cfg.width
    flat_s, flat_v = st.reshape(-1, d), vel.reshape(-1, d)
    target = (st[:, 1:] - st[:, :1]).reshape(-1, d) if gen.cfg.output == "delta" else flat_v
    shift = torch.cat([flat_s.mean(0), torch.zeros(d)])
    std = torch.cat([flat_s.std(0), flat_v.std(0)]).clamp_min(1e-6)
    gen.set_io_vectors(shift, std, target.std(0).clamp_min(1e-6))
    if ds is not None:
        ds.load_feature_stats(discriminators.feature_stats(losses.features(st, sv0)))
    return gen.io_meta()


class Trainer:
    """Networks, optimisers, batches, validation, checkpoints and logs of one run.

    ``Trainer(cfg)`` loads the data of ``cfg.data``; tests pass ``train_pieces`` / ``val_pieces`` (lists
    of ``data.Piece``) directly. ``step()`` runs one iteration and returns its loss parts; ``run()`` the
    whole loop; ``save`` / ``load`` the checkpoints.
    """

    def __init__(self, cfg: TrainConfig, train_pieces=None, val_pieces=None, validate: bool = True):
        self.cfg = cfg
        self.lc = cfg.loss_config
        self.device = devices.resolve(cfg.device)
        self.dist = devices.init_from_env(self.device)
        rs = cfg.seed + self.dist.rank          # this process's random streams (rank 0: the single-process ones)
        torch.set_num_threads(cfg.threads)
        random.seed(rs)
        torch.manual_seed(rs)
        if train_pieces is None:
            train_pieces = data.load_pieces(cfg.data_dir, split="train")
        if not train_pieces:
            raise TrainError(f"no training pieces in {data.describe_data(cfg.data_dir)}: point --data at a folder of landmark npz "
                             f"(clips.tsv + landmarks/ or *.npz)")
        self.gen_cfg = gen_config(cfg)
        self.gen = generators.build_generator(self.gen_cfg)
        self.face_note = ""
        if self.gen_cfg.semantic:
            if cfg.face_model:
                fm = state_mod.FaceModel.load(cfg.face_model).with_modes(cfg.modes)
                self.face_note = f"loaded {cfg.face_model}"
            else:
                fm = state_mod.fit(train_pieces, modes=cfg.modes, max_modes=max(cfg.modes, 40))
                self.face_note = "fitted on the train split"
            self.gen.set_face_model(fm)
        self.slow_note = ""
        if cfg.slow:
            from training import slow_layer
            try:
                layer = slow_layer.SlowLayer.load(cfg.slow, cfg.slow_gain if cfg.slow_gain >= 0 else None)
                self.gen.set_slow_layer(layer)
            except (slow_layer.SlowError, model_config.ModelConfigError) as e:
                raise TrainError(f"--slow {cfg.slow}: {e}") from e
            self.slow_note = f"{cfg.slow} (gain {layer.gain:g}, VAR({layer.order}) over {layer.dims} coordinates)"
        self.ds = build_discriminators(cfg)
        self.io_stats = standardise(self.gen, self.ds, train_pieces, cfg) if cfg.standardise else {}
        quiet_head(self.gen, cfg.head_gain or (1.0 if cfg.standardise else 0.005))
        self.gen.to(self.device)
        betas = (0.5, 0.999)
        self.opt_g = torch.optim.Adam(self.gen.parameters(), lr=cfg.lr_g, betas=betas)
        self.sampler = data.WindowSampler(train_pieces, horizon=cfg.horizon, observed=(1, cfg.observed_max),
                                          augment=True, seed=rs)
        self.hc = horizon.HorizonConfig(cohorts=cfg.streams, window=cfg.horizon, mean_s=cfg.stream_mean_s,
                                        slow=cfg.slow_d, augment=cfg.augment_d, ema=cfg.ema, r1=cfg.r1,
                                        w_bound=cfg.w_bound,
                                        jitter=tuple(cfg.d_jitter * j for j in horizon.HorizonConfig.jitter))
        self.ema = horizon.EMA(self.gen, cfg.ema) if cfg.ema else None
        self.cohorts = None
        self.moments = None
        self.ages: list[int] = []
        self.d_count = 0
        if cfg.streams:
            self.cohorts = horizon.Cohorts(self.gen, self.sampler, cfg.batch_pairs, self.hc, cfg.seed,
                                           device=self.device)
            self.real_sampler = horizon.LaggedSampler(train_pieces, cfg.horizon + 1,
                                                      int(self.hc.max_lag_s * data.FPS), rs + 17)
            self.augmenter = (horizon.StateAugment(self.gen.face, self.hc, device=self.device)
                              if cfg.augment_d else None)
            with torch.no_grad():                                      # the Ds read S - C: their statistics too
                r_s, r_v = horizon.real_centred(self.gen, self.real_sampler.sample(128))
            self.ds.load_feature_stats(discriminators.feature_stats(losses.features(r_s, r_v)))
            self.aug_gen = torch.Generator(device=self.device).manual_seed(rs + 99)
            if cfg.slow_d:
                dc = d_config(cfg)
                sc = discriminators.DConfig(hidden=dc.hidden, frame_hidden=dc.frame_hidden, scales=(10, 20, 40),
                                    width=self.gen_cfg.width)
                self.ds.slow = discriminators.WindowD(sc)
                self.slow_sampler = horizon.LaggedSampler(train_pieces, self.hc.slow_frames,
                                                          int(self.hc.max_lag_s * data.FPS), rs + 23,
                                                          by_person=cfg.slow_d_people)
                b = self.slow_sampler.sample(64)
                with torch.no_grad():
                    st, _ = horizon.real_centred(self.gen, b)
                self.ds.slow.load_feature_stats(discriminators.feature_stats(losses.slow_features(st, self.hc.slow_stride)))
            self.moments = losses.Moments() if cfg.w_moments else None
            if self.moments is not None:                               # real statistics to start from
                with torch.no_grad():
                    r_s, _ = horizon.real_centred(self.gen, self.real_sampler.sample(128))
                    sl = None
                    if cfg.slow_d:
                        sl, _ = horizon.real_centred(self.gen, self.slow_sampler.sample(64))
                self.moments.decay = 0.0
                self.moments.update(r_s, sl)
                self.moments.decay = 0.98
        if self.ds is not None:
            self.ds.to(self.device)
        if self.dist.on:                         # every rank starts from rank 0's networks (as DDP does)
            devices.broadcast(self.gen, self.ds, self.ema.model if self.ema else None)
        self.opt_d = torch.optim.Adam(self.ds.parameters(), lr=cfg.lr_d, betas=betas) if self.ds else None
        self.validator = None
        self.val_note = ""
        self._rng_ranks: list | None = None
        self._ckpt_iter = -1
        if validate and self.dist.main:          # rank 0 alone validates
            if val_pieces is None:
                val_pieces = data.load_pieces(cfg.data_dir, split="val")
            if not [p for p in val_pieces if len(p) >= cfg.val_frames + 2]:
                self.val_note = (f"no val piece of {cfg.val_frames + 2} frames: validating on the train "
                                 f"pieces (use a folder with more people or a smaller --val-frames)")
                warnings.warn(self.val_note)
                val_pieces = train_pieces
            self.validator = Validator(val_pieces, cfg.val_n, cfg.val_frames, cfg.seed,
                                       long_frames=int(cfg.val_long_s * data.FPS))
        self.init_note = init_from(self, cfg.init_from) if cfg.init_from else ""
        self.iter = 0
        self.lr_scale = 1.0
        self.best_score = math.inf
        self.best_iter = -1
        self.skipped = {"d": 0, "g": 0}
        self.bad_streak = 0
        self.reloads = 0
        self.minutes_total = 0.0
        self._good = self.state_dict()           # last good state (in memory), for NaN recovery
        self.out = Path(cfg.out)

    # ---------------------------------------------------------------- state
    def state_dict(self) -> dict:
        """The checkpoint dict (keys documented in the module doc of ``training.export``)."""
        cfg = self.cfg
        return {
            "version": CKPT_VERSION,
            "gen_config": {**self.gen_cfg.to_meta(), "kind": cfg.kind, "variant": cfg.variant,
                           "ablation": cfg.ablation, "basis": self.gen_cfg.basis},
            "gen": copy.deepcopy(self.gen.state_dict()),
            **({"gen_ema": copy.deepcopy(self.ema.model.state_dict()), "ema_n": self.ema.n} if self.ema else {}),
            "d": copy.deepcopy(self.ds.state_dict()) if self.ds else {},
            "d_config": _jsonable(asdict(d_config(cfg))),
            "opt": {"g": copy.deepcopy(self.opt_g.state_dict()),
                    "d": copy.deepcopy(self.opt_d.state_dict()) if self.opt_d else {}},
            "iter": self.iter,
            "rng": self._rng(),
            **({"world_size": self.dist.world, "rng_ranks": self._rng_ranks} if self._rng_ranks else {}),
            "lr_scale": self.lr_scale,
            "best_score": self.best_score if math.isfinite(self.best_score) else 1e308,
            "best_iter": self.best_iter,
            "skipped": dict(self.skipped),
            "reloads": self.reloads,
            "train_config": _jsonable(asdict(cfg)),
            "train_info": self.train_info(),
            **({"slow_layer": {"tensors": self.gen.slow_layer.tensors(), "config": self.gen.slow_layer.config()}}
               if self.gen.slow_layer is not None else {}),
        }

    def _rng(self) -> dict:
        """This process's random streams (torch, python, the window sampler)."""
        return {"torch": torch.get_rng_state(), "python": list(_py_state()),
                "sampler": _jsonable(self.sampler.rng.bit_generator.state)}

    def train_info(self) -> dict:
        cfg = self.cfg
        return {"preset": cfg.preset, "seed": cfg.seed, "iterations": self.iter,
                "minutes": round(self.minutes_total, 3), "data": data.describe_data(cfg.data_dir),
                "split": "train", "val_split": "val" if not self.val_note else "train",
                "best_val_score": self.best_score if math.isfinite(self.best_score) else None,
                "best_iter": self.best_iter, "batch_pairs": cfg.batch_pairs, "horizon": cfg.horizon,
                "lr_g": cfg.lr_g * self.lr_scale, "lr_d": cfg.lr_d * self.lr_scale,
                "kind": cfg.kind, "variant": cfg.variant, "ablation": cfg.ablation,
                "state": cfg.state, **({"init_from": self.init_note} if self.init_note else {}),
                **({"modes": cfg.modes, "face_model": self.face_note}
                                       if cfg.state == "semantic" else {}),
                **({"slow_layer": self.slow_note} if getattr(self, "slow_note", "") else {})}

    def load_state_dict(self, ck: dict, rng: bool = True) -> None:
        """Restore networks, optimisers and counters (and the RNG streams when ``rng``)."""
        self.gen.load_state_dict(ck["gen"])
        if self.ema is not None:
            self.ema.model.load_state_dict(ck.get("gen_ema", ck["gen"]))
            self.ema.n = int(ck.get("ema_n", 0))
        if self.ds is not None:
            self.ds.load_state_dict(ck["d"])
            self.opt_d.load_state_dict(ck["opt"]["d"])
        self.opt_g.load_state_dict(ck["opt"]["g"])
        self.lr_scale = float(ck.get("lr_scale", 1.0))
        self._apply_lr()
        if rng:
            self.iter = int(ck["iter"])
            mine = ck["rng"]
            if self.dist.rank:                   # another rank: its own streams when the checkpoint has them
                ranks = ck.get("rng_ranks") or []
                mine = ranks[self.dist.rank] if len(ranks) == self.dist.world else None
                if mine is None:
                    warnings.warn(f"{len(ranks) or 1} rank(s) in the checkpoint, {self.dist.world} now: rank "
                                  f"{self.dist.rank} starts a fresh data stream")
            if mine is not None:
                torch.set_rng_state(mine["torch"])
                random.setstate(_py_unstate(mine["python"]))
                self.sampler.rng.bit_generator.state = mine["sampler"]
            b = float(ck.get("best_score", math.inf))
            self.best_score = b if b < 1e300 else math.inf
            self.best_iter = int(ck.get("best_iter", -1))
            self.skipped = dict(ck.get("skipped", self.skipped))
            self.reloads = int(ck.get("reloads", 0))
            self.minutes_total = float(ck.get("train_info", {}).get("minutes", 0.0))

    def _apply_lr(self):
        for g in self.opt_g.param_groups:
            g["lr"] = self.cfg.lr_g * self.lr_scale
        if self.opt_d:
            for g in self.opt_d.param_groups:
                g["lr"] = self.cfg.lr_d * self.lr_scale

    def finite(self) -> bool:
        """True when every weight (and optimiser moment) is finite."""
        return _finite_module(self.gen) and _finite_module(self.ds)

    def save(self, path: Path) -> bool:
        """Write a checkpoint atomically (CPU tensors, whatever the device; ranks other than 0 only keep
        it in memory for NaN recovery); refuses (returns False) when a weight is not finite."""
        if not self.finite():
            return False
        ck = self.state_dict()
        if self.dist.main:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            torch.save(ck if self.device.type == "cpu" else _to_cpu(ck), tmp)
            os.replace(tmp, path)
        self._good = ck
        return True

    # ---------------------------------------------------------------- steps
    def _dev(self, b: dict, *keys: str) -> tuple[torch.Tensor, ...]:
        """Arrays of a sampled batch on the device (the one host-to-device copy of an iteration)."""
        return tuple(torch.from_numpy(b[k]).to(self.device) for k in keys)

    def _batch(self):
        b = self.sampler.sample(self.cfg.batch_pairs)
        pos, vel0, ref = self._dev(b, "pos", "vel0", "ref")
        return pos, vel0, int(b["observed"]), ref

    def _update(self, loss: torch.Tensor, params, opt) -> bool:
        """Backward, (average over the ranks,) clip, step; False (and no update) when the loss or the
        gradient is not finite (on any rank)."""
        opt.zero_grad(set_to_none=True)
        finite = bool(torch.isfinite(loss))
        if not finite and not self.dist.on:
            return False
        if finite:
            loss.backward()
        if self.dist.on and not devices.average_gradients(params, ok=finite):
            return False
        norm = torch.nn.utils.clip_grad_norm_(params, self.cfg.clip)
        if not torch.isfinite(norm):
            opt.zero_grad(set_to_none=True)
            return False
        opt.step()
        return True

    def d_step(self, pos: torch.Tensor, vel0: torch.Tensor, k: int, ref: torch.Tensor | None = None) -> dict | None:
        """One discriminator update on a real batch; None when skipped (non-finite). ``ref``: each row's
        window frame 0 before augmentation (the semantic state's reference pose; default frame 0)."""
        with torch.no_grad():
            fake = self.gen(pos[:, :k], vel0, pos.shape[1] - k, ref=ref)
            real_state, real_v0 = self.gen.encode_window(pos, vel0, ref)
        loss, parts = losses.discriminator_loss(self.ds, losses.features(real_state, real_v0),
                                                losses.features(fake["state"], fake["state_vel0"]), k, self.lc)
        return parts if self._update(loss, list(self.ds.parameters()), self.opt_d) else None

    def g_step(self, pos: torch.Tensor, vel0: torch.Tensor, k: int, ref: torch.Tensor | None = None) -> dict | None:
        """One generator update on a real batch; None when skipped (non-finite)."""
        if self.ds is not None:
            self.ds.requires_grad_(False)
        try:
            out = self.gen(pos[:, :k], vel0, pos.shape[1] - k, ref=ref)
            loss, parts = losses.generator_loss(out, pos, vel0, k, self.ds, self.lc)
            ok = self._update(loss, list(self.gen.parameters()), self.opt_g)
        finally:
            if self.ds is not None:
                self.ds.requires_grad_(True)
        return parts if ok else None

    def step(self, batches=None) -> dict:
        """One iteration (D step then G step, different batches). ``batches``: optional list of
        ``(pos, vel0, K)`` to use instead of sampling (one per step; tests inject bad data this way).
        Returns the loss parts plus ``skipped_d`` / ``skipped_g`` (0 or 1) and ``reloaded``."""
        if self.cohorts is not None and batches is None:
            return self.step_persistent()
        batches = list(batches) if batches is not None else None
        nxt = (lambda: batches.pop(0)) if batches else self._batch
        parts: dict = {"skipped_d": 0, "skipped_g": 0, "reloaded": 0}
        steps = [("d", self.d_step)] * (self.cfg.d_steps if self.ds is not None else 0) + [("g", self.g_step)]
        bad = False
        for net, step in steps:                                       # in order: the D steps, then G
            res = step(*nxt())
            if res is None:
                self._skip(net, parts)
                bad = True
            else:
                parts.update(res)
                if net == "g" and self.ema is not None:
                    self.ema.update(self.gen)
        self.iter += 1
        self.bad_streak = self.bad_streak + 1 if bad else 0
        if self.bad_streak >= self.cfg.nan_patience:
            self.recover()
            parts["reloaded"] = 1
        return parts

    def _aug(self, states: torch.Tensor, v0: torch.Tensor):
        if self.augmenter is None:
            return states, v0
        return self.augmenter(states, v0, self.aug_gen)

    def step_persistent(self) -> dict:
        """One long-horizon iteration (training.horizon): a cohort of persistent streams advances a window
        with gradients and G is updated against every D (the window Ds on it, the slow D on its last 8 s);
        then the Ds are updated on lagged real windows against that window (detached). The objectives:
        ``losses.stream_generator_loss`` and ``losses.stream_discriminator_loss``."""
        parts: dict = {"skipped_d": 0, "skipped_g": 0, "reloaded": 0}
        bad = False
        ds = self.ds
        warm = self.iter < self.cfg.d_warmup           # the Ds catch up with a generator loaded from weights
        ds.requires_grad_(False)
        try:
            with torch.no_grad() if warm else contextlib.nullcontext():
                fake = self.cohorts.advance()
            fs, fv = self._aug(fake["state"], fake["state_vel0"])
            sl = self._aug(fake["slow"], fake["state_vel0"])[0] if fake["slow"] is not None else None
            adv, gparts = losses.stream_generator_loss(
                ds, fs, fv, sl, fake["excess"], self.lc, self.hc.slow_stride, self.cfg.w_slow, self.hc.w_bound,
                self.moments, self.cfg.w_moments, (fake["state"], fake["slow"]))
            parts.update(gparts)
            parts["engaged"] = fake["engaged"]
            parts["age_s"] = fake["age"] / data.FPS
            parts["d_warmup"] = int(warm)
            ok = True if warm else self._update(adv, list(self.gen.parameters()), self.opt_g)
        finally:
            ds.requires_grad_(True)
        if ok and not warm and self.ema is not None:
            self.ema.update(self.gen)
        if not ok:
            self._skip("g", parts)
            bad = True
        self.ages.append(fake["age"])
        # D: lagged real windows vs the window just generated (detached)
        b = self.real_sampler.sample(self.cfg.batch_pairs)
        with torch.no_grad():
            rs_plain, rv = horizon.real_centred(self.gen, b)
            rs, rv = self._aug(rs_plain, rv)
            fs, fv = self._aug(fake["state"].detach(), fake["state_vel0"].detach())
        ss_plain = ss = fsl = None
        if fake["slow"] is not None:
            bs = self.slow_sampler.sample(self.cfg.batch_pairs)
            with torch.no_grad():
                ss_plain, sv = horizon.real_centred(self.gen, bs)
                ss, _ = self._aug(ss_plain, sv)
                fsl, _ = self._aug(fake["slow"].detach(), fake["state_vel0"].detach())
        self.d_count += 1
        r1_due = self.hc.r1 and self.d_count % self.hc.r1_every == 0
        loss, dparts = losses.stream_discriminator_loss(ds, rs, rv, fs, fv, ss, fsl, self.lc, self.hc.slow_stride,
                                                        self.hc.r1 * self.hc.r1_every if r1_due else 0.0)
        if self.moments is not None:
            self.moments.update(rs_plain, ss_plain)
        if self._update(loss, list(ds.parameters()), self.opt_d):
            parts.update(dparts)
        else:
            self._skip("d", parts)
            bad = True
        self.iter += 1
        self.bad_streak = self.bad_streak + 1 if bad else 0
        if self.bad_streak >= self.cfg.nan_patience:
            self.recover()
            parts["reloaded"] = 1
        return parts

    def _skip(self, net: str, parts: dict) -> None:
        self.skipped[net] += 1
        parts[f"skipped_{net}"] = 1
        self._log({"type": "nan", "iter": self.iter + 1, "action": "skip", "net": net,
                   "skipped_d": self.skipped["d"], "skipped_g": self.skipped["g"]})

    def recover(self) -> None:
        """Reload the last good state and halve both learning rates (NaN survival)."""
        keep = (self.iter, dict(self.skipped), self.best_score, self.best_iter)
        self.load_state_dict(self._good, rng=False)
        self.iter, self.skipped, self.best_score, self.best_iter = keep
        self.lr_scale *= 0.5
        self._apply_lr()
        self.reloads += 1
        self.bad_streak = 0
        self._log({"type": "nan", "iter": self.iter, "action": "reload", "lr_scale": self.lr_scale,
                   "skipped_d": self.skipped["d"], "skipped_g": self.skipped["g"]})

    # ---------------------------------------------------------------- validation, logs, plots
    def validate(self) -> dict:
        if self.validator is None:
            self.ages = []
            return {}
        m = self.validator(self.ema.model if self.ema is not None else self.gen)
        m["fd_floor"] = self.validator.fd_floor
        if self.ages:
            m.update(horizon.age_histogram(self.ages))
            self.ages = []
        return m

    def _log(self, rec: dict) -> None:
        if not self.dist.main:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        with open(self.out / "log.jsonl", "a") as f:
            f.write(json.dumps(_jsonable(rec)) + "\n")

    def checkpoint(self, val: dict | None) -> None:
        """Save ``last.pt`` (and ``best.pt`` when ``val`` improves the best score), log and plot. Every rank
        calls it at the same iterations (the RNG states are gathered); rank 0 writes."""
        self._ckpt_iter = self.iter
        if self.dist.on:
            self._rng_ranks = devices.gather(self._rng())
            if not self.dist.main:
                self.save(self.out / "last.pt")
                return
        if val:
            improved = val["score"] < self.best_score
            if improved and self.finite():
                self.best_score, self.best_iter = val["score"], self.iter
            self._log({"type": "val", "iter": self.iter, **val, "best_score": self.best_score,
                       "best_iter": self.best_iter})
            if improved and self.best_iter == self.iter:
                self.save(self.out / "best.pt")
            self.snapshot()
        if not self.save(self.out / "last.pt"):
            self._log({"type": "nan", "iter": self.iter, "action": "checkpoint refused (non-finite weights)"})
        plot_log(self.out)

    def snapshot(self) -> Path | None:
        """``OUT/snapshots/itNNNNNN.pt``: the generator (and its EMA) at this validation, without optimisers
        or Ds (about 2 MB for the cpu preset), so checkpoints can be chosen afterwards by slower scores
        (``python -m training.select``); ``training.export`` and ``training.ship --checkpoint`` read it."""
        if not self.dist.main or not self.finite():
            return None
        ck = {k: v for k, v in self.state_dict().items() if k not in ("opt", "d", "rng", "rng_ranks")}
        path = self.out / "snapshots" / f"it{self.iter:06d}.pt"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save(ck if self.device.type == "cpu" else _to_cpu(ck), tmp)
        os.replace(tmp, path)
        return path

    def write_config(self) -> None:
        if not self.dist.main:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        cfg = {"train": asdict(self.cfg), "gen_config": self.gen_cfg.to_meta(),
               "d_config": asdict(d_config(self.cfg)) if self.ds else None,
               "loss_config": asdict(self.lc), "data_dir": data.describe_data(self.cfg.data_dir),
               "train_pieces": len(self.sampler.pieces),
               "gen_params": generators.count_params(self.gen),
               "d_params": generators.count_params(self.ds) if self.ds else 0,
               "torch": torch.__version__, "val_note": self.val_note, "device": str(self.device),
               "init_from": self.init_note,
               "world_size": self.dist.world}
        (self.out / "config.json").write_text(json.dumps(_jsonable(cfg), indent=1) + "\n")

    # ---------------------------------------------------------------- the loop
    def run(self) -> dict:
        """Train until ``max_iters`` or the wall-clock budget; save, plot, export. Returns a summary."""
        cfg = self.cfg
        self.write_config()
        t_start = time.monotonic()
        budget = cfg.minutes * 60.0
        minutes0 = self.minutes_total
        self._log({"type": "start", "iter": self.iter, "time": time.time(), "resume": cfg.resume,
                   "gen_params": generators.count_params(self.gen), "io": self.gen.io_meta(),
                   "device": str(self.device), "world_size": self.dist.world,
                   **({"init_from": self.init_note} if self.init_note else {})})
        if self.validator is not None and self.iter == 0:
            self._log({"type": "val_floor", "iter": 0, "fd_floor": self.validator.fd_floor,
                       "note": self.val_note})
        from tqdm import tqdm

        total = cfg.max_iters if cfg.max_iters else None
        bar = tqdm(total=total, initial=self.iter, disable=not (cfg.progress and self.dist.main), dynamic_ncols=True,
                   desc=f"{cfg.kind} {cfg.variant}", unit="it")
        acc: dict[str, list[float]] = {}
        t_log, c_log = time.monotonic(), time.process_time()
        n_log = 0
        last_val: dict = {}
        stop = "budget"
        try:
            while True:
                if cfg.max_iters and self.iter >= cfg.max_iters:
                    stop = "max_iters"
                    break
                over = time.monotonic() - t_start > budget
                if self.dist.on:                 # the ranks stop together (rank 0's clock may run ahead)
                    over = devices.any_rank(over, self.device)
                if over:
                    break
                parts = self.step()
                n_log += 1
                for k, v in parts.items():
                    if isinstance(v, (int, float)) and math.isfinite(v):
                        acc.setdefault(k, []).append(float(v))
                self.minutes_total = minutes0 + (time.monotonic() - t_start) / 60.0
                if self.iter % cfg.log_every == 0:
                    now, cpu = time.monotonic(), time.process_time()
                    rec = {k: float(np.mean(v)) for k, v in acc.items()}
                    rec.update({"type": "train", "iter": self.iter, "sec_per_iter": (now - t_log) / n_log,
                                "cpu_per_iter": (cpu - c_log) / n_log,
                                "minutes": self.minutes_total, "lr_g": cfg.lr_g * self.lr_scale,
                                "lr_d": cfg.lr_d * self.lr_scale, "skipped_total_d": self.skipped["d"],
                                "skipped_total_g": self.skipped["g"]})
                    self._log(rec)
                    acc, t_log, c_log, n_log = {}, now, cpu, 0
                if self.iter % cfg.val_every == 0:
                    last_val = self.validate()
                    self.checkpoint(last_val)
                post = {k: f"{parts[k]:.3g}" for k in ("d", "g", "adv", "mse") if k in parts}
                post["skip"] = self.skipped["d"] + self.skipped["g"]
                if last_val:
                    post["val"] = f"{last_val['score']:.3g}"
                    post["spd"] = f"{last_val['speed_ratio']:.2f}"
                bar.set_postfix(post, refresh=False)
                bar.update(1)
        except KeyboardInterrupt:
            stop = "interrupted"
        finally:
            bar.close()
        self.minutes_total = minutes0 + (time.monotonic() - t_start) / 60.0
        if self._ckpt_iter != self.iter:
            last_val = self.validate()
            self.checkpoint(last_val)
        summary = {"type": "end", "iter": self.iter, "stop": stop, "minutes": self.minutes_total,
                   "best_score": self.best_score, "best_iter": self.best_iter, "skipped": self.skipped,
                   "reloads": self.reloads, **{f"final_{k}": v for k, v in last_val.items()}}
        if self.dist.on:
            summary.update(world_size=self.dist.world,
                           rank_weight_spread=devices.weight_spread(self.gen, self.ds))
            if not self.dist.main:
                return summary
        if cfg.export:
            summary["export"] = self.export(cfg.export, "f16" if cfg.f16 else "f32")
        self._log(summary)
        plot_log(self.out)
        return summary

    def export(self, path: str, dtype: str = "f32") -> str:
        """Export ``best.pt`` (else ``last.pt``) with ``training.export``; returns the checkpoint used."""
        from training import export

        src = self.out / "best.pt"
        if not src.is_file():
            src = self.out / "last.pt"
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        export.export_checkpoint(src, path, dtype=dtype)
        return src.name


def _to_cpu(obj):
    """A checkpoint dict with every tensor on the CPU (so a GPU run's files load anywhere)."""
    if isinstance(obj, torch.Tensor):
        return obj.cpu()
    if isinstance(obj, dict):
        return {k: _to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_cpu(v) for v in obj)
    return obj


def _py_state():
    v, state, g = random.getstate()
    return [v, list(state), g]


def _py_unstate(s):
    return (s[0], tuple(s[1]), s[2])


# --------------------------------------------------------------------------------------------------
# plots
# --------------------------------------------------------------------------------------------------
def read_log(out: str | os.PathLike) -> list[dict]:
    """The records of ``OUT/log.jsonl`` (a torn last line is ignored)."""
    p = Path(out) / "log.jsonl"
    recs = []
    if p.is_file():
        for line in p.read_text().splitlines():
            try:
                recs.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return recs


def plot_log(out: str | os.PathLike) -> list[Path]:
    """Write ``losses.png`` (train records) and ``metrics.png`` (val records) of a run folder."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    recs = read_log(out)
    written = []
    tr = [r for r in recs if r.get("type") == "train"]
    panels = [("discriminator", ["d", "d_frame", "d_window", "d_joint"], False),
              ("generator", ["g", "adv", "g_frame", "g_window", "g_joint"], False),
              ("reconstruction", ["mse", "recon"], True),
              ("D scores (real / fake)", ["real_frame", "fake_frame", "real_window", "fake_window",
                                          "real_joint", "fake_joint"], False)]
    panels = [p for p in panels if any(k in r for r in tr for k in p[1])]
    if tr and panels:
        fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.6 * len(panels)), sharex=True, squeeze=False)
        for ax, (title, keys, log) in zip(axes[:, 0], panels):
            for k in keys:
                pts = [(r["iter"], r[k]) for r in tr if isinstance(r.get(k), (int, float))]
                if pts and (not log or all(v > 0 for _, v in pts)):
                    ax.plot(*zip(*pts), label=k, lw=1)
            if log and ax.lines:
                ax.set_yscale("log")
            ax.set_title(title, fontsize=9)
            if ax.lines:
                ax.legend(fontsize=7, ncol=3)
            ax.grid(alpha=0.3)
        axes[-1, 0].set_xlabel("iteration")
        fig.tight_layout()
        fig.savefig(out / "losses.png", dpi=90)
        plt.close(fig)
        written.append(out / "losses.png")
    va = [r for r in recs if r.get("type") == "val"]
    if va:
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        it = [r["iter"] for r in va]

        def series(k):
            return [r[k] if isinstance(r.get(k), (int, float)) and r[k] < 1e300 else np.nan for r in va]

        axes[0].plot(it, series("score"), "o-", ms=3, label="score = fd + |ln speed_ratio|")
        axes[1].plot(it, series("fd"), "o-", ms=3, label="fd")
        floor = va[-1].get("fd_floor")
        if isinstance(floor, (int, float)):
            axes[1].axhline(floor, color="gray", ls="--", lw=1, label="real-vs-real floor")
        axes[2].plot(it, series("speed_ratio"), "o-", ms=3, label="speed_ratio")
        axes[2].axhline(1.0, color="gray", ls="--", lw=1, label="ideal")
        for ax, k in zip(axes, ("score", "fd", "speed_ratio")):
            vals = [v for v in series(k) if np.isfinite(v)]
            if vals and min(vals) > 0:
                ax.set_yscale("log")
            ax.legend(fontsize=7)
            ax.grid(alpha=0.3, which="both")
        axes[2].set_xlabel("iteration")
        fig.tight_layout()
        fig.savefig(out / "metrics.png", dpi=90)
        plt.close(fig)
        written.append(out / "metrics.png")
    return written


# --------------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, args.threads)))
    # The discriminators' nn.LSTM is ~20% faster on 1 CPU thread through PyTorch's native kernels than
    # through oneDNN (measured: D fwd+bwd 0.9 s vs 1.15 s at the cpu preset, 32 pairs). Process-wide,
    # so only the CLI sets it; results stay deterministic for a given setting.
    if not args.mkldnn:
        torch.backends.mkldnn.enabled = False
    try:
        cfg = config_from_args(args)
        trainer = Trainer(cfg)
        if cfg.resume:
            trainer.load_state_dict(load_checkpoint(Path(cfg.out) / "last.pt"))
        summary = trainer.run()
    except (TrainError, data.DataError, model_config.ModelConfigError, losses.LossConfigError, devices.DeviceError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # export errors and friends, with the module's own message
        from training import export

        if isinstance(e, export.ExportError):
            print(f"error: {e}", file=sys.stderr)
            return 2
        raise
    finally:
        devices.shutdown()
    if not trainer.dist.main:
        return 0
    fmt = {k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in summary.items() if k != "type"}
    print("done: " + ", ".join(f"{k}={v}" for k, v in fmt.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
