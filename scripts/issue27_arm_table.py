"""Issue 27 item 4: the arms' table from their committed selection reports.

For every run NAME with ``reports/training/issue27/select-NAME/select.json`` (written by
``scripts/issue27_quick_scores.sh NAME``): the quick score of each of its last 3 EMA snapshots and their mean
(the issue's comparison score; lower is better), and per snapshot FTD-20 over the floor, the speed ratio and
the band cells inside the real people's interquartile range (all people), at minutes 1 and 10 (val people).
Writes ``reports/issue27/arms.md``.

    .venv/bin/python scripts/issue27_arm_table.py rnn-warmup control-s1 control-s2 bothdata-s1 slow-s1 ...
"""
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ABOUT = {"rnn-warmup": "branching point (the shipped SUHMo-RNN's G after the D warm-up)",
         "control": "round-3 recipe, ../shared/data", "bothdata": "control, both data folders",
         "slow": "slow layer in the loop (gain 0.6), both folders", "slowfix": "slow + slow D repaired (people "
         "weighted equally, its G loss x2)"}


def row(name: str) -> list[str]:
    base = ROOT / "reports" / "training" / "issue27" / f"select-{name}"
    sel = json.loads((base / "select.json").read_text())
    lj = json.loads((base / "long" / "long.json").read_text())
    log = ROOT / "reports" / "training" / "issue27" / name / "log.jsonl"
    iters = "-"
    if log.is_file():
        ends = [json.loads(x) for x in log.read_text().splitlines() if '"type": "end"' in x]
        iters = str(ends[-1]["iter"]) if ends else "?"
    parts = []
    for c in sel["candidates"]:
        ck = Path(c["checkpoint"]).stem
        r = lj["rows"].get(ck, {}).get("minutes", {})
        cells = "/".join(str((r.get(m, {}).get("band_rule_summary") or {}).get("inside", "-")) for m in ("1", "10"))
        mm = c["minutes"]
        parts.append(f"{ck[2:].lstrip('0')}: {c['score']:.2f} (FTD-20 {mm['1']['ftd_20_floor_x']:.2f}x, speed "
                     f"{mm['1']['speed_ratio']:.2f}, cells {cells})")
    kind = name.rsplit("-s", 1)[0]
    return [name, ABOUT.get(kind, ABOUT.get(name, "")), iters, "; ".join(parts), f"{sel['mean_score']:.2f}"]


def main(names) -> int:
    L = ["# Issue 27 item 4: the arms", "",
         "Every arm branched from `checkpoints-shared/rnn-warmup.pt` (G, D, EMA and Adam states) with its own seed; "
         "scored by the long-stream quick score of `scripts/select_checkpoint.py` on the val people (8 references x "
         "2 seeds, minutes 1 and 10; FTD-20 / floor + |log speed| + band distance per minute, summed; lower is "
         "better) on each of its last 3 EMA snapshots; the comparison is their mean. `cells` = band cells (of 40) "
         "inside the real people's interquartile range at minutes 1 / 10. Made by `python "
         "scripts/issue27_arm_table.py " + " ".join(names) + "`.", "",
         "| run | arm | iterations | last 3 snapshots: iteration: score (minute 1 FTD-20 x floor, speed, cells m1/m10) | mean |",
         "|---|---|---:|---|---:|"]
    for n in names:
        try:
            L.append("| " + " | ".join(row(n)) + " |")
        except FileNotFoundError as e:
            L.append(f"| {n} | (not scored: {e.filename}) | | | |")
    out = ROOT / "reports" / "issue27" / "arms.md"
    out.write_text("\n".join(L) + "\n")
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
