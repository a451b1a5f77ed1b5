"""The disturbance ladder (``python -m training.evaluate ladder``): real_test windows disturbed at growing
levels (amplitude shrink, smoothing, noise, temporal shuffling) against other real_test windows, to check
that every metric of the suite rises with the disturbance.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import metrics as M
from .eval_inputs import METRIC_INFO, SCORE, EvaluateError, RealData, draw_windows
from .long_report import _json as _json_default

LADDER = {
    "amplitude_shrink": [1.0, 0.8, 0.6, 0.4, 0.2, 0.0],
    "smoothing_sigma": [0.0, 0.5, 1.0, 2.0, 4.0, 8.0],
    "noise_iod": [0.0, 0.005, 0.01, 0.02, 0.04, 0.08],
    "shuffle_block": [40, 20, 10, 5, 2, 1],
}


def disturb(x: np.ndarray, kind: str, level: float, rng: np.random.Generator) -> np.ndarray:
    """One rung of the ladder on windows x (N, T, 68, 2): amplitude shrink about frame 0 (level = kept
    fraction), Gaussian smoothing along time (sigma, frames), white noise (std in IOD units), temporal
    shuffling (blocks of ``level`` frames randomly permuted; 40 = untouched)."""
    n, t = x.shape[:2]
    if kind == "amplitude_shrink":
        return x[:, :1] + level * (x - x[:, :1])
    if kind == "smoothing_sigma":
        if level <= 0:
            return x.copy()
        r = int(np.ceil(3 * level))
        k = np.exp(-0.5 * (np.arange(-r, r + 1) / level) ** 2)
        k /= k.sum()
        pad = np.concatenate([x[:, :1].repeat(r, 1), x, x[:, -1:].repeat(r, 1)], 1)
        return sum(k[j] * pad[:, j:j + t] for j in range(len(k)))
    if kind == "noise_iod":
        return x + rng.normal(0, 1, x.shape) * (level * M.iod(x[:, :1]))[:, :, None, None]
    if kind == "shuffle_block":
        b = int(level)
        if b >= t:
            return x.copy()
        nb = int(np.ceil(t / b))
        out = np.empty_like(x)
        for i in range(n):
            blocks = [x[i, j * b:(j + 1) * b] for j in range(nb)]
            out[i] = np.concatenate([blocks[k] for k in rng.permutation(nb)], 0)[:t]
        return out
    raise EvaluateError(f"unknown disturbance {kind!r}; choose from {', '.join(LADDER)}")


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation (ties get their mean rank); NaN for a constant input."""
    from scipy.stats import spearmanr

    if np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def badness(metric: str, value: float, ref: dict) -> float:
    """How far a metric value is from ideal: distances as they are, |log ratio| for ratios, |v - real| else."""
    kind = METRIC_INFO[metric][0]
    if not np.isfinite(value):
        return float("inf")
    if kind == "distance":
        return value
    if kind == "ratio":
        return abs(np.log(max(value, 1e-12)))
    r = ref.get(metric, {}).get("mean", np.nan)
    return abs(value - r) if np.isfinite(r) else float("nan")


def ladder(real: RealData, frozen: M.FrozenTierA, enc, n: int, replicates: int, log=print,
           kinds: tuple = tuple(LADDER), metrics: tuple | None = None) -> dict:
    """Disturbance ladder: real_test windows (seed A) disturbed at growing levels vs real_test windows
    (seed B). Returns {kind: {"levels", "values": {metric: [mean per level]}, "monotone": {metric: bool}}}."""
    from . import encoder as E

    metrics = metrics or tuple(METRIC_INFO)
    out = {}
    cache = []
    for rep in range(replicates):
        a, who_a = draw_windows(real.test, SCORE, n, seed=9000 + rep)
        b, who_b = draw_windows(real.test, SCORE, n, seed=9500 + rep)
        rs = M.real_stats(b, b[:, 0], frozen, seed=rep, labels=who_b)
        remb = enc.embed(b) if enc is not None else None
        cache.append((a, who_a, rs, remb, M.real_reference_values(rs)))
    for kind in kinds:
        levels = LADDER[kind]
        vals = {m: np.zeros((len(levels), replicates)) for m in metrics}
        for rep, (a, who_a, rs, remb, refv) in enumerate(cache):
            for li, lev in enumerate(levels):
                rng = np.random.default_rng(rep * 100 + li)
                d = disturb(a, kind, lev, rng)
                m = M.tier_a(d, a[:, 0], rs, frozen, seed=rep, labels=who_a)
                if "fmd_e" in metrics:
                    m["fmd_e"] = E.fmd_e(enc, d, remb, rng) if remb is not None else float("nan")
                ref = {k: {"mean": v} for k, v in refv.items()}
                for k in metrics:
                    vals[k][li, rep] = badness(k, m[k], ref)
        means = {k: v.mean(1) for k, v in vals.items()}
        mono, rho = {}, {}
        for k, v in means.items():
            if not np.all(np.isfinite(v)):
                mono[k], rho[k] = False, float("nan")  # NaN or inf at some level: undefined, not trusted
                continue
            span = max(v.max() - v.min(), 1e-12)
            mono[k] = bool(v[-1] > v[0] and np.all(np.diff(v) >= -0.02 * span))
            rho[k] = spearman(np.arange(len(v)), v)
        out[kind] = {"levels": levels, "values": {k: v.tolist() for k, v in means.items()}, "monotone": mono,
                     "spearman": rho, "rises": {k: bool(np.isfinite(r) and r >= 0.8 and means[k][-1] > means[k][0])
                                                for k, r in rho.items()}}
        log(f"ladder {kind}: not monotone: {[k for k, ok in mono.items() if not ok]}")
    return out


def write_ladder(out: Path, lad: dict, info: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    (out / "ladder.json").write_text(json.dumps({"meta": info, "ladder": lad}, indent=1, default=_json_default) + "\n")
    metrics = list(next(iter(lad.values()))["values"])
    L = [f"# Disturbance ladder", "", f"- command: `{info['command']}`", f"- real_test: {info['test_data']}, "
         f"N = {info['n']} windows of {SCORE} frames per side, R = {info['replicates']} replicates",
         f"- frozen Tier A sha256 `{info['frozen_sha256']}`, encoder sha256 `{info['encoder_sha256']}`", "",
         "Disturbed real_test windows vs other real_test windows. Each cell: the metric's distance from ideal "
         "(distances as they are, |log ratio| for ratios, |value - real value| otherwise), per level "
         "(left to right = growing disturbance). monotone ✓ = non-decreasing (2% of range tolerance) and last > "
         "first; rises ✓ = Spearman rank correlation with the level >= 0.8 and last > first (the weaker test: "
         "allows a dip at the first, sub-floor rungs).",
         ""]
    for kind, d in lad.items():
        L += [f"## {kind}: levels {d['levels']}", "", "| metric | values per level | Spearman | monotone | rises |",
              "|---|---|---|---|---|"]
        for k in metrics:
            vs = ", ".join("inf" if not np.isfinite(v) else f"{v:.3g}" for v in d["values"][k])
            L.append(f"| {k} | {vs} | {d['spearman'][k]:.2f} | {'✓' if d['monotone'][k] else '✗'} | "
                     f"{'✓' if d['rises'][k] else '✗'} |")
        L.append("")
    L += ["## Metrics that do not rise", ""]
    for kind, d in lad.items():
        bad = [k for k, ok in d["rises"].items() if not ok]
        nm = [k for k, ok in d["monotone"].items() if not ok and d["rises"][k]]
        L.append(f"- {kind}: do not rise: {', '.join(bad) if bad else 'none'}; rise but not strictly monotone: "
                 f"{', '.join(nm) if nm else 'none'}")
    L += ["", "![ladder](ladder.png)"]
    (out / "report.md").write_text("\n".join(L) + "\n")
    # heat map per disturbance: rows = metrics, columns = levels, colour = distance from ideal scaled to
    # [0, 1] per metric; the label marks metrics that do not rise
    fig, axs = plt.subplots(1, len(lad), figsize=(3.2 * len(lad) + 2, 0.28 * len(metrics) + 1.5), squeeze=False)
    for i, (ax, (kind, d)) in enumerate(zip(axs[0], lad.items())):
        grid = np.full((len(metrics), len(d["levels"])), np.nan)
        for r, k in enumerate(metrics):
            v = np.array(d["values"][k], float)
            v[~np.isfinite(v)] = np.nan
            if np.isfinite(v).any():
                lo, hi = np.nanmin(v), np.nanmax(v)
                grid[r] = (v - lo) / (hi - lo) if hi > lo else 0.0
        ax.imshow(grid, aspect="auto", cmap="viridis", vmin=0, vmax=1)
        ax.set_xticks(range(len(d["levels"])), [str(l) for l in d["levels"]], fontsize=7)
        ax.set_yticks(range(len(metrics)), [("" if d["rises"][k] else "✗ ") + k for k in metrics] if i == 0 else
                      ["" if d["rises"][k] else "✗" for k in metrics], fontsize=7)
        ax.set_title(f"{kind} (✗ = does not rise)", fontsize=8)
    fig.tight_layout(); fig.savefig(out / "ladder.png", dpi=90); plt.close(fig)
