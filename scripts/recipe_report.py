"""Comparison runs of the long-horizon recipe (issue 16): reads reports/training/cmp/*.jsonl (copies of the
runs' log.jsonl) and writes reports/training/recipe.md and recipe.png.

Usage: .venv/bin/python scripts/recipe_report.py
"""
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DIR = ROOT / "reports" / "training"
RUNS = {
    "A": "classic 40-frame roll-outs from real windows (+ EMA, lr_d 4e-4)",
    "A2": "A + mean reversion (--leak-s 4)",
    "B": "persistent streams (4 cohorts) + slow D + augmentation (+ EMA, lr_d 4e-4)",
    "C": "B + mean reversion (--leak-s 4)",
    "C2": "C + loss on the excess beyond the bound knees (the final recipe)",
}


def main():
    rows, curves = [], {}
    for name, what in RUNS.items():
        p = DIR / "cmp" / f"{name}.jsonl"
        if not p.is_file():
            continue
        recs = [json.loads(l) for l in p.read_text().splitlines() if l.strip()]
        vals = [r for r in recs if r.get("type") == "val"]
        trains = [r for r in recs if r.get("type") == "train"]
        curves[name] = vals
        eng = [r["engaged"] for r in trains if "engaged" in r]
        for v in vals:
            rows.append((name, v["iter"], v["fd"], v["speed_ratio"], v.get("late_fd"), v.get("late_speed_ratio"),
                         v["score"]))
        late = [r["engaged"] for r in trains if "engaged" in r and r["iter"] > 300]
        if late:
            late.sort()
            desc = (f"bound engagement per row and 40-frame window after iteration 300: median {late[len(late) // 2]:.1f}, "
                    f"max {late[-1]:.1f}, windows with any engagement {sum(v >= 0.5 for v in late)} of {len(late)} logged")
        elif eng:
            desc = f"bound engagement per row and window: last logged {eng[-1]:.1f} of 40"
        else:
            desc = "no persistent streams (bound engagement not logged)"
        RUNS[name] = f"{what}; {desc}"
    L = ["# Long-horizon recipe: comparison runs (SUHMo-RNN, semantic state, cpu preset)", "",
         "Made by `scripts/recipe_report.py` from the runs' logs (copied to `reports/training/cmp/`). Every run: "
         "`python -m training.train --kind suhmo-rnn --state semantic --ema 0.999 --lr-d 4e-4 --val-long-s 60 "
         "--val-n 128 --val-every 250 --max-iters 1000` plus the flags below, 1 thread each, two to four runs "
         "sharing the 2-core machine with other jobs (load 5-11), so compare iterations, not minutes.", "",
         "Validation (128 val windows, fixed seeds): `fd` is the Frechet distance of motion descriptors of the "
         "first 80 generated frames against real val windows (real-vs-real floor about 8), `speed` the speed "
         "ratio; `late` the same on the 80 frames that start 60 s into each stream. Score = fd + late fd + "
         "|log speed| + |log late speed| (the checkpoint rule).", ""]
    for name, what in RUNS.items():
        L.append(f"- **{name}**: {what}")
    L += ["", "| run | iteration | fd | speed | late fd (60 s) | late speed | score |", "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        L.append(f"| {r[0]} | {r[1]} | {r[2]:.0f} | {r[3]:.2f} | {r[4]:.0f} | {r[5]:.2f} | {r[6]:.0f} |")
    L += ["", "B and C were stopped early: their streams sat at the bounds (the bound engaged on 36-40 of 40 "
          "frames per window) because the tanh bound saturates and passes no gradient back; C2 adds a loss on "
          "the raw excess beyond the knees, after which the bound mostly stopped engaging, with relapses "
          "(see its line above).", "",
          "![validation curves](recipe.png)", ""]
    (DIR / "recipe.md").write_text("\n".join(L) + "\n")
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    for name, vals in curves.items():
        it = [v["iter"] for v in vals]
        ax[0].plot(it, [v["fd"] for v in vals], "o-", label=name)
        ax[1].plot(it, [v.get("late_fd") for v in vals], "o-", label=name)
    for a, t in zip(ax, ("fd, first 80 frames", "late fd, 60 s into the stream")):
        a.set_yscale("log")
        a.set_xlabel("iteration")
        a.set_title(t)
        a.legend()
    fig.tight_layout()
    fig.savefig(DIR / "recipe.png", dpi=90)


if __name__ == "__main__":
    main()
