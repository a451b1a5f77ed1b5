"""Issue 16, round 2: the comparison runs of scripts/train_round2.sh, from copies of their logs in
reports/training/cmp/round2-*.jsonl (and round 1's final SUHMo runs, round1-*.jsonl), into
reports/training/round2.md and round2.png.

Usage: .venv/bin/python scripts/round2_report.py [--copy]   (--copy first refreshes the log copies from runs/)
"""
import argparse
import json
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DIR = ROOT / "reports" / "training"
RUNS = {  # name: (run folder, what changed, started from)
    "round1-suhmo-rnn": ("runs/final/suhmo-rnn", "round 1 final recipe (scripts/train_final.sh)", "scratch"),
    "nojitter": ("runs/round2/nojitter", "D inputs mirrored, no pose jitter (--d-jitter 0)", "round 1 iteration 1750"),
    "latent": ("runs/round2/latent", "no pose jitter + 8 latent channels every 0.8 s (--latent 8)", "round 1 iteration 1750"),
    "latent-moments": ("runs/round2/latent-moments", "latent + moment matching of speed and spread (--w-moments 2)",
                       "latent iteration 2500"),
    "round1-suhmo-transformer": ("runs/final/suhmo-transformer", "round 1 final recipe, Transformer", "scratch"),
    "transformer-latent": ("runs/round2/transformer-latent", "Transformer: no pose jitter + latent", "round 1 iteration 1250"),
    # round 3 (a fresh clone has no round-1 checkpoints): the latent recipe from the shipped round-1 weights
    # files, Ds fresh with 200 D-only iterations first (scripts/train_round3.sh)
    "round3-rnn-latent": ("runs/round3/rnn-latent", "round 3: the latent recipe from the shipped weights, fresh Ds "
                          "(--d-warmup 200)", "shipped suhmo-rnn (round 1, iteration 1750)"),
    "round3-transformer-latent": ("runs/round3/transformer-latent", "round 3: the same, Transformer",
                                  "shipped suhmo-transformer (round 1, iteration 1250)"),
}


def log_name(name: str) -> str:
    """The copy of a run's log in reports/training/cmp/."""
    return f"{name}.jsonl" if name.startswith(("round1", "round3")) else f"round2-{name}.jsonl"


def load(name: str) -> list[dict]:
    p = DIR / "cmp" / log_name(name)
    if not p.is_file():
        return []
    return [json.loads(l) for l in p.read_text().splitlines() if l.strip()]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--copy", action="store_true", help="copy runs/*/log.jsonl into reports/training/cmp first")
    args = ap.parse_args()
    (DIR / "cmp").mkdir(parents=True, exist_ok=True)
    if args.copy:
        for name, (run, _, _) in RUNS.items():
            src = ROOT / run / "log.jsonl"
            if src.is_file():
                dst = DIR / "cmp" / log_name(name)
                shutil.copyfile(src, dst)
    lines = ["# Issue 16, rounds 2 and 3: comparison runs (SUHMo-RNN and SUHMo-Transformer, semantic state)", "",
             "Made by `scripts/round2_report.py` from the runs' logs (copied to `reports/training/cmp/`). Every run: "
             "the round-1 recipe of `scripts/train_final.sh` (4 persistent stream cohorts, slow D, mirror augmentation, "
             "leak 4 s, bound loss 5, EMA 0.999, lr D 4e-4), started from the checkpoint named below with fresh "
             "optimisers (`--init-from`), 1 thread each, two runs sharing the 2-core machine. Commands: "
             "`bash scripts/train_round2.sh NAME MINUTES` (round 2), `bash scripts/train_round3.sh NAME MINUTES` (round 3: "
             "from the shipped weights files, Ds fresh).", "",
             "Validation (128 val windows, fixed seeds): `fd` is the Frechet distance of motion descriptors of the first "
             "80 generated frames against real val windows (real-vs-real floor about 7), `speed` the speed ratio; "
             "`late` the same 60 s into each stream. Score = fd + late fd + |log speed| + |log late speed|.", "",
             "| run | change | started from | iterations | best score (at) | median score, last 8 validations | last speed / late speed |",
             "|---|---|---|---:|---:|---:|---|"]
    curves = {}
    for name, (_, what, start) in RUNS.items():
        vals = [r for r in load(name) if r.get("type") == "val"]
        if not vals:
            continue
        curves[name] = vals
        best = min(vals, key=lambda r: r["score"])
        last8 = sorted(r["score"] for r in vals[-8:])
        med = last8[len(last8) // 2]
        lines.append(f"| {name} | {what} | {start} | {vals[-1]['iter']} | {best['score']:.0f} ({best['iter']}) | {med:.0f} | "
                     f"{vals[-1]['speed_ratio']:.2f} / {vals[-1].get('late_speed_ratio', float('nan')):.2f} |")
    lines += ["", "![validation curves](round2.png)", ""]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, vals in curves.items():
        it = [r["iter"] for r in vals]
        axes[0].plot(it, [r["score"] for r in vals], marker=".", label=name)
        axes[1].plot(it, [r["speed_ratio"] for r in vals], marker=".", label=name)
    axes[0].set_yscale("log")
    axes[0].set_title("validation score (lower is better; iterations of each run)")
    axes[1].set_title("speed ratio (first 80 frames)")
    axes[1].axhspan(0.8, 1.25, color="g", alpha=0.1)
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(DIR / "round2.png", dpi=90)
    (DIR / "round2.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {DIR / 'round2.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
