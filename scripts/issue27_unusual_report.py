"""Issue 27 item 5: faces unlike the mean face (role: the figure and the tables of the report).

``python scripts/issue27_unusual_report.py [--dir reports/issue27/unusual-faces]``

Reads ``measure.json`` (``scripts/issue27_unusual_faces.py``; plus the rows of ``extra*/measure.json``, further
runs with their own ``--out``), ``refs.npz`` and the kept frames
``frames_today.npz`` / ``frames_modes_from_a0.npz``; writes ``unusual_faces.png`` (the drift of modes 1 and 2
towards the mean face over 10 minutes per group, today and with the fix, and a turned face at minute 0, 1
and 10), ``tables.md`` (every row and group of measure.json), which report.md quotes, and
``real_logscale.json`` (the real |log-scale| p95 at the same lag per split, the real mean mode change) and
``numbers.json`` (every number of the report in one file: the merged rows and the real references).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "reports" / "issue27" / "unusual-faces"
GROUPS = ("unusual", "synthetic", "typical", "turned")
COLORS = {"unusual": "tab:red", "synthetic": "tab:purple", "typical": "tab:green", "turned": "tab:orange"}
STRIP_FACE = "test:grid_c yaw+"
PARTS = ((0, 17, False), (17, 22, False), (22, 27, False), (27, 31, False), (31, 36, False), (36, 42, True),
         (42, 48, True), (48, 60, True), (60, 68, True))


def draw_face(ax, pts, color, lw=1.2):
    p = np.asarray(pts).reshape(68, 2)
    for a, b, closed in PARTS:
        q = p[a:b]
        if closed:
            q = np.r_[q, q[:1]]
        ax.plot(q[:, 0], q[:, 1], color=color, lw=lw)


def fmt(v, nd=3):
    if v is None:
        return "-"
    if isinstance(v, list):
        return " / ".join(fmt(x, 2) for x in v)
    return f"{v:.{nd}f}"


def _pull(x: dict, tag: str, g: str):
    """The pull slopes at ``tag``; the turned group's mode 3 is left out (its a_0 hardly varies: no slope)."""
    v = x["pull"].get(tag)
    return None if v is None else (v[:2] + [None] if g == "turned" else v)


def tables(res: dict) -> list[str]:
    L = []
    L.append("| row | group | streams | pose in real 99% (test ranges) | pose in 99% (train ranges) | "
             "log-scale / roll / trans in (train) | abs log-scale p95 | residual / real | retrieval @40 (real) | "
             "retrieval @1 min | retained a1 / a2 / a3 @1 min | pull slope a1 / a2 / a3 @1 min | bound engaged | "
             "engaged any mode (kept frames) |")
    L.append("|" + "---|" * 14)
    for row, r in res["rows"].items():
        for g in GROUPS:
            x = r["groups"].get(g)
            if x is None:
                continue
            a = x["all"]
            L.append(f"| {row} | {g} | {x['streams']} | {fmt(a['pose_in_range'])} | {fmt(a.get('pose_in_range_train'))} | "
                     f"{fmt(a.get('pose_in_logscale_train'))} / {fmt(a.get('pose_in_roll_train'))} / "
                     f"{fmt(a.get('pose_in_trans_train'))} | {fmt(a['logscale_p95'])} | {fmt(a['residual_ratio'], 2)} | "
                     f"{fmt(x['retrieval_40'], 2)} ({fmt(x.get('retrieval_40_real'), 2)}) | {fmt(x.get('retrieval_m1'), 2)} | "
                     f"{fmt(x['retained'].get('m1'))} | {fmt(_pull(x, 'm1', g))} | {fmt(x['engaged'], 4)} | "
                     f"{fmt(x['engaged_kept']['any_mode'], 4)} |")
    return L


def last_minute(res: dict) -> list[str]:
    L = ["| row | group | pose in 99% (train ranges), last 20 s | abs log-scale p95, last 20 s | residual / real, last 20 s | "
         "retained a1 / a2 / a3 @10 min | pull slope a1 / a2 / a3 @10 min |", "|" + "---|" * 7]
    for row, r in res["rows"].items():
        if r.get("minutes", 10) != 10:
            continue
        for g in GROUPS:
            x = r["groups"].get(g)
            if x is None:
                continue
            a = x["last"]
            L.append(f"| {row} | {g} | {fmt(a.get('pose_in_range_train'))} | {fmt(a['logscale_p95'])} | "
                     f"{fmt(a['residual_ratio'], 2)} | {fmt(x['retained'].get('m10'))} | {fmt(_pull(x, 'm10', g))} |")
    return L


def per_ref(res: dict, row: str) -> list[str]:
    r = res["rows"].get(row)
    if r is None:
        return []
    L = [f"Per reference, `{row}` (both seeds, all kept frames): pose in the real 99% range (test split ranges), abs log-scale p95, "
         "a_1..3 / sigma at the start and the mean at the end.", "",
         "| reference | group | pose in 99% (test) | log-scale / roll / trans in (test) | abs log-scale p95 | a1..3 / sigma start | a1..3 / sigma end | engaged |",
         "|" + "---|" * 8]
    for name, x in r["refs"].items():
        L.append(f"| {name} | {x['group']} | {fmt(x['pose_in_range'])} | {fmt(x['logscale'])} / {fmt(x['roll'])} / "
                 f"{fmt(x['trans'])} | {fmt(x['logscale_p95'])} | {fmt(x['a0_sigma'])} | {fmt(x['a_end_sigma'])} | "
                 f"{fmt(x['engaged'], 4)} |")
    return L


def real_logscale(lag: int) -> dict:
    """|log-scale| p95 of the real change at ``lag`` frames per split (every frame pair ``lag`` apart, as
    ``longeval.real_stats`` pairs them), and the number of people with a piece that long."""
    sys.path.insert(0, str(ROOT))
    from training import evaluate as EV
    from training import longeval as LE

    real = EV.load_real(None, None)
    out = {}
    for name, ps in (("train", real.train), ("val", real.val), ("test", real.test), ("every split", real.every())):
        v, people = [], set()
        for p in ps:
            if len(p) > lag:
                lm = p.landmarks.astype(np.float64)
                v.append(LE.pose_change(lm[lag:][:, None], lm[:-lag])["logscale"])
                people.add(p.person)
        v = np.abs(np.concatenate(v))
        out[name] = {"p95": float(np.percentile(v, 95)), "people": len(people), "pairs": int(len(v))}
    # the mean change of a_1..3 / sigma 20 s apart (every split, every person weighing the same): where real
    # faces go on average (0 = no common direction)
    from training import data
    from training import state as S

    fm = S.FaceModel.load()
    per = {}
    for p in real.every():
        if len(p) > 500:
            a = fm.encode_seq(data.normalise(p.landmarks, data.fit_norm(p.landmarks[0])).reshape(len(p), -1)[None]
                              .astype(np.float64))[0][:, S.POSE:S.POSE + 3] / np.sqrt(fm.lam[:3])
            per.setdefault(p.person, []).append(a[500:] - a[:-500])
    m = np.array([np.concatenate(v).mean(0) for v in per.values()])
    out["mean_mode_change_20s"] = {"mean": [float(x) for x in m.mean(0)], "people": len(per),
                                   "sd_over_people": [float(x) for x in m.std(0)]}
    return out


def aligned(p, ref):
    """Similarity-Procrustes of frame ``p`` onto ``ref`` (68, 2): the shape change alone, pose removed."""
    a = p[:, 0] + 1j * p[:, 1]
    r = ref[:, 0] + 1j * ref[:, 1]
    ac, rc = a - a.mean(), r - r.mean()
    k = np.vdot(ac, rc) / np.vdot(ac, ac)
    z = k * ac + r.mean()
    return np.stack([z.real, z.imag], -1)


def knees(d: Path) -> list[str]:
    """How near the bound's mode knees each group's references start: the largest |a_k| / sqrt(lambda_k) over
    the 24 modes, and the largest a_k / knee_k (the knee on a_k's side; 1 = at the knee)."""
    sys.path.insert(0, str(ROOT))
    from training import state as S

    fm = S.FaceModel.load()
    z = np.load(d / "refs.npz")
    a = z["a"]
    sig = np.abs(a) / np.sqrt(fm.lam)
    lo, hi = fm.lo[S.POSE:], fm.hi[S.POSE:]
    frac = np.where(a >= 0, a / hi, a / lo)
    L = ["| group | references | largest abs(a_k) / sigma_k (mode) | largest a_k / knee_k (mode) |", "|---|---|---|---|"]
    knees.data = {}
    for g in ("unusual", "synthetic", "typical"):
        m = z["group"] == g
        i, j = np.unravel_index(np.argmax(sig[m]), sig[m].shape)
        i2, j2 = np.unravel_index(np.argmax(frac[m]), frac[m].shape)
        knees.data[g] = {"max_sigma": float(sig[m][i, j]), "mode": int(j + 1), "ref": str(z["name"][m][i]),
                         "max_knee_share": float(frac[m][i2, j2]), "knee_mode": int(j2 + 1), "knee_ref": str(z["name"][m][i2])}
        L.append(f"| {g} | {int(m.sum())} | {sig[m][i, j]:.2f} (mode {j + 1}, {z['name'][m][i]}) | "
                 f"{frac[m][i2, j2]:.2f} (mode {j2 + 1}, {z['name'][m][i2]}) |")
    return L


def spread(res: dict) -> list[str]:
    """How much the faces still differ at the end: the spread over references of a_1..3 / sigma at the start
    and at the end of the stream (mean of 2 seeds), and the mean end value (where the faces go)."""
    L = ["| row | sd over references of a1 / a2 / a3 (sigma) at the start | ... at the end | mean at the end | "
         "mean of end - start |", "|---|---|---|---|---|"]
    for row, r in res["rows"].items():
        if r.get("minutes", 10) != 10:
            continue
        a0 = np.array([v["a0_sigma"] for v in r["refs"].values()])
        a1 = np.array([v["a_end_sigma"] for v in r["refs"].values()])
        L.append(f"| {row} | {fmt(list(a0.std(0)))} | {fmt(list(a1.std(0)))} | {fmt(list(a1.mean(0)))} | "
                 f"{fmt(list((a1 - a0).mean(0)))} |")
    return L


def figure(res: dict, d: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(14, 9))
    gs = fig.add_gridspec(2, 6, height_ratios=[1.15, 1])
    rows = [("today", "o", "today"), ("modes from a0/2", "s", "mode_origin 0.5"), ("modes from a0", "^", "mode_origin 1")]
    real = res["real_pull"]["all people"].get("20s", {}).get("slope")
    for j in range(2):
        ax = fig.add_subplot(gs[0, 2 * j:2 * j + 2])
        for row, mk, lab in rows:
            r = res["rows"].get(row)
            if r is None:
                continue
            for g in ("unusual", "synthetic", "typical"):
                pts = np.array([(v["a0_sigma"][j], v["a_end_sigma"][j]) for v in r["refs"].values() if v["group"] == g])
                ax.scatter(pts[:, 0], pts[:, 1], marker=mk, s=28, color=COLORS[g], alpha=0.85,
                           facecolors="none" if row != "today" else COLORS[g],
                           label=f"{g}, {lab}" if j == 0 else None)
        lim = np.array([-5, 5])
        ax.plot(lim, lim, "k-", lw=0.7)
        ax.axhline(0, color="k", lw=0.4, ls="--")
        if real:
            ax.plot(lim, (1 + real[j]) * lim, color="tab:blue", ls=":", lw=1.2,
                    label="real people, 20 s later (slope %.2f)" % real[j] if j == 0 else None)
        ax.set_xlim(*lim)
        ax.set_ylim(-3.5, 3.5)
        ax.set_xlabel(f"a{j + 1} at the start / sigma")
        ax.set_ylabel(f"a{j + 1} at the end / sigma (mean of 2 seeds)")
        ax.set_title(f"mode {j + 1} ({'yaw' if j == 0 else 'pitch'}): diagonal = keeps its face, flat = pulled", fontsize=10)
        if j == 0:
            ax.legend(fontsize=6.5, loc="upper left", ncol=1)
    ax = fig.add_subplot(gs[0, 4:6])
    rr = [r for r in ("today", "today + slow", "modes from a0/2", "modes from a0/2 + slow", "modes from a0",
                      "modes from a0 + slow") if r in res["rows"]]
    xs = np.arange(len(rr))
    for k, g in enumerate(("unusual", "synthetic", "typical")):
        v = [res["rows"][r]["groups"][g]["pull"].get("m1", [np.nan])[0] for r in rr]
        v2 = [res["rows"][r]["groups"][g]["pull"].get("m1", [np.nan, np.nan])[1] for r in rr]
        ax.bar(xs + 0.27 * (k - 1), v, 0.25, color=COLORS[g], label=f"{g}: mode 1 (bar), mode 2 (tick)")
        ax.scatter(xs + 0.27 * (k - 1), v2, color="k", marker="_", s=120, zorder=3)
    if real:
        ax.axhspan(min(real[:2]), max(real[:2]), color="tab:blue", alpha=0.15,
                   label=f"real people 20 s: {real[1]:.2f} (mode 2) .. {real[0]:.2f} (mode 1)")
    ax.axhline(-1, color="k", lw=0.6)
    ax.axhline(0, color="k", lw=0.4)
    ax.set_xticks(xs, [r.replace("modes from a0/2", "m.o. 0.5").replace("modes from a0", "m.o. 1").replace(" + ", "\n+ ")
                       for r in rr], fontsize=8)
    ax.set_ylabel("slope of a(1 min) - a(0) on a(0)")
    ax.set_title("pull at 1 min (-1: every face ends as one face)", fontsize=10)
    ax.legend(fontsize=6.5, loc="lower right")
    z = np.load(d / "refs.npz")
    names = list(z["name"])
    for k, (row, tag, col) in enumerate((("today", "today", "tab:red"), ("modes from a0", "modes_from_a0", "tab:blue"))):
        f = d / f"frames_{tag}.npz"
        if not f.exists() or STRIP_FACE not in names:
            continue
        fr = np.load(f)
        idx = list(fr["names"]).index(STRIP_FACE)
        ax = fig.add_subplot(gs[1, 3 * k:3 * k + 3])
        ref = z["refs"][names.index(STRIP_FACE)].reshape(68, 2).astype(np.float64)
        base = ref.copy()
        frames = [ref, aligned(fr["x"][idx, 1].astype(np.float64), ref), aligned(fr["x"][idx, 2].astype(np.float64), ref)]
        for i, (p, lab) in enumerate(zip(frames, ("minute 0 (the reference)", "minute 1", "minute 10"))):
            off = np.array([0.55 * i, 0.0])
            if i:
                draw_face(ax, base + off, "0.75", lw=0.8)
            draw_face(ax, p + off, "k" if i == 0 else col)
            ax.text(0.5 + 0.55 * i, 0.8, lab, ha="center", va="top", fontsize=9)
        ax.set_aspect("equal")
        ax.invert_yaxis()
        ax.axis("off")
        ax.set_title(f"'{STRIP_FACE}' (+2 sigma yaw), {'today' if row == 'today' else 'mode_origin 1'}: "
                     "pose removed, grey = the reference", fontsize=10)
    fig.tight_layout()
    out = d / "unusual_faces.png"
    fig.savefig(out, dpi=105)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default=str(OUT))
    args = ap.parse_args(argv)
    d = Path(args.dir)
    res = json.loads((d / "measure.json").read_text())
    res["commands"] = [res["command"]]
    for extra in sorted(d.glob("extra*/measure.json")):   # rows of further runs (same references, own --out)
        ex = json.loads(extra.read_text())
        res["commands"].append(ex["command"])
        res["rows"].update(ex["rows"])
    png = figure(res, d)
    cache = d / "real_logscale.json"
    rl = json.loads(cache.read_text()) if cache.exists() else {}
    if rl.get("lag_frames") != res["lag_frames"]:
        rl = {"lag_frames": res["lag_frames"], "splits": real_logscale(res["lag_frames"])}
        cache.write_text(json.dumps(rl, indent=1) + "\n")
    rl = rl["splits"]
    mc = rl.pop("mean_mode_change_20s", None)
    L = ["# Tables (written by `python scripts/issue27_unusual_report.py` from measure.json)", "",
         "Measured by " + ", ".join(f"`{c}`" for c in res.get("commands", [res["command"]])) + ". Real 99% ranges of the change from the reference at the longest lag "
         f"({res['lag_frames']} frames): test split (longeval's) {json.dumps({k: [round(x, 3) for x in v] for k, v in res['real_ranges'].items()})}; "
         f"train people {json.dumps({k: [round(x, 3) for x in v] for k, v in res['real_ranges_train'].items()})}. "
         f"Real residual at that lag {res['real_residual']:.4f} IOD.", "",
         "Real abs log-scale p95 at that lag (real_logscale.json): " + "; ".join(
             f"{k} {v['p95']:.3f} ({v['people']} people)" for k, v in rl.items()), "",
         ("Real mean change of a1 / a2 / a3 (sigma) 20 s later, every person weighing the same "
          f"({mc['people']} people with pieces > 20 s): {fmt(mc['mean'])} (sd over people {fmt(mc['sd_over_people'])})"
          if mc else ""), "",
         "Real pull (slope of a(t+L) - a(t) on a(t), modes 1-3; every split's pieces): " + "; ".join(
             f"{k}: {fmt(v['slope'])} ({v['pairs']} pairs)" for k, v in res["real_pull"]["all people"].items()), "",
         "## Whole streams (all kept frames)", "", *tables(res), "", "## The last 20 s of the 10-minute rows", "",
         *last_minute(res), "", "## Where the faces go (10-minute rows, every reference)", "", *spread(res), "",
         "## How near the mode knees the references start", "", *knees(d), "",
         "## Per reference", "", *per_ref(res, "today"), "", *per_ref(res, "modes from a0/2"), "", *per_ref(res, "modes from a0"), ""]
    (d / "tables.md").write_text("\n".join(L) + "\n")
    # every number in one file: the merged rows, the real references, the knee approach
    allnum = {**res, "real_logscale": rl, "real_mean_mode_change_20s": mc, "knees": knees.data}
    (d / "numbers.json").write_text(json.dumps(allnum) + "\n")
    print(f"wrote {png} and {d / 'tables.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
