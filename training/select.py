"""Checkpoint selection by the long-stream quick score on the val people (a recipe stage's ``select = "long"``).

``python -m training.select RUN_DIR [--last N | --top K] [--out reports/training/select-NAME]``

Every snapshot of the run (``RUN_DIR/snapshots/itNNNNNN.pt``, written at each validation by
``training.train``; ``best.pt`` and ``last.pt`` when a run has none) is exported (EMA weights, f32) and
free-run through the crate CLI by ``python -m training.evaluate long --quick --people val``: 8 val
references x 2 seeds, minutes 1 and 10, judged against the val people (the floor row is test vs val).
Score per candidate, lower is better, summed over minutes 1 and 10:

    FTD-20 / floor FTD-20  +  |log speed ratio|  +  band distance: the mean over the band-rule cells of
    0.1-0.5, 0.5-2 and 2-6 Hz (pooled pose and non-rigid, x, y, log-scale, roll, the leading modes) of how
    far, in log units, the median stream lies outside the real people's interquartile range (0 inside;
    METRICS.md Long-horizon drift)

The table also gives the mean score of the candidates (``--last 3``: the mean of the last 3 EMA
checkpoints, a comparison score of runs).

Writes ``select.md`` / ``select.json`` into ``--out`` (with the long report of every candidate) and prints
the chosen checkpoint; ship it with ``python -m training.ship RUN_DIR NAME --checkpoint PATH``.
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

from training import export

ROOT = Path(__file__).resolve().parent.parent

BANDS = ("0.1_0.5", "0.5_2", "2_6")
MINUTES = ("1", "10")


def val_scores(run: Path) -> dict[int, float]:
    """Iteration -> the in-training validation score (``log.jsonl`` ``val`` rows)."""
    out = {}
    log = run / "log.jsonl"
    if log.is_file():
        for line in log.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            if r.get("type") == "val" and "score" in r:
                out[int(r["iter"])] = float(r["score"])
    return out


def candidates(run: Path, last: int, top: int = 0) -> list[Path]:
    snaps = sorted((run / "snapshots").glob("it*.pt"))
    if snaps and top:
        # the K snapshots with the lowest in-training val score: a cheap first cut of a long run
        vs = val_scores(run)
        ranked = sorted(snaps, key=lambda p: vs.get(int(p.stem[2:]), math.inf))
        return sorted(ranked[:top])
    if snaps:
        return snaps[-last:] if last else snaps
    return [p for p in (run / "best.pt", run / "last.pt") if p.is_file()]


def band_distances(r: dict) -> list[float]:
    """Per band-rule cell of the acceptance bands: log distance of the median stream outside the real
    interquartile range (0 inside); a minute without the band rule (an old long.json) falls back to
    |log mean ratio| of pose and non-rigid."""
    cells = r.get("band_rule")
    if not cells:
        return [abs(math.log(max(r[f"{k}_{b}"], 1e-9))) for k in ("pose", "shape") for b in BANDS]
    out = []
    for key, c in cells.items():
        if not key.endswith(tuple("_" + b for b in BANDS)):
            continue
        v = max(c["value"], 1e-9) if c["value"] == c["value"] else 1e-9
        out.append(max(0.0, math.log(max(c["q25"], 1e-12) / v), math.log(v / max(c["q75"], 1e-12))))
    return out


def score(row: dict, floor: dict) -> tuple[float, dict]:
    """The selection score of one long-report row and its parts per minute."""
    total, parts = 0.0, {}
    for m in MINUTES:
        r, f = row["minutes"][m], floor["minutes"][m]
        ftd = r["ftd_20"] / max(f["ftd_20"], 1e-9)
        spd = abs(math.log(max(r["speed_ratio"], 1e-9)))
        bands = band_distances(r)
        s = ftd + spd + sum(bands) / len(bands)
        parts[m] = {"ftd_20": r["ftd_20"], "ftd_20_floor_x": ftd, "speed_ratio": r["speed_ratio"],
                    "band_distance": sum(bands) / len(bands), "score": s}
        total += s
    return total, parts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.select", description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="training run folder")
    ap.add_argument("--last", type=int, default=0, help="only the last N snapshots (default all)")
    ap.add_argument("--top", type=int, default=0,
                    help="only the K snapshots with the lowest in-training val score (a first cut of a long run)")
    ap.add_argument("--out", type=Path, default=None, help="report folder (default reports/training/select-RUNNAME)")
    ap.add_argument("--cli", default=None, help="the headmotion binary (default: training.evaluate's choice)")
    ap.add_argument("--python", action="store_true",
                    help="free-run the candidates in PyTorch (evaluate long --python) where no CLI is built")
    args = ap.parse_args(argv)
    cands = candidates(args.run, args.last, args.top)
    if not cands:
        print(f"error: {args.run} has no snapshots/, best.pt or last.pt: train it first", file=sys.stderr)
        return 2
    out = args.out or ROOT / "reports" / "training" / f"select-{args.run.name}"
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        specs = []
        for c in cands:
            p = Path(tmp) / f"{c.stem}.safetensors"
            export.export_checkpoint(c, p, dtype="f32")
            specs.append(f"{c.stem}={p}")
        cmd = [sys.executable, "-m", "training.evaluate", "long", "--quick", "--people", "val", "--baselines", "",
               "--out", str(out / "long"), "--models", *specs] + (["--cli", args.cli] if args.cli else []) \
            + (["--python"] if args.python else [])
        print("select:", " ".join(cmd[1:4]), "...", f"{len(specs)} candidates", flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
    res = json.loads((out / "long" / "long.json").read_text())
    rows = res["rows"]
    floor_name = next(n for n, r in rows.items() if r["kind"] == "real")
    table = []
    for c in cands:
        s, parts = score(rows[c.stem], rows[floor_name])
        table.append({"checkpoint": str(c.relative_to(ROOT) if c.is_relative_to(ROOT) else c), "score": s,
                      "minutes": parts, "passes": {m: sum(v["pass"] for v in rows[c.stem]["checks"][m].values())
                                                   for m in MINUTES}})
    best = min(table, key=lambda r: r["score"])
    mean = sum(r["score"] for r in table) / len(table)
    doc = {"run": str(args.run), "chosen": best["checkpoint"], "rule": __doc__.split("Score per candidate")[1].strip(),
           "mean_score": mean, "candidates": table}
    (out / "select.json").write_text(json.dumps(doc, indent=1) + "\n")
    lines = [f"# Checkpoint selection: {args.run}", "",
             "Made by `python -m training.select` (long-stream quick score on the val people, minutes 1 and 10, "
             "8 references x 2 seeds; lower is better). Score per minute = FTD-20 / floor + |log speed ratio| + "
             "band distance (mean over the band-rule cells of 0.1-0.5, 0.5-2 and 2-6 Hz of the log distance of the "
             f"median stream outside the real people's interquartile range, 0 inside). Mean over the {len(table)} "
             f"candidates: **{mean:.2f}**."
             + (f" Candidates: the {args.top} snapshots with the lowest in-training val score." if args.top else ""), "",
             "| checkpoint | score | FTD-20 m1 (x floor) | FTD-20 m10 (x floor) | speed m1 | speed m10 | bands m1 | bands m10 | rules passed m1/m10 |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in table:
        a, b = r["minutes"]["1"], r["minutes"]["10"]
        mark = " **(chosen)**" if r is best else ""
        lines.append(f"| {Path(r['checkpoint']).name}{mark} | {r['score']:.2f} | {a['ftd_20']:.1f} ({a['ftd_20_floor_x']:.2f}) | "
                     f"{b['ftd_20']:.1f} ({b['ftd_20_floor_x']:.2f}) | {a['speed_ratio']:.2f} | {b['speed_ratio']:.2f} | "
                     f"{a['band_distance']:.2f} | {b['band_distance']:.2f} | {r['passes']['1']}/{r['passes']['10']} |")
    (out / "select.md").write_text("\n".join(lines) + "\n")
    print(f"select: chosen {best['checkpoint']} (score {best['score']:.2f}); wrote {out / 'select.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
