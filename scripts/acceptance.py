"""Issue 7's acceptance checks on an evaluation report, with the margins:
``python scripts/acceptance.py reports/shipped/report.json reports/shipped/long.json > reports/shipped/acceptance.md``.

For each SUHMo row: beats L2-only, Delta and the procedural head bob (every procedural row) on FTD-8,
FTD-20 and FVMD-LM at 40 generated frames with non-overlapping 95% CIs; speed ratio in [0.8, 1.25];
every long-horizon rule of METRICS.md (judged against real people at minutes 1, 10, 30 and 60, from the
``long.json`` of ``python -m training.evaluate long``; the old check against the model's own first 5 s is
gone). The band rule is the interquartile rule of METRICS.md (the median stream inside the real people's
25-75% range, per band and signal); the lines give the cells inside against all people and against the
people outside train."""
import json
import sys

METRICS = ("ftd_8", "ftd_20", "fvmd_lm")
MODELS = ("suhmo-rnn", "suhmo-transformer")
RIVALS = ("l2-only", "delta", "procedural", "procedural+mouth", "procedural+mouth+jitter")


def long_lines(row: dict | None) -> tuple[bool, list[str]]:
    """The long-horizon verdict of one long.json row, with every failing rule and its margin."""
    if row is None:
        return False, ["- long-horizon rules: **no long.json row** (run `python -m training.evaluate long`)"]
    out, ok = [], True
    for minute, checks in row["checks"].items():
        bad = [f"{k} {c['margin']:+.3g}" for k, c in checks.items() if not c["pass"]]
        ok = ok and not bad
        m = row.get("minutes", {}).get(minute, {})
        iq = [m.get(k) for k in ("band_rule_summary", "band_rule_outside_train_summary")]
        bands = (f" (band cells inside the real people's interquartile range: {iq[0]['inside']}/{iq[0]['total']}"
                 + (f"; against the people outside train {iq[1]['inside']}/{iq[1]['total']}" if iq[1] else "") + ")"
                 if iq[0] else "")
        out.append(f"- minute {minute}: {'pass' if not bad else '**fail**: ' + ', '.join(bad)}{bands}")
    g = row.get("growth")
    if g is not None:
        ok = ok and g["pass"]
        out.append(f"- FTD-20 last minute / minute 1 = {g['ratio']:.2f}: {'pass' if g['pass'] else '**fail**'} (needs <= 1.25)")
    return ok, out


def main(path: str, long_path: str | None = None, frames: str = "40") -> None:
    r = json.load(open(path))
    lg = json.load(open(long_path))["rows"] if long_path else {}
    rows = r["rows"]
    out = ["# Acceptance (issue 7)", "",
           f"From `{path}` ({frames} generated frames, mean ± 95% CI over replicates). A win needs the "
           "model's upper CI bound below the rival's lower bound. Margin = model mean - rival mean "
           "(negative is better). Long-horizon rules from "
           + (f"`{long_path}` (margins: distance to the bound, positive inside)." if long_path else
              "**no long.json given** (every model then fails them)."), ""]
    for m in MODELS:
        if m not in rows:
            continue
        f = rows[m]["frames"][frames]
        out += [f"## {m}", "", "| rival | " + " | ".join(METRICS) + " |", "|---|" + "---|" * len(METRICS)]
        fails = []
        for rv in RIVALS:
            if rv not in rows:
                continue
            g = rows[rv]["frames"][frames]
            cells = []
            for k in METRICS:
                a, b = f[k], g[k]
                win = a["mean"] + a["ci95"] < b["mean"] - b["ci95"]
                cells.append(f"{'win' if win else '**fail**'} ({a['mean'] - b['mean']:+.1f})")
                if not win:
                    fails.append(f"{k} vs {rv} ({a['mean']:.1f} vs {b['mean']:.1f})")
            out.append(f"| {rv} | " + " | ".join(cells) + " |")
        sp = f["speed_ratio"]["mean"]
        long_ok, long_out = long_lines(lg.get(m))
        out += ["", f"- speed ratio {sp:.3f}: {'pass' if 0.8 <= sp <= 1.25 else '**fail**'} (needs 0.8..1.25)",
                "- long-horizon rules (METRICS.md, against real people):"] + ["  " + x for x in long_out] + [
                f"- verdict: {'**accepted**' if not fails and 0.8 <= sp <= 1.25 and long_ok else 'not accepted'}"
                + (f"; {len(fails)} comparisons fail" if fails else ""), ""]
    from pathlib import Path
    samples = Path(path).parent / "samples"
    names = [m for m in MODELS + ("l2-only", "delta") if (samples / f"{m}.gif").is_file()]
    if names:
        out += ["## Samples", "",
                "One character per model, the first shipped face, seed 3, 100 frames (4 s), made with",
                "`headmotion generate --model assets/models/NAME.safetensors --characters 1 --seed 3 "
                "--frames 100 --out reports/shipped/samples/NAME.gif`:", "",
                "| " + " | ".join(names) + " |", "|" + "---|" * len(names),
                "| " + " | ".join(f"![](samples/{n}.gif)" for n in names) + " |"]
    print("\n".join(out))


if __name__ == "__main__":
    main(*sys.argv[1:])
