"""Training and command line of the paper's comparison VAEs (ACTOR-style and HiT-DVAE-style; the models,
their sampling and their weights file are ``training.vae_models``, whose names this module re-exports).

A run: Adam on the train split, validation on fixed val references with the training's validator
(``training.validation``), ``last.pt`` / ``best.pt``, ``log.jsonl`` and plots in ``--out``, and the weights
file of ``--export``.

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

from training.vae_models import (  # noqa: F401  (the models' API, re-exported)
    KINDS, N_COORDS, PRESETS, VaeConfig, VaeError, build, count_params, generate, generate_from, load, load_with_meta,
    save)

CKPT_VERSION = 1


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
