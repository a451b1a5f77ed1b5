"""The README's headline table from the shipped reports:
``python scripts/readme_table.py reports/shipped/report.json reports/shipped/long.json``.

One row per report row (40 generated frames, mean +- 95% CI): FTD-8, FTD-20, FTD-40, FVMD-LM, speed ratio,
and the long-horizon rules the row fails (from ``long.json``, at its longest minute; band cells inside the
real people's interquartile range at that minute)."""
import json
import sys

ROWS_SKIP = ("-noslow", "-noact", "-round3", "-composition")


def fmt(c: dict) -> str:
    return f"{c['mean']:.3g} ± {c['ci95']:.2g}"


def main(report: str, long: str, frames: str = "40") -> None:
    r = json.load(open(report))["rows"]
    lg = json.load(open(long))["rows"]
    out = [f"| method ({frames} generated frames) | FTD-8 | FTD-20 | FTD-40 | FVMD-LM | speed ratio | long streams |",
           "|---|---|---|---|---|---|---|"]
    for name, row in r.items():
        if name.endswith(ROWS_SKIP):
            continue
        f = row["frames"][frames]
        cells = [fmt(f[k]) for k in ("ftd_8", "ftd_20", "ftd_40", "fvmd_lm", "speed_ratio")]
        lrow = lg.get(name)
        if lrow is None:
            verdict = "-"
        elif "checks" not in lrow:
            verdict = "fail: " + ", ".join(k for k, c in lrow.get("rules", {}).items() if not c.get("pass", True)) \
                if lrow.get("rules") else "-"
        else:
            last = list(lrow["checks"])[-1]
            bad = sorted(k for k, c in lrow["checks"][last].items() if not c["pass"])
            s = lrow.get("minutes", {}).get(last, {}).get("band_rule_summary") or {}
            cells_in = f"; bands {s['inside']}/{s['total']}" if s else ""
            verdict = (("fail: " + ", ".join(bad)) if bad else "pass") + f" ({last} min{cells_in})"
        out.append(f"| {name} | " + " | ".join(cells) + f" | {verdict} |")
    print("\n".join(out))


if __name__ == "__main__":
    main(*sys.argv[1:])
