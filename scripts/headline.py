"""Print the README headline table from an evaluation report:
``python scripts/headline.py reports/shipped/report.json --long reports/shipped/long.json [--frames 40]``.

Rows: every row of the report in its order; columns FTD-8, FTD-20, FTD-40, FVMD-LM (mean +- 95% CI),
speed ratio and the verdict of the long-horizon rules (against real people at minutes 1-60, from the
long.json of ``python -m training.evaluate long``, with the number of failing rule-minutes)."""
import argparse
import json


def fmt(m: dict) -> str:
    def g(v):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return f"{g(m['mean'])} ± {g(m['ci95'])}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("report", help="report.json of `python -m training.evaluate report`")
    ap.add_argument("--long", default=None, help="long.json of `python -m training.evaluate long`")
    ap.add_argument("--frames", default="40", help="generated-frames column of the report")
    a = ap.parse_args()
    r = json.load(open(a.report))
    cols = ["ftd_8", "ftd_20", "ftd_40", "fvmd_lm", "speed_ratio"]
    lg = json.load(open(a.long))["rows"] if a.long else {}
    print(f"| method ({a.frames} generated frames) | FTD-8 | FTD-20 | FTD-40 | FVMD-LM | speed ratio | long streams |")
    print("|---|---|---|---|---|---|---|")
    for name, row in r["rows"].items():
        f = row["frames"][a.frames]
        lr = lg.get(name)
        if lr is None:
            verdict = "-"
        else:
            bad = sorted({k for cm in lr["checks"].values() for k, c in cm.items() if not c["pass"]})
            if lr.get("growth") is not None and not lr["growth"]["pass"]:
                bad.append("ftd_20_growth")
            hz = f" ({lr['horizon_min']} min)" if lr.get("horizon_min") else ""
            verdict = ("pass" if not bad else "fail: " + ", ".join(bad)) + hz
        print(f"| {name} | " + " | ".join(fmt(f[c]) for c in cols) + f" | {verdict} |")


if __name__ == "__main__":
    main()
