"""Tier B: a small learned motion encoder (ACTOR / FGD style), trained on real_train only, then frozen.

Input: 40-frame windows of the frozen Tier A frame features ``f_t`` (20-d, ``training.metrics.FrozenTierA``)
and their increments ``delta f_t = f_t - f_{t-1}`` (``delta f_0 = 0``): ``(B, 40, 40)``.

Graph (``MotionEncoder``, ~0.2 M parameters), time along the conv axis::

    conv1: Conv1d(40 -> 64, k5, pad 2)            GELU        (B, 64, 40)
    conv2: Conv1d(64 -> 128, k5, stride 2, pad 2) GELU        (B, 128, 20)
    conv3: Conv1d(128 -> 128, k3, stride 2, pad 1) GELU       (B, 128, 10)
    conv4: Conv1d(128 -> 128, k3, pad 1)          GELU        (B, 128, 10)
    pool : [mean_t, max_t]                                     (B, 256)
    embed: Linear(256 -> 64)                                   (B, 64)   <- the FMD-E embedding
    proj : Linear(64 -> 64) GELU Linear(64 -> 64), L2-normalised   InfoNCE head (training only)
    real : Linear(64 -> 1)                                     real-vs-corruption logit (training only)

Training (``python -m training.encoder train``): batches of real_train pieces; two random crops of the same
piece (each normalised from its own frame 0 as ``data.eval_windows`` does, independently augmented by
rescale / mirror / translation) are the positive pair of an InfoNCE loss (temperature 0.1); a third crop
is corrupted (block shuffle, time reversal, time warp x0.5 / x2, low-pass, amplitude x0.3, frozen
expression, white jitter, rigid-only) and the ``real`` head learns real vs corrupted (BCE). No baseline that
a report shows is ever a training input. The weights are frozen into
``assets/eval/motion_encoder.safetensors`` with the sha256 of the Tier A transforms they read; every score
prints the weights' own sha256 (:func:`load_frozen`).
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from . import landmarks
from . import metrics as M

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "assets" / "eval"
ENCODER_PATH = ASSETS / "motion_encoder.safetensors"
FROZEN_PATH = ASSETS / "frozen_tier_a.npz"
WINDOW = 40
FORMAT = "headmotion-motion-encoder"
VERSION = "1"
CORRUPTIONS = ("block_shuffle", "reverse", "warp_half", "warp_double", "low_pass", "amplitude_0.3",
               "frozen_expression", "white_jitter", "rigid_only")
# Expression points frozen by "frozen_expression": brows, eyes, lips (the jaw and nose keep moving).
_EXPRESSION_POINTS = np.concatenate([np.arange(17, 27), np.arange(36, 68)])


class EncoderError(ValueError):
    """Missing or mismatched encoder weights, bad arguments; the message names the fix."""


@dataclass
class EncoderConfig:
    """Sizes of :class:`MotionEncoder`."""

    in_dim: int = 40
    width: int = 64
    hidden: int = 128
    embed: int = 64


class MotionEncoder(nn.Module):
    """1-D conv encoder of 40-frame feature windows (module doc has the graph)."""

    def __init__(self, cfg: EncoderConfig | None = None):
        super().__init__()
        c = self.cfg = cfg or EncoderConfig()
        self.conv1 = nn.Conv1d(c.in_dim, c.width, 5, padding=2)
        self.conv2 = nn.Conv1d(c.width, c.hidden, 5, stride=2, padding=2)
        self.conv3 = nn.Conv1d(c.hidden, c.hidden, 3, stride=2, padding=1)
        self.conv4 = nn.Conv1d(c.hidden, c.hidden, 3, padding=1)
        self.embed = nn.Linear(2 * c.hidden, c.embed)
        self.proj = nn.Sequential(nn.Linear(c.embed, c.embed), nn.GELU(), nn.Linear(c.embed, c.embed))
        self.real = nn.Linear(c.embed, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, T, 40) -> embedding (B, 64)."""
        h = x.transpose(1, 2)                         # (B, 40, T)
        h = F.gelu(self.conv1(h))
        h = F.gelu(self.conv2(h))
        h = F.gelu(self.conv3(h))
        h = F.gelu(self.conv4(h))
        return self.embed(torch.cat([h.mean(-1), h.amax(-1)], -1))


def encoder_inputs(x: np.ndarray, frozen: M.FrozenTierA, f: np.ndarray | None = None) -> np.ndarray:
    """Landmark windows (N, T, 68, 2) -> float32 encoder inputs (N, T, 40) = [f_t, f_t - f_{t-1}].
    ``f``: the frozen features of x when already computed."""
    f = frozen.features(M.as_sequences(x)) if f is None else f
    df = np.concatenate([np.zeros_like(f[:, :1]), np.diff(f, axis=1)], 1)
    return np.concatenate([f, df], -1).astype(np.float32)


# ------------------------------------------------------------------------------------- corruptions
def _normalise_windows(ext: np.ndarray, face_size: float = landmarks.FACE_SIZE) -> np.ndarray:
    """SPEC.md section 2 with K = 1, vectorised: ext (B, T, 68, 2) pixels normalised from frame 0."""
    f0 = ext[:, 0]
    lo, hi = f0.min(1), f0.max(1)
    c = (lo + hi) / 2
    scale = face_size / np.maximum((hi - lo).max(-1), 1e-9)
    return 0.5 + (ext - c[:, None, None, :]) * scale[:, None, None, None]


def _rebuild(c, dist, roll, y) -> np.ndarray:
    """Inverse of metrics.rigid_canonical: X = c + IOD R(roll) Y."""
    cos, sin = np.cos(roll)[..., None], np.sin(roll)[..., None]
    q = np.stack([cos * y[..., 0] - sin * y[..., 1], sin * y[..., 0] + cos * y[..., 1]], -1)
    return c[..., None, :] + dist[..., None, None] * q


def corrupt(x: np.ndarray, kind: str, rng: np.random.Generator, long: np.ndarray | None = None) -> np.ndarray:
    """One corruption of windows x (B, T, 68, 2) normalised; ``long`` (B, 2T, 68, 2) feeds ``warp_double``."""
    b, t = x.shape[:2]
    if kind == "block_shuffle":
        nb = int(rng.integers(3, 6))
        edges = np.linspace(0, t, nb + 1).astype(int)
        out = np.empty_like(x)
        for i in range(b):
            order = rng.permutation(nb)
            while nb > 1 and np.all(order == np.arange(nb)):
                order = rng.permutation(nb)
            out[i] = np.concatenate([x[i, edges[k]:edges[k + 1]] for k in order], 0)
        return out
    if kind == "reverse":
        return x[:, ::-1].copy()
    if kind == "warp_half":  # half speed: the first half stretched to the full window
        src = np.linspace(0, (t - 1) / 2, t)
    elif kind == "warp_double":  # double speed: every second frame of a window twice as long
        if long is None or long.shape[1] < 2 * t - 1:
            raise EncoderError("warp_double needs windows of 2T frames")
        return long[:, 0:2 * t:2][:, :t].copy()
    else:
        src = None
    if src is not None:
        i0 = np.floor(src).astype(int)
        i1 = np.minimum(i0 + 1, t - 1)
        w = (src - i0)[None, :, None, None]
        return (1 - w) * x[:, i0] + w * x[:, i1]
    if kind == "low_pass":
        sigma = float(rng.uniform(1.5, 4.0))
        k = np.arange(-8, 9)
        ker = np.exp(-0.5 * (k / sigma) ** 2)
        ker /= ker.sum()
        pad = np.concatenate([x[:, :1].repeat(8, 1), x, x[:, -1:].repeat(8, 1)], 1)
        return sum(ker[j] * pad[:, j:j + t] for j in range(len(k)))
    if kind == "amplitude_0.3":
        return x[:, :1] + 0.3 * (x - x[:, :1])
    if kind in ("frozen_expression", "rigid_only"):
        c, dist, roll, y = M.rigid_canonical(x)
        y = y.copy()
        pts = _EXPRESSION_POINTS if kind == "frozen_expression" else np.arange(68)
        y[:, :, pts] = y[:, :1, pts]
        return _rebuild(c, dist, roll, y)
    if kind == "white_jitter":
        s = M.iod(x[:, :1])[:, 0] * rng.uniform(0.01, 0.04, b)
        return x + rng.normal(0, 1, x.shape) * s[:, None, None, None]
    raise EncoderError(f"unknown corruption {kind!r}; choose one of {', '.join(CORRUPTIONS)}")


# ---------------------------------------------------------------------------------------- crops
class CropSampler:
    """Random crops of cleaned pieces (``training.data.Piece``), normalised from their own frame 0."""

    def __init__(self, pieces, length: int, seed: int = 0):
        self.pieces = [p.landmarks.astype(np.float64) for p in pieces if len(p) >= length]
        if not self.pieces:
            raise EncoderError(f"no piece has {length} frames; use more data")
        self.length = length
        self.n_off = np.array([len(p) - length + 1 for p in self.pieces], np.float64)
        self.rng = np.random.default_rng(seed)

    def pieces_idx(self, b: int) -> np.ndarray:
        return self.rng.choice(len(self.pieces), b, p=self.n_off / self.n_off.sum())

    def crops(self, idx: np.ndarray) -> np.ndarray:
        """(B,) piece indices -> (B, length, 68, 2) normalised crops at random offsets."""
        length = self.length
        out = np.empty((len(idx), length, 68, 2))
        for r, i in enumerate(idx):
            p = self.pieces[i]
            o = int(self.rng.integers(0, len(p) - length + 1))
            out[r] = p[o:o + length]
        return _normalise_windows(out)

    def augment(self, x: np.ndarray) -> np.ndarray:
        """Per-window rescale about (0.5, 0.5) in [0.8, 1], mirror with p 0.5, small translation."""
        from . import data

        b = len(x)
        s = self.rng.uniform(0.8, 1.0, b)[:, None, None, None]
        x = 0.5 + (x - 0.5) * s
        flip = self.rng.random(b) < 0.5
        if flip.any():
            x[flip] = data.flip(x[flip])
        return x + self.rng.uniform(-0.03, 0.03, (b, 1, 1, 2))


# -------------------------------------------------------------------------------------- training
@dataclass
class TrainConfig:
    """Encoder training settings (CPU minutes, 1 thread)."""

    steps: int = 1500
    batch: int = 96
    lr: float = 2e-3
    temperature: float = 0.1
    corrupt_weight: float = 1.0
    seed: int = 0


def _loss(model: MotionEncoder, v1, v2, bad, temperature: float, corrupt_weight: float):
    z = model(torch.cat([v1, v2, bad]))
    b = len(v1)
    p = F.normalize(model.proj(z[:2 * b]), dim=-1)
    sim = p @ p.T / temperature
    sim = sim.masked_fill(torch.eye(2 * b, dtype=torch.bool), -1e9)
    target = torch.cat([torch.arange(b, 2 * b), torch.arange(0, b)])
    nce = F.cross_entropy(sim, target)
    nce_acc = (sim.argmax(1) == target).float().mean()
    logit = model.real(z).squeeze(-1)
    lab = torch.cat([torch.ones(2 * b), torch.zeros(b)])
    bce = F.binary_cross_entropy_with_logits(logit, lab, pos_weight=torch.tensor(0.5))
    acc = ((logit > 0).float() == lab).float().mean()
    return nce + corrupt_weight * bce, {"nce": nce.item(), "bce": bce.item(), "nce_acc": nce_acc.item(),
                                        "real_acc": acc.item()}


def _batch(s: CropSampler, s_long: CropSampler, frozen: M.FrozenTierA, b: int, rng: np.random.Generator):
    idx = s.pieces_idx(b)
    v1 = s.augment(s.crops(idx))
    v2 = s.augment(s.crops(idx))
    bad_idx = s.pieces_idx(b)
    kinds = rng.choice(CORRUPTIONS, b)
    bad = s.augment(s.crops(bad_idx))
    long = s_long.augment(s_long.crops(s_long.pieces_idx(b)))
    for k in CORRUPTIONS:
        m = kinds == k
        if m.any():
            bad[m] = corrupt(bad[m], k, rng, long[m])
    t = lambda a: torch.from_numpy(encoder_inputs(a, frozen))  # noqa: E731
    return t(v1), t(v2), t(bad)


def train(pieces_train, pieces_val, frozen: M.FrozenTierA, cfg: TrainConfig, log=print) -> tuple[MotionEncoder, dict]:
    """Trains the encoder on real_train pieces; returns it and validation scores on real_val."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = MotionEncoder()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.steps, pct_start=0.1)
    sampler = CropSampler(pieces_train, WINDOW, seed=cfg.seed)
    long = CropSampler(pieces_train, 2 * WINDOW, seed=cfg.seed + 7)
    from tqdm import tqdm

    t0 = time.time()
    bar = tqdm(range(cfg.steps), desc="encoder", mininterval=5)
    for step in bar:
        v1, v2, bad = _batch(sampler, long, frozen, cfg.batch, rng)
        loss, st = _loss(model, v1, v2, bad, cfg.temperature, cfg.corrupt_weight)
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if step % 100 == 0:
            bar.set_postfix({k: round(v, 3) for k, v in st.items()})
    model.eval()
    vs = CropSampler(pieces_val, WINDOW, seed=cfg.seed + 1)
    vl = CropSampler(pieces_val, 2 * WINDOW, seed=cfg.seed + 2)
    with torch.no_grad():
        scores = [_loss(model, *_batch(vs, vl, frozen, cfg.batch, rng), cfg.temperature, cfg.corrupt_weight)[1]
                  for _ in range(10)]
    val = {k: float(np.mean([s[k] for s in scores])) for k in scores[0]}
    val["minutes"] = (time.time() - t0) / 60
    log(f"encoder: val {json.dumps({k: round(v, 3) for k, v in val.items()})}")
    return model, val


# ------------------------------------------------------------------------------------- freezing
def save(model: MotionEncoder, path: Path, frozen_sha: str, provenance: dict) -> str:
    """Writes the encoder's ``conv*`` and ``embed`` tensors (heads dropped) and returns the file's sha256."""
    from safetensors.torch import save_file

    keep = {k: v.detach().contiguous() for k, v in model.state_dict().items() if k.startswith(("conv", "embed"))}
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(keep, str(path), metadata={"format": FORMAT, "version": VERSION, "config": json.dumps(asdict(model.cfg)),
                                         "window": str(WINDOW), "frozen_tier_a_sha256": frozen_sha,
                                         "train": json.dumps(provenance)})
    return M.sha256_file(path)


@dataclass
class FrozenEncoder:
    """The frozen encoder, its sha256 and the Tier A transforms its inputs come from."""

    model: MotionEncoder
    sha256: str
    frozen: M.FrozenTierA

    def embed(self, x, batch: int = 1024) -> np.ndarray:
        """Landmark windows (N, 40, 68, 2) (or their ``metrics.Prepared``, whose features are reused) ->
        embeddings (N, 64) float64; NaN rows for non-finite windows."""
        f = x.f if isinstance(x, M.Prepared) else None
        x = x.x if isinstance(x, M.Prepared) else M.as_sequences(x)
        if x.shape[1] != WINDOW:
            raise EncoderError(f"the motion encoder reads {WINDOW}-frame windows, got {x.shape[1]} frames")
        out = np.full((len(x), self.model.cfg.embed), np.nan)
        ok = np.isfinite(x).all((1, 2, 3))
        if ok.any():
            inp = encoder_inputs(x[ok], self.frozen, None if f is None else f[ok])
            with torch.no_grad():
                out[ok] = np.concatenate([self.model(torch.from_numpy(inp[i:i + batch])).numpy()
                                          for i in range(0, len(inp), batch)]).astype(np.float64)
        return out


def write_sums(folder: Path = ASSETS) -> Path:
    """Writes ``SHA256SUMS`` (``sha256sum -c`` format) for every frozen asset of the folder."""
    lines = [f"{M.sha256_file(p)}  {p.name}" for p in sorted(folder.iterdir())
             if p.is_file() and p.suffix in (".npz", ".json", ".safetensors")]
    out = folder / "SHA256SUMS"
    out.write_text("\n".join(lines) + "\n")
    return out


def load_frozen(path: str | Path = ENCODER_PATH, frozen: M.FrozenTierA | None = None,
                frozen_path: str | Path = FROZEN_PATH) -> FrozenEncoder:
    """Loads the committed encoder; checks its format and that it was trained on these Tier A transforms."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file, safe_open

    path = Path(path)
    if not path.is_file():
        raise EncoderError(f"motion encoder weights not found at {path} (run `python -m training.encoder train`)")
    try:
        with safe_open(str(path), "pt") as fh:
            meta = fh.metadata() or {}
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as e:
        raise EncoderError(f"cannot read motion encoder {path}: {e} (retrain with `python -m training.encoder train`)") from e
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise EncoderError(f"{path} is not a {FORMAT} v{VERSION} file (found format={meta.get('format')!r} "
                           f"version={meta.get('version')!r}); retrain with `python -m training.encoder train`")
    frozen = frozen or M.FrozenTierA.load(frozen_path)
    fsha = M.sha256_file(frozen_path)
    if meta.get("frozen_tier_a_sha256") != fsha:
        raise EncoderError(f"the motion encoder was trained on Tier A transforms with sha256 "
                           f"{meta.get('frozen_tier_a_sha256')}, but {frozen_path} has {fsha}; retrain the encoder "
                           "(`python -m training.encoder train`) after refitting the transforms")
    model = MotionEncoder(EncoderConfig(**json.loads(meta["config"])))
    missing, unexpected = model.load_state_dict(tensors, strict=False)
    bad = [k for k in missing if k.startswith(("conv", "embed"))] + list(unexpected)
    if bad:
        raise EncoderError(f"{path} has missing/unexpected tensors {bad}; retrain with `python -m training.encoder train`")
    model.eval()
    return FrozenEncoder(model, M.sha256_file(path), frozen)


def fmd_e(enc: FrozenEncoder, gen, real_emb: np.ndarray, rng: np.random.Generator,
          cap: int = 10000) -> float:
    """FMD-E: FD between encoder embeddings of generated windows (N, 40, 68, 2) (or their
    ``metrics.Prepared``) and real embeddings."""
    g = enc.embed(gen)
    return M.frechet_distance(*M.equal_subsample(g, real_emb, cap, rng))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Train and freeze the Tier B motion encoder on real_train only.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    tr = sub.add_parser("train", help="train on real_train, validate on real_val, write the frozen weights")
    tr.add_argument("--data", default=None, help="data folder with clips.tsv and landmarks/ (default: ../shared/data)")
    tr.add_argument("--steps", type=int, default=TrainConfig.steps, help="optimiser steps")
    tr.add_argument("--batch", type=int, default=TrainConfig.batch, help="pieces per batch (x3 windows)")
    tr.add_argument("--lr", type=float, default=TrainConfig.lr, help="peak learning rate (one-cycle)")
    tr.add_argument("--seed", type=int, default=TrainConfig.seed, help="random seed")
    tr.add_argument("--frozen", default=str(FROZEN_PATH), help="frozen Tier A transforms (npz)")
    tr.add_argument("--out", default=str(ENCODER_PATH), help="where to write the frozen weights")
    sh = sub.add_parser("sha", help="print the sha256 of the committed encoder and check it loads")
    sh.add_argument("--weights", default=str(ENCODER_PATH), help="encoder weights")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.cmd == "sha":
        enc = load_frozen(args.weights)
        print(f"{args.weights}: sha256 {enc.sha256}")
        return 0
    if args.steps < 1 or args.batch < 4 or not args.lr > 0:
        raise SystemExit("encoder: need --steps >= 1, --batch >= 4 and --lr > 0")
    from . import data

    frozen = M.FrozenTierA.load(args.frozen)
    cfg = TrainConfig(steps=args.steps, batch=args.batch, lr=args.lr, seed=args.seed)
    model, val = train(data.load_pieces(args.data, split="train"), data.load_pieces(args.data, split="val"), frozen, cfg)
    sha = save(model, Path(args.out), M.sha256_file(args.frozen),
               {"config": asdict(cfg), "split": "train", "val": val, "corruptions": list(CORRUPTIONS),
                "params": sum(p.numel() for p in model.parameters())})
    write_sums(Path(args.out).parent)
    print(f"encoder: wrote {args.out} sha256 {sha}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
