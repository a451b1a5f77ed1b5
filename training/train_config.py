"""The settings of a training run (``training.train``): :class:`TrainConfig` (every flag, checked), the
generator, discriminator and loss configurations it implies, its command line (:func:`build_parser`,
:func:`config_from_args`: ``--resume`` takes the run-defining settings from the checkpoint) and
:func:`load_checkpoint`.
"""
from __future__ import annotations

import argparse
import math
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from training import data, devices, discriminators, losses, model_config
from training import state as state_mod

KINDS = model_config.KINDS
PRESETS = ("cpu", "paper", "tiny")
MODEL_KEYS = ("kind", "variant", "ablation", "preset", "horizon", "seed", "data", "basis", "state", "modes",
              "latent", "latent_hold", "mode_origin", "activity", "leak_scale_s")
"""Settings that define a run: fixed at the start, taken from the checkpoint on resume."""
RECIPE_KEYS = ("leak_s", "streams", "stream_mean_s", "slow_d", "augment_d", "ema", "r1", "val_long_s", "w_bound",
               "d_jitter", "w_moments", "d_warmup", "init_fresh_d", "slow", "slow_gain", "w_slow", "slow_d_people")
"""Settings a resume keeps from the checkpoint unless the flag is given (``leak_s`` is model-defining)."""


class TrainError(ValueError):
    """A training setting or file that cannot work; the message names the fix."""


# --------------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------------
@dataclass
class TrainConfig:
    """Every setting of a run (the CLI flags; see ``build_parser`` for their help)."""

    kind: str = "suhmo-rnn"
    variant: str = "gan"
    ablation: str = "none"
    preset: str = "cpu"
    data: str = ""                   # "" = the default data: ../shared/data + ../shared/data-long (data.data_folders)
    seed: int = 0
    minutes: float = 25.0
    max_iters: int = 0               # 0 = no limit (the wall-clock budget stops the run)
    batch_pairs: int = 32
    horizon: int = 40
    observed_max: int = 5            # observed frames K uniform in 1..observed_max per batch
    lr_g: float = 1e-4
    lr_d: float = 1e-4
    clip: float = 1.0
    head_gain: float = 0.0        # initial gain of the LayerNorm before G's head (quiet_head); 0 = auto
    standardise: bool = True      # data-derived input/output standardisation of G and feature standardisation of D
    d_steps: int = 1              # discriminator updates per generator update
    basis: int = 32               # landmark state: G head in a motion basis of this many principal velocity directions (0 = off)
    state: str = "semantic"       # generator state: semantic (pose + K modes, SPEC 9) or landmarks (136 coordinates)
    modes: int = state_mod.DEFAULT_MODES   # semantic: expression modes K
    face_model: str = ""          # semantic: a face model file (training.state fit); "" = fit on this run's train split
    streams: int = 0              # long horizon: persistent stream cohorts (0 = classic roll-outs from real windows)
    stream_mean_s: float = 60.0   # long horizon: mean stream age at restart (s)
    slow_d: bool = True           # long horizon: the slow window D (8 s at 5 fps)
    augment_d: bool = True        # long horizon: mirror + similarity jitter of real and fake windows before the Ds
    ema: float = 0.0              # EMA decay of G's weights (0 = off); validated, checkpointed and exported
    r1: float = 0.0               # R1 penalty weight on real windows (lazy, every 8 D steps; 0 = off)
    val_long_s: float = 0.0       # validation also scores the windows this many seconds into the roll-out
    leak_s: float = 0.0           # semantic velocity head: mean-reversion time constant (s) towards the start; 0 = none
    w_bound: float = 1.0          # long horizon: weight of the loss on the squared excess beyond the bound knees
    latent: int = 0               # semantic state: latent noise channels at head speed (SPEC 9.7; 0 = none)
    latent_hold: int = 20         # frames between the latent's knots
    mode_origin: float = 0.0      # semantic: G reads the modes from this share of the row's start (SPEC 9.5)
    activity: str = ""            # semantic: activity envelope "BETWEEN,WITHIN,TAU" in the loop (SPEC 9.9); "" = none
    leak_scale_s: float = 0.0     # semantic velocity head: the log-scale's own mean-reversion time constant (s); 0 = leak_s's
    d_jitter: float = 1.0         # long horizon: scale of the similarity jitter of the D inputs (0 = mirror only)
    init_from: str = ""           # start from this checkpoint's networks (G, EMA, Ds; new latent inputs at 0)
    w_moments: float = 0.0        # long horizon: weight of the G loss matching real speed and spread per state dim
    d_warmup: int = 0             # long horizon: first iterations that train the Ds alone (G frozen; for --init-from weights)
    init_optim: bool = False      # --init-from a checkpoint: also take its Adam states (G and D) when they fit
    init_fresh_d: bool = False    # --init-from a checkpoint: take only G (and its EMA, Adam state); the Ds start fresh
    slow: str = ""                # semantic: a slow layer file (training.slow fit; SPEC 9.8) added before the bound; "" = none
    slow_gain: float = -1.0       # the slow layer's amplitude (< 0 = the file's)
    w_slow: float = 1.0           # long horizon: weight of the slow D's term in G's loss
    slow_d_people: bool = False   # long horizon: the slow D's real windows drawn with every person weighing the same
    threads: int = 1
    device: str = "cpu"           # auto | cpu | cuda (training.devices); the CLI's default is auto
    out: str = ""
    resume: bool = False
    val_every: int = 250
    val_n: int = 256
    val_frames: int = 80
    log_every: int = 10
    nan_patience: int = 10
    export: str = ""
    f16: bool = False
    d_exhaustive: bool = False
    progress: bool = True

    def __post_init__(self):
        if self.kind not in KINDS:
            raise TrainError(f"unknown --kind {self.kind!r}: use one of {', '.join(KINDS)}")
        if self.preset not in PRESETS:
            raise TrainError(f"unknown --preset {self.preset!r}: use one of {', '.join(PRESETS)}")
        try:
            lc = losses.LossConfig(variant=self.variant, ablation=self.ablation)
        except losses.LossConfigError as e:
            raise TrainError(str(e)) from e
        self.ablation = losses.ablation_string(lc.ablation)
        ints = {"batch_pairs": (1, 4096), "horizon": (1, 1000), "observed_max": (1, 50),
                "threads": (1, 256), "val_every": (1, 10**9), "val_n": (4, 100000),
                "val_frames": (2, 100000), "log_every": (1, 10**9), "nan_patience": (1, 10**6),
                "max_iters": (0, 10**9), "d_steps": (1, 100), "basis": (0, 136), "streams": (0, 64)}
        for name, (lo, hi) in ints.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise TrainError(f"--{name.replace('_', '-')} must be an integer in {lo}..{hi}, got {v!r}")
        for name in ("lr_g", "lr_d", "clip"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= 1e3):
                raise TrainError(f"--{name.replace('_', '-')} must be a positive finite number, got {v!r}")
        if not (isinstance(self.minutes, (int, float)) and math.isfinite(self.minutes) and self.minutes > 0):
            raise TrainError(f"--minutes must be a positive number, got {self.minutes!r}")
        if self.state not in state_mod.STATE_KINDS:
            raise TrainError(f"unknown --state {self.state!r}: use one of {', '.join(state_mod.STATE_KINDS)}")
        if isinstance(self.modes, bool) or not isinstance(self.modes, int) or not 1 <= self.modes <= 100:
            raise TrainError(f"--modes must be an integer in 1..100, got {self.modes!r}")
        if self.face_model and not Path(self.face_model).is_file():
            raise TrainError(f"--face-model {self.face_model} not found: run python -m training.state fit, "
                             "or drop the flag to fit on the run's train split")
        if self.streams and (self.state != "semantic" or self.variant == "l2"):
            raise TrainError("--streams (persistent long-horizon streams) needs --state semantic and an "
                             "adversarial variant (gan or delta): the L2 loss needs a real continuation")
        if not (0.0 <= self.ema < 1.0) or not (0.0 <= self.r1 <= 1e3) or not (0.0 <= self.val_long_s <= 3600):
            raise TrainError(f"need 0 <= --ema < 1, 0 <= --r1 <= 1000 and 0 <= --val-long-s <= 3600, got "
                             f"{self.ema}, {self.r1}, {self.val_long_s}")
        if not (0.0 <= self.leak_s <= 600) or (self.leak_s and (self.state != "semantic" or self.variant == "delta")):
            raise TrainError(f"--leak-s must be in 0..600 s and needs --state semantic with a velocity head "
                             f"(gan or l2), got {self.leak_s}")
        ls = self.leak_scale_s
        if isinstance(ls, bool) or not isinstance(ls, (int, float)) or not 0.0 <= float(ls) <= 600 or (
                ls and (self.state != "semantic" or self.variant == "delta")):
            raise TrainError(f"--leak-scale-s must be in 0..600 s and needs --state semantic with a velocity head "
                             f"(gan or l2), got {ls!r}")
        if not (0.0 <= self.w_bound <= 1e4):
            raise TrainError(f"--w-bound must be in 0..10000, got {self.w_bound}")
        if isinstance(self.latent, bool) or not isinstance(self.latent, int) or not 0 <= self.latent <= 64 \
                or isinstance(self.latent_hold, bool) or not isinstance(self.latent_hold, int) \
                or not 1 <= self.latent_hold <= 1000:
            raise TrainError(f"--latent must be an integer in 0..64 and --latent-hold in 1..1000, got "
                             f"{self.latent!r}, {self.latent_hold!r}")
        if self.latent and self.state != "semantic":
            raise TrainError("--latent (noise at head speed) needs --state semantic")
        if isinstance(self.mode_origin, bool) or not isinstance(self.mode_origin, (int, float)) \
                or not 0.0 <= float(self.mode_origin) <= 1.0 or (self.mode_origin and self.state != "semantic"):
            raise TrainError(f"--mode-origin must be a number in [0, 1] and needs --state semantic, got "
                             f"{self.mode_origin!r}")
        if self.activity:
            if self.state != "semantic":
                raise TrainError("--activity (the activity envelope, SPEC 9.9) needs --state semantic")
            try:
                model_config.GenConfig(state="semantic", modes=max(self.modes, 1), **activity_keys(self.activity))
            except model_config.ModelConfigError as e:
                raise TrainError(f"--activity {self.activity}: {e}") from e
        if not (0.0 <= self.w_moments <= 1e4) or (self.w_moments and not self.streams):
            raise TrainError(f"--w-moments must be in 0..10000 and needs --streams (the long-horizon path), got "
                             f"{self.w_moments}")
        if not (0.0 <= self.d_jitter <= 10.0):
            raise TrainError(f"--d-jitter must be in 0..10 (a scale of the default jitter), got {self.d_jitter}")
        if self.slow and not Path(self.slow).is_file():
            raise TrainError(f"--slow {self.slow} not found: run python -m training.slow fit (writes "
                             "assets/state/slow_layer.safetensors)")
        if self.slow and self.state != "semantic":
            raise TrainError("--slow needs the semantic state (--state semantic)")
        if self.slow_gain > 4.0:
            raise TrainError(f"--slow-gain must be at most 4 (or < 0 for the file's), got {self.slow_gain}")
        if self.init_from and not Path(self.init_from).is_file():
            raise TrainError(f"--init-from {self.init_from} not found: pass a run's last.pt or best.pt, or a "
                             "shipped weights file (assets/models/NAME.safetensors)")
        if not (0 <= self.d_warmup <= 100_000) or (self.d_warmup and not self.streams):
            raise TrainError(f"--d-warmup must be in 0..100000 and needs --streams (the long-horizon path), got "
                             f"{self.d_warmup}")
        if not (1.0 <= self.stream_mean_s <= 3600):
            raise TrainError(f"--stream-mean-s must be in 1..3600 seconds, got {self.stream_mean_s}")
        if self.state == "semantic" and not self.standardise:
            raise TrainError("the semantic state needs the data statistics of standardisation: drop "
                             "--no-standardise or use --state landmarks")
        if self.basis and not self.standardise and self.state == "landmarks":
            raise TrainError("--basis needs the data statistics of standardisation: drop --no-standardise "
                             "or pass --basis 0")
        if not self.out:
            self.out = str(data.ROOT / "runs" / f"{self.kind}-{self.variant}-{self.ablation}-{self.preset}-s{self.seed}")
        if self.export and not self.export.endswith(".safetensors"):
            raise TrainError(f"--export {self.export!r} must name a .safetensors file")
        if self.device not in devices.DEVICES:
            raise TrainError(f"unknown --device {self.device!r}: use one of {', '.join(devices.DEVICES)}")

    @property
    def loss_config(self) -> losses.LossConfig:
        return losses.LossConfig(variant=self.variant, ablation=self.ablation)

    @property
    def data_dir(self) -> Path | None:
        """The data setting for ``data.load_pieces`` (None = the default folders, both shared ones)."""
        return Path(self.data) if self.data and os.pathsep not in self.data else (self.data or None)


def gen_config(cfg: TrainConfig) -> model_config.GenConfig:
    """The generator of a run: the ``kind``/``preset`` sizes, ``variant``, pair mixing per ablation."""
    semantic = cfg.state == "semantic"
    return model_config.GenConfig.preset(cfg.kind, cfg.preset, variant=cfg.variant,
                                   pair_mixing=cfg.loss_config.pair_mixing, basis=0 if semantic else cfg.basis,
                                   state=cfg.state, modes=cfg.modes if semantic else 0,
                                   leak=math.exp(-1.0 / (cfg.leak_s * data.FPS)) if cfg.leak_s else 1.0,
                                   leak_scale=(math.exp(-1.0 / (cfg.leak_scale_s * data.FPS))
                                               if cfg.leak_scale_s and semantic else None),
                                   latent=cfg.latent if semantic else 0, latent_hold=cfg.latent_hold,
                                   mode_origin=cfg.mode_origin if semantic else 0.0,
                                   **(activity_keys(cfg.activity) if semantic else {}))


def activity_keys(text: str) -> dict:
    """``"B,W,TAU"`` (``--activity``) -> the GenConfig keys of the activity envelope (SPEC 9.9); "" -> {}."""
    if not text:
        return {}
    try:
        b, w, tau = (float(x) for x in str(text).split(","))
    except ValueError as e:
        raise TrainError(f"--activity must be BETWEEN,WITHIN,TAU (three numbers, e.g. 0.6,0.8,1), got {text!r}") from e
    return {"activity_between": b, "activity_within": w, "activity_tau": tau}


def d_config(cfg: TrainConfig) -> discriminators.DConfig:
    """The discriminators of a run: the ``preset`` sizes, single scale for ``no-window-d``."""
    return discriminators.DConfig.preset(cfg.preset, single_scale=cfg.loss_config.single_scale,
                                 exhaustive=cfg.d_exhaustive, width=gen_config(cfg).width)


def build_discriminators(cfg: TrainConfig) -> losses.Discriminators | None:
    """Frame D, marginal window D and (unless ``no-joint-d``) joint window D; None for ``l2``."""
    lc = cfg.loss_config
    if not lc.adversarial:
        return None
    dc = d_config(cfg)
    return losses.Discriminators(discriminators.FrameD(dc), discriminators.WindowD(dc),
                                 discriminators.JointWindowD(dc) if lc.joint else None)


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)`` except for flags whose default is resolved later (None) or empty."""

    def _get_help_string(self, action):
        if action.default in (None, "", False) or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m training.train",
                                 description="Train a SUHMo generator (or a baseline / ablation) on the CPU, or on CUDA "
                                             "when PyTorch sees a GPU (--device; torchrun for several processes).",
                                 formatter_class=_Help)
    d = TrainConfig.__dataclass_fields__
    ap.add_argument("--kind", choices=KINDS, default=None,
                    help=f"generator kind (default {d['kind'].default}; on --resume: the checkpoint's)")
    ap.add_argument("--variant", choices=losses.VARIANTS, default=None,
                    help="gan = SUHMo (adversarial + 0.01 MSE + 0.001 recon), l2 = L2-only baseline, "
                         "delta = Delta-based baseline (default gan)")
    ap.add_argument("--ablation", default=None,
                    help="none or a comma list of " + ", ".join(losses.ABLATIONS) + " (default none)")
    ap.add_argument("--preset", choices=PRESETS, default=None,
                    help="model sizes (generator and discriminators): cpu, paper or tiny (default cpu)")
    ap.add_argument("--data", default=None,
                    help=f"data folder: clips.tsv + landmarks/ or any folder of landmark npz "
                         f"(default {data.DEFAULT_DATA_DIR} + {data.DEFAULT_LONG_DIR}; several folders joined "
                         f"with '{os.pathsep}')")
    ap.add_argument("--seed", type=int, default=None, help="seed of every random stream (default 0)")
    ap.add_argument("--minutes", type=float, default=d["minutes"].default,
                    help="wall-clock budget of this invocation; stops cleanly, saves and exports")
    ap.add_argument("--max-iters", type=int, default=d["max_iters"].default,
                    help="stop at this total iteration count (0 = only the wall-clock budget)")
    ap.add_argument("--batch-pairs", type=int, default=d["batch_pairs"].default,
                    help="pairs per batch (rows = 2 x pairs)")
    ap.add_argument("--horizon", type=int, default=None, help="generated frames per training window (default 40)")
    ap.add_argument("--observed-max", type=int, default=d["observed_max"].default,
                    help="observed frames K are drawn uniformly in 1..this per batch")
    ap.add_argument("--lr-g", type=float, default=d["lr_g"].default, help="generator Adam learning rate")
    ap.add_argument("--lr-d", type=float, default=d["lr_d"].default, help="discriminator Adam learning rate")
    ap.add_argument("--clip", type=float, default=d["clip"].default, help="gradient-norm clip of each network")
    ap.add_argument("--head-gain", type=float, default=d["head_gain"].default,
                    help="initial weight of the LayerNorm that feeds the generator head (0 < gain <= 1, 0 = auto: "
                         "1 with standardisation, 0.005 with --no-standardise); see training.train.quiet_head")
    ap.add_argument("--no-standardise", action="store_true",
                    help="feed G and the Ds raw coordinates (no data statistics; see "
                         "training.train.standardise)")
    ap.add_argument("--basis", type=int, default=None,
                    help="the generator head emits this many coefficients of a motion basis (principal "
                         f"directions of real velocities; 0 = 136 free coordinates; default {d['basis'].default}); "
                         "folded at export")
    ap.add_argument("--state", choices=state_mod.STATE_KINDS, default=None,
                    help="generator state: semantic = head pose + K expression modes with a fixed identity "
                         "(docs/SPEC.md section 9), landmarks = 136 free coordinates (the paper; v1 files) "
                         f"(default {d['state'].default})")
    ap.add_argument("--modes", type=int, default=None,
                    help=f"semantic state: expression modes K (default {d['modes'].default}, reports/state)")
    ap.add_argument("--face-model", default=d["face_model"].default,
                    help="semantic state: face model file (python -m training.state fit); default: fit on "
                         "this run's train split")
    ap.add_argument("--streams", type=int, default=d["streams"].default,
                    help="long horizon: persistent stream cohorts carried across iterations (0 = the classic "
                         "40-frame roll-outs from real windows; training.horizon)")
    ap.add_argument("--stream-mean-s", type=float, default=d["stream_mean_s"].default,
                    help="long horizon: mean stream age (s) at which a cohort restarts (exponential, capped at 300)")
    ap.add_argument("--no-slow-d", action="store_true", help="long horizon: no slow window D (8 s at 5 fps)")
    ap.add_argument("--no-augment-d", action="store_true",
                    help="long horizon: no mirror/similarity augmentation of the D inputs")
    ap.add_argument("--ema", type=float, default=d["ema"].default,
                    help="EMA decay of G's weights (0 = off); the EMA generator is validated and exported")
    ap.add_argument("--w-bound", type=float, default=d["w_bound"].default,
                    help="long horizon: weight of the G loss on the squared excess beyond the bound knees")
    ap.add_argument("--r1", type=float, default=d["r1"].default, help="R1 penalty weight on real windows (0 = off)")
    ap.add_argument("--val-long-s", type=float, default=d["val_long_s"].default,
                    help="validation also scores the windows this many seconds into each roll-out (0 = off)")
    ap.add_argument("--leak-s", type=float, default=d["leak_s"].default,
                    help="semantic velocity head: mean-reverting integration S' = S_0 + r (S - S_0) + G with "
                         "r = exp(-1 / (LEAK_S * 25)) (0 = plain integration, the paper's)")
    ap.add_argument("--latent", type=int, default=None,
                    help="semantic state: L latent noise channels appended to G's step input, changing at head "
                         "speed (SPEC 9.7; default 0 = none, the paper's autonomous generator)")
    ap.add_argument("--latent-hold", type=int, default=None,
                    help="frames between the latent's knots (smoothstep between them; default 20 = 0.8 s)")
    ap.add_argument("--mode-origin", type=float, default=None,
                    help="semantic: the generator reads the expression modes from this share of each face's own "
                         "start coefficients (SPEC 9.5, in [0, 1]; default 0 = from the mean face); the weights "
                         "file keeps it, so the crate runs the model as trained")
    ap.add_argument("--activity", default=None,
                    help="semantic: the activity envelope BETWEEN,WITHIN,TAU in the loop (SPEC 9.9: log-sds of a "
                         "row's motion level between rows and in time, its time constant in s; default none); the "
                         "weights file keeps it")
    ap.add_argument("--leak-scale-s", type=float, default=None,
                    help="semantic velocity head: the log-scale coordinate's own mean-reversion time constant in s "
                         "(config key leak_scale, SPEC 9.5; default 0 = the --leak-s of every coordinate)")
    ap.add_argument("--w-moments", type=float, default=d["w_moments"].default,
                    help="long horizon: weight of a G loss matching the real speed, window spread and 8-s spread of "
                         "every state dimension (log-ratio squared; 0 = off)")
    ap.add_argument("--d-jitter", type=float, default=d["d_jitter"].default,
                    help="long horizon: scale of the similarity jitter of the D inputs (1 = dx, dy 0.02, "
                         "dlog-scale, droll 0.05; 0 = mirror only, so a constant pose offset stays visible)")
    ap.add_argument("--init-from", default=d["init_from"].default,
                    help="start from the networks of this checkpoint (G, its EMA, the Ds; optimisers and "
                         "counters fresh; latent input columns it lacks start at zero)")
    ap.add_argument("--init-fresh-d", action="store_true",
                    help="with --init-from a checkpoint: take only its generator (G, EMA and, with --init-optim, G's "
                         "Adam state); the discriminators start fresh (a shared generator warm-up for D ablations)")
    ap.add_argument("--d-warmup", type=int, default=d["d_warmup"].default,
                    help="long horizon: train the discriminators alone for this many first iterations (G frozen), "
                         "for a generator started from a weights file (--init-from X.safetensors)")
    ap.add_argument("--slow", default=d["slow"].default,
                    help="semantic: add this slow layer (python -m training.slow fit) to the state before the bound; "
                         "the discriminators judge the sum (SPEC 9.8)")
    ap.add_argument("--slow-gain", type=float, default=d["slow_gain"].default,
                    help="the slow layer's amplitude (default: the file's)")
    ap.add_argument("--w-slow", type=float, default=d["w_slow"].default,
                    help="long horizon: weight of the slow D in G's loss (default 1)")
    ap.add_argument("--slow-d-people", action="store_true",
                    help="long horizon: draw the slow D's real windows with every person weighing the same "
                         "(default: every window of every piece the same)")
    ap.add_argument("--init-optim", action="store_true",
                    help="with --init-from a checkpoint: also continue its Adam states (G, D) where they fit")
    ap.add_argument("--d-steps", type=int, default=d["d_steps"].default,
                    help="discriminator updates per generator update")
    ap.add_argument("--threads", type=int, default=d["threads"].default, help="torch.set_num_threads")
    ap.add_argument("--device", choices=devices.DEVICES, default="auto",
                    help="where the networks train: auto = cuda when PyTorch sees a GPU, else cpu; under torchrun "
                         "each process takes the GPU of its LOCAL_RANK (training.devices)")
    ap.add_argument("--out", default=None,
                    help="run folder (default runs/KIND-VARIANT-ABLATION-PRESET-sSEED)")
    ap.add_argument("--resume", action="store_true", help="continue OUT/last.pt")
    ap.add_argument("--val-every", type=int, default=d["val_every"].default,
                    help="validate and checkpoint every N iterations")
    ap.add_argument("--val-n", type=int, default=d["val_n"].default, help="validation windows")
    ap.add_argument("--val-frames", type=int, default=d["val_frames"].default,
                    help="frames generated after each validation reference")
    ap.add_argument("--log-every", type=int, default=d["log_every"].default,
                    help="write a log.jsonl train record every N iterations")
    ap.add_argument("--nan-patience", type=int, default=d["nan_patience"].default,
                    help="after N consecutive iterations with a skipped (non-finite) step, reload the last "
                         "good checkpoint and halve the learning rates")
    ap.add_argument("--export", default="", help="write the best checkpoint to this .safetensors at the end")
    ap.add_argument("--f16", action="store_true", help="export float16 tensors (default float32)")
    ap.add_argument("--d-exhaustive", action="store_true",
                    help="window D enumerates every width and start (authors' code) instead of sampling")
    ap.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    ap.add_argument("--mkldnn", action="store_true",
                    help="keep PyTorch's oneDNN kernels on (default off: the native LSTM is faster here)")
    return ap


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """TrainConfig from parsed flags; with ``--resume`` the run-defining settings come from the checkpoint."""
    given = {k: getattr(args, k) for k in MODEL_KEYS}
    if given["data"] is not None:
        given["data"] = str(given["data"])
    if given["ablation"] is not None:
        try:
            given["ablation"] = losses.ablation_string(losses.parse_ablation(given["ablation"]))
        except losses.LossConfigError as e:
            raise TrainError(str(e)) from e
    defaults = TrainConfig.__dataclass_fields__
    rest = dict(minutes=args.minutes, max_iters=args.max_iters, batch_pairs=args.batch_pairs,
                observed_max=args.observed_max, lr_g=args.lr_g, lr_d=args.lr_d, clip=args.clip, head_gain=args.head_gain,
                threads=args.threads, resume=args.resume, val_every=args.val_every, val_n=args.val_n,
                val_frames=args.val_frames, log_every=args.log_every, nan_patience=args.nan_patience,
                export=args.export, f16=args.f16, d_exhaustive=args.d_exhaustive,
                progress=not args.no_progress, standardise=not args.no_standardise, d_steps=args.d_steps,
                face_model=args.face_model, streams=args.streams, stream_mean_s=args.stream_mean_s,
                slow_d=not args.no_slow_d, augment_d=not args.no_augment_d, ema=args.ema, r1=args.r1,
                val_long_s=args.val_long_s, leak_s=args.leak_s, w_bound=args.w_bound, device=args.device,
                d_jitter=args.d_jitter, init_from=args.init_from, w_moments=args.w_moments,
                d_warmup=args.d_warmup, init_optim=args.init_optim, init_fresh_d=args.init_fresh_d, slow=args.slow,
                slow_gain=args.slow_gain, w_slow=args.w_slow, slow_d_people=args.slow_d_people)
    if args.resume:
        if not args.out:
            raise TrainError("--resume needs --out RUN_FOLDER (the folder holding last.pt)")
        ck = load_checkpoint(Path(args.out) / "last.pt")
        saved = ck.get("train_config", {})
        for k in MODEL_KEYS:
            if given[k] is not None and str(given[k]) != str(saved.get(k)):
                raise TrainError(f"--{k} {given[k]} contradicts the checkpoint ({saved.get(k)}): drop the flag "
                                 f"or start a new run in another --out")
            given[k] = saved.get(k, defaults[k].default)
        rest["val_n"], rest["val_frames"] = saved.get("val_n", args.val_n), saved.get("val_frames", args.val_frames)
        # the long-horizon recipe continues as it was unless a flag says otherwise (flags at their defaults
        # take the checkpoint's value)
        defaults_now = TrainConfig()
        for k in RECIPE_KEYS:
            if k in saved and rest[k] == getattr(defaults_now, k):
                rest[k] = saved[k]
    else:
        given = {k: (v if v is not None else defaults[k].default) for k, v in given.items()}
    return TrainConfig(out=args.out or "", **given, **rest)


def load_checkpoint(path: Path) -> dict:
    """A checkpoint written by :class:`Trainer` (``torch.load(weights_only=True)``)."""
    if not path.is_file():
        raise TrainError(f"no checkpoint at {path}: start without --resume or pass the run's --out")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise TrainError(f"cannot read {path} ({e}): it is not a training checkpoint; start a new run") from e
    if not isinstance(ck, dict) or "gen" not in ck or "train_config" not in ck:
        raise TrainError(f"{path} is not a checkpoint of training.train (no 'gen'/'train_config')")
    return ck
