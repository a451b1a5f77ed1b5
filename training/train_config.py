"""The settings of a training run (``training.train``): :class:`TrainConfig` (every flag, checked), the
generator, discriminator and loss configurations it implies, its command line (:func:`build_parser`,
:func:`config_from_args`: ``--resume`` takes the run-defining settings from the checkpoint) and
:func:`load_checkpoint`.
"""
from __future__ import annotations

import argparse
import math
import os
from dataclasses import dataclass, field, fields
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
MISSING_CLI = object()
"""Sentinel of :func:`_opt`: the flag defaults to the field's own default."""


def _opt(default, help: str, *, flag: str = "", choices=None, cli_default=MISSING_CLI):
    """A :class:`TrainConfig` field and its command-line flag (``--name-with-dashes`` unless ``flag`` says
    otherwise; a ``--no-...`` flag of a boolean that defaults to True stores False). ``cli_default`` is the
    flag's own default where it differs from the field's (``--device auto``); the settings of
    :data:`MODEL_KEYS` default to None on the command line, resolved from the checkpoint on ``--resume``."""
    meta = {"help": help, "flag": flag, "choices": choices, "cli_default": cli_default}
    return field(default=default, metadata=meta)


@dataclass
class TrainConfig:
    """Every setting of a run: its fields are the flags of ``python -m training.train`` (:func:`build_parser` is
    generated from them) and the keys of a recipe stage (``training/recipes/NAME.toml``)."""

    kind: str = _opt("suhmo-rnn", "generator kind", choices=KINDS)
    variant: str = _opt("gan", "gan = SUHMo (adversarial + 0.01 MSE + 0.001 recon), l2 = L2-only baseline, "
                               "delta = Delta-based baseline", choices=losses.VARIANTS)
    ablation: str = _opt("none", "none or a comma list of " + ", ".join(losses.ABLATIONS))
    preset: str = _opt("cpu", "model sizes (generator and discriminators): cpu, paper or tiny", choices=PRESETS)
    data: str = _opt("", f"data folder: clips.tsv + landmarks/ or any folder of landmark npz (\"\" = "
                         f"{data.DEFAULT_DATA_DIR} + {data.DEFAULT_LONG_DIR}; several folders joined with "
                         f"'{os.pathsep}')")
    seed: int = _opt(0, "seed of every random stream")
    minutes: float = _opt(25.0, "wall-clock budget of this invocation; stops cleanly, saves and exports")
    max_iters: int = _opt(0, "stop at this total iteration count (0 = only the wall-clock budget)")
    batch_pairs: int = _opt(32, "pairs per batch (rows = 2 x pairs)")
    horizon: int = _opt(40, "generated frames per training window")
    observed_max: int = _opt(5, "observed frames K are drawn uniformly in 1..this per batch")
    lr_g: float = _opt(1e-4, "generator Adam learning rate")
    lr_d: float = _opt(1e-4, "discriminator Adam learning rate")
    clip: float = _opt(1.0, "gradient-norm clip of each network")
    head_gain: float = _opt(0.0, "initial weight of the LayerNorm that feeds the generator head (0 < gain <= 1, "
                                 "0 = auto: 1 with standardisation, 0.005 with --no-standardise); see "
                                 "training.train.quiet_head")
    standardise: bool = _opt(True, "feed G and the Ds raw coordinates (no data statistics; see "
                                   "training.train.standardise)", flag="--no-standardise")
    d_steps: int = _opt(1, "discriminator updates per generator update")
    basis: int = _opt(32, "the generator head emits this many coefficients of a motion basis (principal directions "
                          "of real velocities; 0 = 136 free coordinates); folded at export")
    state: str = _opt("semantic", "generator state: semantic = head pose + K expression modes with a fixed identity "
                                  "(docs/SPEC.md section 9), landmarks = 136 free coordinates (the paper; v1 files)",
                      choices=state_mod.STATE_KINDS)
    modes: int = _opt(state_mod.DEFAULT_MODES, "semantic state: expression modes K (reports/state)")
    face_model: str = _opt("", "semantic state: face model file (python -m training.state fit); default: fit on "
                               "this run's train split")
    streams: int = _opt(0, "long horizon: persistent stream cohorts carried across iterations (0 = the classic "
                           "40-frame roll-outs from real windows; training.horizon)")
    stream_mean_s: float = _opt(60.0, "long horizon: mean stream age (s) at which a cohort restarts (exponential, "
                                      "capped at 300)")
    slow_d: bool = _opt(True, "long horizon: no slow window D (8 s at 5 fps)", flag="--no-slow-d")
    augment_d: bool = _opt(True, "long horizon: no mirror/similarity augmentation of the D inputs",
                           flag="--no-augment-d")
    ema: float = _opt(0.0, "EMA decay of G's weights (0 = off); the EMA generator is validated and exported")
    r1: float = _opt(0.0, "R1 penalty weight on real windows (lazy, every 8 D steps; 0 = off)")
    val_long_s: float = _opt(0.0, "validation also scores the windows this many seconds into each roll-out "
                                  "(0 = off)")
    leak_s: float = _opt(0.0, "semantic velocity head: mean-reverting integration S' = S_0 + r (S - S_0) + G with "
                              "r = exp(-1 / (LEAK_S * 25)) (0 = plain integration, the paper's)")
    w_bound: float = _opt(1.0, "long horizon: weight of the G loss on the squared excess beyond the bound knees")
    latent: int = _opt(0, "semantic state: L latent noise channels appended to G's step input, changing at head "
                          "speed (SPEC 9.7; 0 = none, the paper's autonomous generator)")
    latent_hold: int = _opt(20, "frames between the latent's knots (smoothstep between them; 20 = 0.8 s)")
    mode_origin: float = _opt(0.0, "semantic: the generator reads the expression modes from this share of each "
                                   "face's own start coefficients (SPEC 9.5, in [0, 1]; 0 = from the mean face); the "
                                   "weights file keeps it, so the crate runs the model as trained")
    activity: str = _opt("", "semantic: the activity envelope BETWEEN,WITHIN,TAU in the loop (SPEC 9.9: log-sds of "
                             "a row's motion level between rows and in time, its time constant in s; \"\" = none); "
                             "the weights file keeps it")
    leak_scale_s: float = _opt(0.0, "semantic velocity head: the log-scale coordinate's own mean-reversion time "
                                    "constant in s (config key leak_scale, SPEC 9.5; 0 = the --leak-s of every "
                                    "coordinate)")
    d_jitter: float = _opt(1.0, "long horizon: scale of the similarity jitter of the D inputs (1 = dx, dy 0.02, "
                                "dlog-scale, droll 0.05; 0 = mirror only, so a constant pose offset stays visible)")
    init_from: str = _opt("", "start from the networks of this checkpoint (G, its EMA, the Ds; optimisers and "
                              "counters fresh; latent input columns it lacks start at zero), or of a shipped "
                              "weights file (G only)")
    w_moments: float = _opt(0.0, "long horizon: weight of a G loss matching the real speed, window spread and 8-s "
                                 "spread of every state dimension (log-ratio squared; 0 = off)")
    d_warmup: int = _opt(0, "long horizon: train the discriminators alone for this many first iterations (G "
                            "frozen), for a generator started from a weights file (--init-from X.safetensors)")
    init_optim: bool = _opt(False, "with --init-from a checkpoint: also continue its Adam states (G, D) where they fit")
    init_fresh_d: bool = _opt(False, "with --init-from a checkpoint: take only its generator (G, EMA and, with "
                                     "--init-optim, G's Adam state); the discriminators start fresh (a shared "
                                     "generator warm-up for D ablations)")
    slow: str = _opt("", "semantic: add this slow layer (python -m training.slow fit) to the state before the bound; "
                         "the discriminators judge the sum (SPEC 9.8)")
    slow_gain: float = _opt(-1.0, "the slow layer's amplitude (< 0 = the file's)")
    w_slow: float = _opt(1.0, "long horizon: weight of the slow D in G's loss")
    slow_d_people: bool = _opt(False, "long horizon: draw the slow D's real windows with every person weighing the "
                                      "same (default: every window of every piece the same)")
    threads: int = _opt(1, "torch.set_num_threads")
    device: str = _opt("cpu", "where the networks train: auto = cuda when PyTorch sees a GPU, else cpu; under "
                              "torchrun each process takes the GPU of its LOCAL_RANK (training.devices)",
                       choices=devices.DEVICES, cli_default="auto")
    out: str = _opt("", "run folder (default runs/KIND-VARIANT-ABLATION-PRESET-sSEED)", cli_default=None)
    resume: bool = _opt(False, "continue OUT/last.pt")
    val_every: int = _opt(250, "validate and checkpoint every N iterations")
    val_n: int = _opt(256, "validation windows")
    val_frames: int = _opt(80, "frames generated after each validation reference")
    log_every: int = _opt(10, "write a log.jsonl train record every N iterations")
    nan_patience: int = _opt(10, "after N consecutive iterations with a skipped (non-finite) step, reload the last "
                                 "good checkpoint and halve the learning rates")
    export: str = _opt("", "write the best checkpoint to this .safetensors at the end")
    f16: bool = _opt(False, "export float16 tensors (default float32)")
    d_exhaustive: bool = _opt(False, "window D enumerates every width and start (authors' code) instead of sampling")
    progress: bool = _opt(True, "no tqdm progress bar", flag="--no-progress")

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


def flag_of(f) -> str:
    """The command-line flag of a :class:`TrainConfig` field."""
    return f.metadata.get("flag") or "--" + f.name.replace("_", "-")


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``training.train``, generated from :class:`TrainConfig`'s fields (one flag each, its help
    and choices from the field's metadata) plus ``--mkldnn`` (a process setting, not part of a run)."""
    ap = argparse.ArgumentParser(prog="python -m training.train",
                                 description="Train a SUHMo generator (or a baseline / ablation) on the CPU, or on CUDA "
                                             "when PyTorch sees a GPU (--device; torchrun for several processes).",
                                 formatter_class=_Help)
    for f in fields(TrainConfig):
        m, name = f.metadata, flag_of(f)
        if isinstance(f.default, bool):
            action = "store_false" if name.startswith("--no-") else "store_true"
            ap.add_argument(name, dest=f.name, action=action, help=m["help"])
            continue
        help_ = m["help"]
        default = m["cli_default"] if m["cli_default"] is not MISSING_CLI else f.default
        if f.name in MODEL_KEYS:             # resolved later: the field's default, or the checkpoint's on --resume
            default = None
            help_ += f" (default {f.default if f.default != '' else 'none'}; on --resume: the checkpoint's)"
        ap.add_argument(name, dest=f.name, type=type(f.default), default=default, choices=m["choices"],
                        help=help_)
    ap.add_argument("--mkldnn", action="store_true",
                    help="keep PyTorch's oneDNN kernels on (default off: the native LSTM is faster here)")
    return ap


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """TrainConfig from parsed flags; with ``--resume`` the run-defining settings come from the checkpoint."""
    values = {f.name: getattr(args, f.name) for f in fields(TrainConfig)}
    given = {k: values.pop(k) for k in MODEL_KEYS}
    if given["ablation"] is not None:
        try:
            given["ablation"] = losses.ablation_string(losses.parse_ablation(given["ablation"]))
        except losses.LossConfigError as e:
            raise TrainError(str(e)) from e
    values["out"] = values["out"] or ""
    defaults = {f.name: f.default for f in fields(TrainConfig)}
    if values["resume"]:
        if not values["out"]:
            raise TrainError("--resume needs --out RUN_FOLDER (the folder holding last.pt)")
        ck = load_checkpoint(Path(values["out"]) / "last.pt")
        saved = ck.get("train_config", {})
        for k in MODEL_KEYS:
            if given[k] is not None and str(given[k]) != str(saved.get(k)):
                raise TrainError(f"--{k} {given[k]} contradicts the checkpoint ({saved.get(k)}): drop the flag "
                                 f"or start a new run in another --out")
            given[k] = saved.get(k, defaults[k])
        values["val_n"] = saved.get("val_n", values["val_n"])
        values["val_frames"] = saved.get("val_frames", values["val_frames"])
        # the long-horizon recipe continues as it was unless a flag says otherwise (flags at their defaults
        # take the checkpoint's value)
        for k in RECIPE_KEYS:
            if k in saved and values[k] == defaults[k]:
                values[k] = saved[k]
    else:
        given = {k: (v if v is not None else defaults[k]) for k, v in given.items()}
    return TrainConfig(**given, **values)


#: fields that are not part of what a run computes (where it writes, how it reports, which hardware), left out of
#: a reproducing command line and of the recipe-vs-card comparison
NOT_RECIPE = ("resume", "progress", "out", "export", "f16", "device", "threads")
#: fields a reproducing command line always names, even at their defaults
ALWAYS_SAID = ("kind", "variant", "state")


def command_args(tc: dict, out: str | None = None) -> list[str]:
    """The ``training.train`` flags that reproduce a run's ``train_config`` (a dict, as checkpoints store it):
    every setting that differs from the defaults, in field order, ``minutes`` and :data:`NOT_RECIPE` left out,
    then ``--out OUT`` when given. ``build_parser`` parses them back to the same settings."""
    args: list[str] = []
    for f in fields(TrainConfig):
        k, d = f.name, f.default
        if k in NOT_RECIPE or k == "minutes" or k not in tc:
            continue
        v = tc[k]
        if k in ALWAYS_SAID:
            args += [flag_of(f), str(v)]
            continue
        if v == d or (isinstance(d, float) and isinstance(v, (int, float)) and float(v) == d) or v == "":
            continue
        if isinstance(d, bool):
            if bool(v) != d:
                args.append(flag_of(f))
            continue
        args += [flag_of(f), str(v)]
    if out is not None:
        args += ["--out", out]
    return args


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
