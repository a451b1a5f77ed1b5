"""Print the README headline table from an evaluation report:
``python scripts/headline.py reports/shipped/report.json [--frames 40]``.

Rows: every row of the report in its order; columns FTD-8, FTD-20, FTD-40, FVMD-LM (mean +- 95% CI),
speed ratio and the 60-s drift verdict."""
import argparse
import json


def fmt(m: dict) -> str:
    def g(v):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return f"{g(m['mean'])} ± {g(m['ci95'])}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("report")
    ap.add_argument("--frames", default="40")
    a = ap.parse_args()
    r = json.load(open(a.report))
    cols = ["ftd_8", "ftd_20", "ftd_40", "fvmd_lm", "speed_ratio"]
    print(f"| method ({a.frames} generated frames) | FTD-8 | FTD-20 | FTD-40 | FVMD-LM | speed ratio | 60-s drift |")
    print("|---|---|---|---|---|---|---|")
    for name, row in r["rows"].items():
        f = row["frames"][a.frames]
        drift = row.get("drift", {})
        verdict = "-" if row.get("kind") == "real" else ("pass" if drift.get("pass") else "fail")
        print(f"| {name} | " + " | ".join(fmt(f[c]) for c in cols) + f" | {verdict} |")


if __name__ == "__main__":
    main()
