"""The two-rate SUHMo's acceptance checks, with margins, from an evaluation report and a long-stream
report: ``python scripts/acceptance_two_rate.py REPORT.json LONG.json [--rnn NAME] [--transformer NAME] > OUT.md``.

Rows are found by name in both files (default ``suhmo-rnn`` / ``suhmo-transformer``). The rules, as the issue
states them (test split, 40 and 80 generated frames, mean +- 95% CI over replicates; a win needs the model's
upper CI bound below the rival's lower bound):

- long streams (minutes 1, 10, 30, 60), both models: every band cell inside the real people's interquartile
  range; shape FD <= 2x the floor; every other long-horizon rule of METRICS.md; bound engaged < 1%;
- SUHMo-RNN beats static, every procedural row, L2-only, Delta, ACTOR and HiT-DVAE on FTD-8, FTD-20, FTD-40
  and FVMD-LM at 40 and 80 frames; FTD-8/20/40 <= 2x the real floor; speed ratio in [0.7, 1.4]; FVMD-LM <= 2x
  the floor; roll kurtosis >= a third of real_test's; retrieval >= 0.9; identity residual <= 1.25x real;
  diversity ratio >= 0.7; |log-scale| p95 <= 2x real (long streams, every minute);
- SUHMo-Transformer beats every non-SUHMo row on FTD-20 and FVMD-LM at 40 and 80 frames.

Checks that need other inputs (the item-5 references, the slow layer's cost, looking at GIFs and the viewer)
are listed as "not checked here".
"""
from __future__ import annotations

import argparse
import json
import sys

FLOOR = "real (val vs test)"
RIVALS_RNN = ("static", "procedural", "procedural+mouth", "procedural+mouth+jitter", "l2-only", "delta", "actor",
              "hitdvae")
FRAMES = ("40", "80")


def _cell(rows, name, frames, metric):
    try:
        return rows[name]["frames"][frames][metric]
    except KeyError:
        return None


def wins(rows, model, rivals, metrics) -> tuple[list[str], int]:
    """Markdown table lines of model vs each rival and the number of failed comparisons."""
    out, fails = [], 0
    head = [f"{k} @{f}" for f in FRAMES for k in metrics]
    out += ["| rival | " + " | ".join(head) + " |", "|---|" + "---|" * len(head)]
    for rv in rivals:
        if rv not in rows:
            out.append(f"| {rv} | " + " | ".join(["**missing**"] * len(head)) + " |")
            fails += len(head)
            continue
        cells = []
        for f in FRAMES:
            for k in metrics:
                a, b = _cell(rows, model, f, k), _cell(rows, rv, f, k)
                if a is None or b is None:
                    cells.append("**missing**")
                    fails += 1
                    continue
                ok = a["mean"] + a["ci95"] < b["mean"] - b["ci95"]
                fails += not ok
                cells.append(f"{'win' if ok else '**fail**'} ({a['mean']:.1f} vs {b['mean']:.1f})")
        out.append(f"| {rv} | " + " | ".join(cells) + " |")
    return out, fails


def rule(name: str, value: float | None, ok: bool, need: str) -> tuple[str, bool]:
    if value is None:
        return f"- {name}: **missing** (needs {need})", False
    return f"- {name}: {value:.3g} {'pass' if ok else '**fail**'} (needs {need})", ok


def rnn_rules(r: dict, model: str) -> tuple[list[str], int]:
    rows, ref = r["rows"], r.get("reference_real_test", {})
    lines, fails = [], 0
    for f in FRAMES:
        g = rows[model]["frames"][f]
        fl = rows[FLOOR]["frames"][f]
        checks = []
        for k in ("ftd_8", "ftd_20", "ftd_40", "fvmd_lm"):
            x = g[k]["mean"] / fl[k]["mean"]
            checks.append(rule(f"{k} @{f} / floor", x, x <= 2.0, "<= 2"))
        sp = g["speed_ratio"]["mean"]
        checks.append(rule(f"speed ratio @{f}", sp, 0.7 <= sp <= 1.4, "0.7..1.4"))
        kr = ref.get(f, {}).get("roll_kurtosis", {}).get("mean")
        k = g["roll_kurtosis"]["mean"]
        checks.append(rule(f"roll kurtosis @{f} / real_test's ({kr:.3g})" if kr else f"roll kurtosis @{f}",
                           k / kr if kr else None, bool(kr) and k >= kr / 3, ">= 1/3"))
        rt = g["retrieval_top1"]["mean"]
        checks.append(rule(f"retrieval @{f}", rt, rt >= 0.9, ">= 0.9"))
        ir = ref.get(f, {}).get("identity_residual", {}).get("mean")
        x = g["identity_residual"]["mean"] / ir if ir else None
        checks.append(rule(f"identity residual @{f} / real", x, x is not None and x <= 1.25, "<= 1.25"))
        dv = g["diversity_ratio"]["mean"]
        checks.append(rule(f"diversity ratio @{f}", dv, dv >= 0.7, ">= 0.7"))
        for line, ok in checks:
            lines.append(line)
            fails += not ok
    return lines, fails


def long_rules(lg: dict, model: str, logscale: bool) -> tuple[list[str], int]:
    row = lg["rows"].get(model)
    if row is None or "minutes" not in row:
        return [f"- long streams: **no row `{model}`** in the long report"], 1
    real_p95 = lg["rows"][FLOOR]["minutes"]["1"]["logscale_p95"] if FLOOR in lg["rows"] else None
    lines, fails = [], 0
    for minute, checks in row["checks"].items():
        m = row["minutes"][minute]
        bad = [f"{k} {c['margin']:+.3g}" for k, c in checks.items() if not c["pass"] and k != "shape_fd"]
        sfd = m["shape_fd_ratio"]
        bad += [f"shape FD {sfd:.2f}x the floor (needs <= 2)"] if sfd > 2.0 else []
        eng = m.get("bound_engaged")
        if isinstance(eng, (int, float)) and eng >= 0.01:
            bad.append(f"bound engaged {eng:.3f}")
        if logscale and real_p95:
            x = m["logscale_p95"] / real_p95
            if x > 2.0:
                bad.append(f"|log-scale| p95 {x:.2f}x real (needs <= 2)")
        s = m.get("band_rule_summary") or {}
        fails += bool(bad)
        lines.append(f"- minute {minute}: {'pass' if not bad else '**fail**: ' + '; '.join(bad)}"
                     f" (band cells inside {s.get('inside', '?')}/{s.get('total', '?')}, shape FD {sfd:.2f}x,"
                     f" |log-scale| p95 {m['logscale_p95']:.3f}"
                     + (f" = {m['logscale_p95'] / real_p95:.2f}x real" if real_p95 else "") + ")")
    g = row.get("growth")
    if g is not None:
        fails += not g["pass"]
        lines.append(f"- FTD-20 last minute / minute 1 = {g['ratio']:.2f}: {'pass' if g['pass'] else '**fail**'} (needs <= 1.25)")
    return lines, fails


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", help="report.json of python -m training.evaluate report (frames 40 80)")
    ap.add_argument("long", help="long.json of python -m training.evaluate long")
    ap.add_argument("--rnn", default="suhmo-rnn")
    ap.add_argument("--transformer", default="suhmo-transformer")
    a = ap.parse_args(argv)
    r, lg = json.load(open(a.report)), json.load(open(a.long))
    rows = r["rows"]
    out = ["# Acceptance (issue 27: the two-rate SUHMo)", "",
           f"From `{a.report}` (40 and 80 generated frames, mean +- 95% CI; a win needs the model's upper CI bound "
           f"below the rival's lower bound) and `{a.long}` (long streams, minutes 1-60). Written by "
           "`python scripts/acceptance_two_rate.py`.", ""]
    total = 0
    if a.rnn in rows:
        t, f1 = wins(rows, a.rnn, RIVALS_RNN, ("ftd_8", "ftd_20", "ftd_40", "fvmd_lm"))
        l2, f2 = rnn_rules(r, a.rnn)
        l3, f3 = long_rules(lg, a.rnn, logscale=True)
        total += f1 + f2 + f3
        out += [f"## SUHMo-RNN (`{a.rnn}`)", "", *t, "", *l2, "- long streams:", *["  " + x for x in l3],
                f"- failed checks: {f1 + f2 + f3}", ""]
    else:
        out += [f"## SUHMo-RNN: **no row `{a.rnn}`**", ""]
        total += 1
    if a.transformer in rows:
        rivals = [n for n in rows if rows[n].get("kind") == "baseline"] + [
            n for n in ("l2-only", "delta", "actor", "hitdvae") if n in rows]
        t, f1 = wins(rows, a.transformer, rivals, ("ftd_20", "fvmd_lm"))
        l3, f3 = long_rules(lg, a.transformer, logscale=False)
        total += f1 + f3
        out += [f"## SUHMo-Transformer (`{a.transformer}`)", "", *t, "", "- long streams:", *["  " + x for x in l3],
                f"- failed checks: {f1 + f3}", ""]
    else:
        out += [f"## SUHMo-Transformer: **no row `{a.transformer}`**", ""]
        total += 1
    out += ["## Not checked here", "",
            "- the item-5 references (>= 95% of pose changes inside the real 99% range over 10 minutes): "
            "`reports/issue27/unusual-faces/`;",
            "- the slow layer's cost (< 10% of a crowd step): `reports/bench/slow.md`;",
            "- looking at GIFs and the viewer: the session report.", "",
            f"**Verdict: {'accepted' if total == 0 else f'not accepted ({total} failed checks)'}**", ""]
    sys.stdout.write("\n".join(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
