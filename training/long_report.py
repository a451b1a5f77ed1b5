"""The long-stream evaluation's report: ``long.md``, ``long.json`` and the plots (metric against minute, strips
of frames drawn by ``headmotion render``) of a :func:`training.longeval.run` result.
"""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np

from training.longeval import BAND_KEYS, BAND_NAMES, BAND_RANGE, FPS, RULES, SPEED_RANGE, STRIP_MINUTES, passes

COLUMNS = (("ftd_8", "FTD-8", "fd"), ("ftd_20", "FTD-20", "fd"), ("speed_ratio", "speed", "r"),
           ("accel_ratio", "acc", "r"), ("jerk_ratio", "jerk", "r"),
           *((f"pose_{b}", f"pose {b.replace('_', '-')} Hz", "r") for b in BAND_NAMES),
           *((f"shape_{b}", f"non-rigid {b.replace('_', '-')} Hz", "r") for b in BAND_NAMES),
           ("pose_in_range", "pose in real 99%", "s"), ("logscale_p95", "abs log-scale p95", "r"),
           ("shape_fd_ratio", "shape FD / floor", "r"), ("residual_ratio", "residual / real", "r"),
           ("out_of_frame", "out of frame", "s"), ("bound_engaged", "bound engaged", "s"))
PLOT_METRICS = (("ftd_20", "FTD-20 (vs real_test windows)", None), ("speed_ratio", "speed ratio", SPEED_RANGE),
                ("jerk_ratio", "jerk ratio", None), ("pose_0.1_0.5", "pose power 0.1-0.5 Hz ratio", BAND_RANGE),
                ("pose_6_12.5", "pose power 6-12.5 Hz ratio", BAND_RANGE),
                ("shape_6_12.5", "non-rigid power 6-12.5 Hz ratio", BAND_RANGE),
                ("pose_in_range", "share of pose changes in real 99%", (0.95, 1.0)),
                ("shape_fd_ratio", "shape FD / real floor", (0, 1.5)), ("out_of_frame", "share out of frame", (0, 0.01)))


def _cell(v, kind: str) -> str:
    if v is None:
        return "n/a"
    if not np.isfinite(v):
        return "nan"
    if kind == "fd":
        return f"{v:.1f}" if v < 1000 else f"{v:.3g}"
    if kind == "s":
        return f"{v:.3f}"
    return f"{v:.3g}"


def _fails(row: dict, minute: str) -> list[str]:
    return [k for k, c in row["checks"][minute].items() if not c["pass"]]


def write_report(out: Path, result: dict, info: dict, cli: Path | None) -> list[Path]:
    """long.md, long.json and the plots (metric vs minute; strips of frames drawn by ``headmotion render``)."""
    out.mkdir(parents=True, exist_ok=True)
    rows = result["rows"]
    js = {"meta": info, **{k: v for k, v in result.items() if k != "rows"}, "rules": RULES,
          "rows": {n: {k: v for k, v in r.items() if k != "strip"} for n, r in rows.items()}}
    (out / "long.json").write_text(json.dumps(js, indent=1, default=_json) + "\n")
    plots = [plot_metrics(out, result)]
    strip = plot_strips(out, result, cli)
    if strip:
        plots.append(strip)
    s = result["settings"]
    L = ["# Long-stream evaluation", "",
         f"- command: `{info['command']}`",
         f"- streams: {s['references']} real_test references x {s['seeds']} seeds per row, free-run for "
         f"{max(s['minutes'])} min (Python-only comparison models: {s['python_minutes']} min, their stated horizon)"
         + (" (**--quick**)" if s["quick"] else ""),
         (f"- crate models run in PyTorch (`training.models.generate`, `--python`: no bound count); reference rows and "
          "comparison models in Python" if info.get("python") else
          f"- crate models run through `{info.get('cli', 'headmotion')}`; reference rows and comparison models in Python"),
         f"- real reference: real_test ({result['real']['pieces']} pieces) for FTD, speed, pose changes and "
         f"residuals (at the longest real lag, {result['real']['lag_frames'] / FPS:.1f} s: {result['real']['lag_pieces']} "
         f"pieces, {result['real']['lag_pairs']} frame pairs)",
         f"- band-power reference: every real piece of >= 10 s of every split ({_band_line(result)}), each person "
         "weighted equally (see 'How much real people differ' below: the test split alone holds 3 such people)",
         f"- floor row: real_val scored the same way ({result['floor']['pieces']} pieces, lag "
         f"{result['floor']['lag_frames'] / FPS:.1f} s); its band ratios: the val people with pieces of >= 10 s "
         f"({result['floor'].get('band_people', 0)}) against the band reference without them; shape-FD floor (change "
         f"of the shape features, real_val vs real_test pairs, N {min(result['n_shape'], 10**9)}): {result['shape_fd_floor']:.3f}",
         f"- real 99% ranges of the change from the reference: log-scale {result['ranges']['logscale'][0]:+.3f}.."
         f"{result['ranges']['logscale'][1]:+.3f}, roll {np.degrees(result['ranges']['roll'][0]):+.1f}.."
         f"{np.degrees(result['ranges']['roll'][1]):+.1f} deg, translation 0..{result['ranges']['trans'][1]:.3f} IOD",
         f"- frozen Tier A sha256 `{info['frozen_sha256']}`",
         f"- time: {result['timing']['total_s']:.0f} s in all ({json.dumps(result['timing'])})", "",
         "At minute m the analysed segment is the 20 s (500 frames) ending at frame 1500 m; FTD-8/20 at equal N "
         f"({result['n_ftd'][8]} / {result['n_ftd'][20]} windows per side). Ratios are generated / real_test "
         "(ideal 1). Bands: Welch, 10-s segments (0.1 Hz resolution). `bound engaged` (semantic models: share of "
         "character-frames over the whole stream, counted by the crate) is n/a for landmark models and "
         "format reports its bounds (the semantic state, weights v2).", "",
         "## Pass rules (METRICS.md, Long-horizon drift)", ""]
    L += [f"- `{k}`: {v}" for k, v in RULES.items()]
    L += ["", "Margins: distance to the nearer bound (positive = inside). `bands`: the smallest log distance of a band "
          "cell (the median stream) to the nearer quartile of the real people (see 'Band rule' below; -inf for a "
          "frozen row).", "",
          "## Verdict", "", "| row | horizon | passes | failing rules (minutes) |", "|---|---|---|---|"]
    for n, r in rows.items():
        fails = {}
        for m in r["checks"]:
            for k in _fails(r, m):
                fails.setdefault(k, []).append(m)
        g = r.get("growth")
        if g is not None and not g["pass"]:
            fails["ftd_20_growth"] = [f"x{g['ratio']:.2f}"]
        hz = "-" if r.get("horizon_min") is None else f"{r['horizon_min']} min"
        L.append(f"| {n} | {hz} | {'**yes**' if passes(r) else 'no'} | "
                 + (", ".join(f"{k} ({', '.join(v)})" for k, v in fails.items()) or "none") + " |")
    for m in s["minutes"]:
        mk = str(m)
        L += ["", f"## Minute {m}", "", "| row | " + " | ".join(c[1] for c in COLUMNS) + " |",
              "|---|" + "---|" * len(COLUMNS)]
        for n, r in rows.items():
            if mk not in r["minutes"]:
                L.append(f"| {n} | " + " | ".join(["-"] * len(COLUMNS)) + " |")
                continue
            v = r["minutes"][mk]
            L.append(f"| {n} | " + " | ".join(_cell(v.get(k), kind) for k, _, kind in COLUMNS) + " |")
        L += ["", f"Rules at minute {m}, pass/fail (margin):", "", "| row | " + " | ".join(RULES) + " |",
              "|---|" + "---|" * len(RULES)]
        for n, r in rows.items():
            if mk not in r["checks"]:
                continue
            c = r["checks"][mk]
            cells = [f"{'pass' if c[k]['pass'] else '**fail**'} ({c[k]['margin']:+.3g})" for k in RULES if k in c]
            g = r.get("growth")
            cells.append("-" if g is None or m != max(s["minutes"]) else
                         f"{'pass' if g['pass'] else '**fail**'} ({g['margin']:+.3g})")
            L.append(f"| {n} | " + " | ".join(cells) + " |")
    L += band_rule_section(result)
    L += _spread_section(result)
    L += ["", "## Plots", ""] + [f"![{p.stem}]({p.name})" for p in plots]
    (out / "long.md").write_text("\n".join(L) + "\n")
    return plots


GROUP_LABELS = {"pose": "pose", "nonrigid": "non-rigid", "x": "x", "y": "y", "logscale": "log-scale", "roll": "roll"}


def _glabel(g: str) -> str:
    return GROUP_LABELS.get(g, g.replace("mode", "mode "))


def band_rule_section(result: dict) -> list[str]:
    """The band rule of METRICS.md: per minute, every row's median over its streams of each band and
    signal (x the mean real person), bold where it lies outside the real people's interquartile range, the
    quartiles above; then how many cells pass against all people and against the people outside train."""
    rules = result.get("band_rules") or {}
    if "all" not in rules:
        return []
    ra = rules["all"]
    groups, bands = ra["groups"], ra["bands"]
    mins = result["settings"]["minutes"]
    ro = rules.get("outside_train")
    L = ["", "## Band rule (METRICS.md): the median stream inside the real people's interquartile range", "",
         f"Each real person with pieces of >= 10 s ({len(ra['people'])} people: every split) is the mean of their pieces "
         "(Welch 10-s segments, each piece normalised from its first frame); every person weighs the same. A "
         "band and signal passes when the median over a row's streams (each stream's 20-s segment at that "
         "minute) lies inside the people's 25-75% range. Values are in units of the mean real person's power "
         "(the mean ratios of the tables above are diagnostics). Pooled pose = the mean over x, y, log-scale "
         "and roll of the per-signal ratios; non-rigid = the canonical shape's power summed over coordinates; "
         "modes = the leading frozen Tier A shape modes. The floor row is the median over its people (the "
         "judged split's other side) against the other people."
         + (f" Beside it, the same rule against the {len(ro['people'])} people outside train." if ro else ""), ""]
    hdr = "| row | band | " + " | ".join(_glabel(g) for g in groups) + " |"
    sep = "|---|---|" + "---|" * len(groups)
    for m in mins:
        L += [f"### Minute {m}", "", hdr, sep]
        for i, b in enumerate(bands):
            L.append(f"| *real IQR* | {b.replace('_', '-')} Hz | " + " | ".join(
                f"{ra['q25'][i][j]:.2g}-{ra['q75'][i][j]:.2g}" for j in range(len(groups))) + " |")
        for n, r in result["rows"].items():
            v = r["minutes"].get(str(m)) or {}
            cells = v.get("band_rule")
            if not cells:
                continue
            for b in bands:
                row = []
                for g in groups:
                    c = cells.get(f"{g}_{b}")
                    if c is None:
                        row.append("-")
                        continue
                    t = _cell(c["value"], "r")
                    row.append(t if c["pass"] else f"**{t}**")
                L.append(f"| {n} | {b.replace('_', '-')} Hz | " + " | ".join(row) + " |")
        L.append("")
    loo = result.get("band_leave_one_out") or {}
    if loo:
        ins = sorted(v["inside"] for v in loo.values())
        tot = next(iter(loo.values()))["total"]
        L += [f"Leave one person out (each of the {len(loo)} people against the other people's quartiles): cells "
              f"inside per person median {ins[len(ins) // 2]}/{tot}, range {ins[0]}-{ins[-1]}; "
              f"{sum(i == tot for i in ins)} people pass every cell. One real person is not a typical person: a "
              "single person sits outside the middle half on about half the cells; the rule asks a model for the "
              "median over its streams, a typical person.", ""]
    L += ["Cells inside the interquartile range, per minute (all people / people outside train):", "",
          "| row | " + " | ".join(f"minute {m}" for m in mins) + " |", "|---|" + "---|" * len(mins)]
    for n, r in result["rows"].items():
        cells = []
        for m in mins:
            v = r["minutes"].get(str(m)) or {}
            a, o = v.get("band_rule_summary"), v.get("band_rule_outside_train_summary")
            if a is None:
                cells.append("-")
                continue
            t = f"{a['inside']}/{a['total']}" + (" pass" if a["pass"] else "")
            if o is not None:
                t += f" / {o['inside']}/{o['total']}" + (" pass" if o["pass"] else "")
            cells.append(t)
        L.append(f"| {n} | " + " | ".join(cells) + " |")
    return L


def _band_line(result: dict) -> str:
    b = result.get("band_reference") or {}
    return f"{b.get('band_pieces', '?')} pieces, {b.get('band_seconds', 0):.0f} s, {b.get('band_people', '?')} people"


def outside_spread(m: dict, spread: dict) -> list[str]:
    """The band keys of a minute's metrics that lie outside (or are missing from) the real 5-95%
    split-half interval of :func:`band_spread`."""
    bands = spread.get("bands") or {}
    return [k for k in BAND_KEYS if k in bands
            and not (np.isfinite(m.get(k, np.nan)) and bands[k][0] <= m[k] <= bands[k][2])]


def inside_spread(m: dict, spread: dict) -> tuple[int, int]:
    """How many of a minute's 8 band ratios lie inside the real 5-95% split-half interval (diagnostic),
    and of how many."""
    n = len(spread.get("bands") or {})
    return n - len(outside_spread(m, spread)), n


def _spread_section(result: dict) -> list[str]:
    """The report's account of how much real people differ in band power, and each row against it."""
    sp = result.get("band_spread") or {}
    if not sp.get("splits"):
        return []
    L = ["", "## How much real people differ in band power", "",
         f"The band reference holds {sp['people']} people. Split them at random into two person-disjoint halves "
         f"of {sp['half']} ({sp['splits']} splits) and divide one half's band powers by the other's: the former "
         f"ratio rule [{BAND_RANGE[0]}, {BAND_RANGE[1]}] holds on all 8 pooled bands in **{100 * sp['pass_rate']:.1f}%** "
         "of the splits. Real people differ in slow head motion by an order of magnitude (talk-show hosts against "
         "read speech), which is why the band rule now asks where a row sits among the people (the interquartile "
         "rule above) instead of a ratio of means; the mean ratios and this split-half spread stay as diagnostics.", "",
         "| band | real split-half 5% | median | 95% |", "|---|---|---|---|"]
    for k in BAND_KEYS:
        lo, md, hi = sp["bands"][k]
        L.append(f"| {k.replace('shape_', 'non-rigid ').replace('pose_', 'pose ').replace('_', '-')} Hz | "
                 f"{lo:.2f} | {md:.2f} | {hi:.2f} |")
    mins = result["settings"]["minutes"]
    L += ["", "Band ratios inside the real 5-95% split-half interval (of 8), per minute:", "",
          "| row | " + " | ".join(f"minute {m}" for m in mins) + " |", "|---|" + "---|" * len(mins)]
    for n, r in result["rows"].items():
        cells = []
        for m in mins:
            v = r["minutes"].get(str(m))
            if v is None:
                cells.append("-")
                continue
            i, t = inside_spread(v, sp)
            out = outside_spread(v, sp)
            cells.append(f"{i}/{t}" + (f" (out: {', '.join(o.replace('shape_', 'nr ').replace('pose_', 'pose ').replace('_', '-') for o in out)})" if out else ""))
        L.append(f"| {n} | " + " | ".join(cells) + " |")
    return L


def _json(o):
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)


def plot_metrics(out: Path, result: dict) -> Path:
    """Each metric against minutes, one line per row, the real floor as a dashed line, the pass band shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    mins = result["settings"]["minutes"]
    fig, axs = plt.subplots(3, 3, figsize=(15, 11))
    for ax, (k, title, band) in zip(axs.ravel(), PLOT_METRICS):
        if band is not None:
            ax.axhspan(band[0], band[1], color="tab:green", alpha=0.12, label="pass band")
        for n, r in rows.items():
            ms = [m for m in mins if str(m) in r["minutes"]]
            v = [r["minutes"][str(m)].get(k, np.nan) for m in ms]
            if r["kind"] == "real":
                ax.axhline(v[0], color="k", ls="--", lw=1.5, label=n)
                continue
            if ax.get_yscale() == "log" or k in ("ftd_20", "jerk_ratio", "speed_ratio", "shape_fd_ratio") \
                    or k.startswith(("pose_0", "pose_6", "shape_6")):
                v = [max(x, 1.1e-4) if np.isfinite(x) else x for x in v]
            ax.plot(ms, v, marker="o", lw=1.2, ls="-" if r["kind"] == "model" else ":", label=n)
        ax.set_xscale("log"); ax.set_xticks(mins, [str(m) for m in mins]); ax.set_xlabel("minute")
        ax.set_title(title, fontsize=10)
        if k in ("ftd_20", "jerk_ratio", "speed_ratio", "shape_fd_ratio") or k.startswith(("pose_0", "pose_6", "shape_6")):
            ax.set_yscale("log")
            if k != "ftd_20":
                ax.set_ylim(bottom=1e-4)  # static rows sit at ~1e-30: drawn at the bottom edge
    axs[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("Long streams vs real people (green: pass band; dashed: real_val vs real_test)")
    fig.tight_layout()
    p = out / "long_metrics.png"
    fig.savefig(p, dpi=80); plt.close(fig)
    return p


def plot_strips(out: Path, result: dict, cli: Path | None) -> Path | None:
    """One strip per row of stream 0 at 0 s, 1, 10, 30, 60 min, drawn by ``headmotion render``; the strips
    are stacked with labels into long_strips.png (single strips in strips/)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if cli is None:
        return None
    d = out / "strips"
    d.mkdir(exist_ok=True)
    made = []
    for n, r in result["rows"].items():
        st = r.get("strip")
        if st is None or not np.isfinite(st).all():
            continue
        safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in n)
        npy, png = d / f"{safe}.npy", d / f"{safe}.png"
        np.save(npy, np.asarray(st, np.float32))
        p = subprocess.run([str(cli), "render", "--frames", str(npy), "--out", str(png)], capture_output=True, text=True)
        npy.unlink()
        if p.returncode == 0:
            labels = ["0 s"] + [f"{m} min" for m in STRIP_MINUTES[1:] if str(m) in r["minutes"]]
            made.append((n, png, labels))
    if not made:
        return None
    fig, axs = plt.subplots(len(made), 1, figsize=(10, 1.7 * len(made)), squeeze=False)
    for ax, (n, png, labels) in zip(axs[:, 0], made):
        img = plt.imread(png)
        ax.imshow(img); ax.set_xticks([(i + 0.5) * img.shape[1] / len(labels) for i in range(len(labels))], labels, fontsize=8)
        ax.set_yticks([]); ax.set_ylabel(n, fontsize=8, rotation=0, ha="right", va="center")
    fig.tight_layout()
    p = out / "long_strips.png"
    fig.savefig(p, dpi=90); plt.close(fig)
    return p
