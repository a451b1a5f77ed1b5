"""Evaluation suite: scores generators against real head motion and writes a report (``../shared/docs/METRICS.md``).

Commands (run from the repository root with the ``.venv`` of ``training/setup.sh``)::

    python -m training.evaluate --models A.safetensors name=B.safetensors --frames 40 80 --replicates 10 \\
        --out reports/NAME [--test-data DIR] [--quick] [--tier-c] [--baselines static,procedural,...]
    python -m training.evaluate long --out reports/NAME [--models NAME=PATH ...] [--minutes 1 10 30 60]
        [--references 16] [--seeds 2] [--quick]                           # long streams vs real people
    python -m training.evaluate ladder --out reports/ladder [--quick]     # disturbance ladder on real data
    python -m training.evaluate freeze                                    # refit the frozen Tier A transforms

Protocol. Every replicate ``r`` (seeds 0..R-1) draws fresh real_test windows of ``1 + max(T)`` frames
(normalised from their frame 0, as ``training.data.eval_windows`` does), generates ``max(T)`` frames from each
window's frame 0 with every generator (fresh generator noise, seed r), and for each T scores frames T-39..T of
each against the same frames of the real windows, at equal N. The reference rows are always there:
``real (val vs test)`` (real_val windows scored the same way: the floor), ``static`` (frame 0 repeated) and
the procedural head bobs of ``training.procedural`` (amplitude-matched to real_train: head only, with a
talking mouth, with mouth and detector-like jitter). Table values are ``mean +- 1.96 std / sqrt(R)``.
APD (100 references x 10 generations) and the cheap 60-s view of the long-horizon rules (100 references x 3
seeds x 1,500 frames, the 20 s ending at minute 1 judged against real people by ``training.longeval``, the
same rules as ``evaluate long``) run once per generator; APD's +- is over references.

Frozen inputs, their sha256 printed with every report: ``assets/eval/frozen_tier_a.npz`` (PCA, z-score and
FTD stds fitted on real_train), ``assets/eval/procedural_amplitudes.json``,
``assets/eval/motion_encoder.safetensors`` (Tier B, ``training.encoder``).

This module runs the protocol, writes the report and owns the command line; the real data, the frozen
inputs and the rows are ``training.eval_inputs``, Tier C ``training.tier_c``, the disturbance ladder
``training.ladder``, the long streams ``training.longeval`` (and their report ``training.long_report``).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import long_report as LR
from . import longeval as LE
from . import metrics as M
from . import procedural as P
from .eval_inputs import (  # noqa: F401  (RealData, Row, draw_windows: the API of this module too)
    AMP_PATH, BASELINES, FROZEN_PATH, METRIC_INFO, REAL_FLOOR, ROOT, SCORE, EvaluateError, RealData, Row,
    baseline_rows, draw_windows, freeze, load_frozen, load_real, model_row, model_spec, safe_generate, split_options)
from .ladder import ladder, write_ladder
from .tier_c import tier_c, tier_c_available

TABLE1 = ("fld_frame", "t_fld", "ftd_40", "fmd_e")
TABLE2 = ("ftd_8", "ftd_20", "ftd_40")
DYNAMICS = ("speed_ratio", "frac_static", "late_early_ratio", "accel_ratio", "jerk_ratio", "hf_share",
            "spectrum_lsd_db", "band_0.5_2_ratio", "band_2_6_ratio", "band_6_12.5_ratio", "sf_ratio_1",
            "sf_ratio_4", "sf_ratio_16", "sf_slope", "roll_kurtosis", "fvmd_lm", "diversity_ratio",
            "identity_residual", "retrieval_top1")


# ------------------------------------------------------------------------------------- settings
@dataclass
class Settings:
    """Sizes of one evaluation run (``--quick`` shrinks them)."""

    frames: tuple = (40, 80)
    replicates: int = 10
    n: int = 600
    apd_refs: int = 100
    apd_gens: int = 10
    drift_refs: int = 100
    drift_seeds: int = 3
    drift_frames: int = 1500
    tier_c: bool = False
    tier_c_clips: int = 32
    tier_c_stride: int = 10
    quick: bool = False

    @classmethod
    def quick_mode(cls, frames, replicates) -> "Settings":
        return cls(frames=tuple(frames), replicates=min(replicates, 3), n=250, apd_refs=30, apd_gens=5,
                   drift_refs=16, drift_seeds=1, drift_frames=1500, quick=True)


# ------------------------------------------------------------------------------------ evaluation
def evaluate(rows: list[Row], real: RealData, frozen: M.FrozenTierA, enc, st: Settings, log=print) -> dict:
    """Runs the protocol of the module doc; returns the report dictionary (what report.json holds)."""
    from tqdm import tqdm

    from . import encoder as E

    res: dict = {REAL_FLOOR: {"kind": "real", "frames": {}}}
    for r in rows:
        res[r.name] = {"kind": r.kind, "meta": r.meta, "frames": {}}
    reference: dict = {}
    curves: dict = {"spectra": {}, "speed": {}, "strip": {}}
    timing: dict = {}
    tc_sets: dict = {}
    tmax = max(st.frames)
    per = {t: {name: [] for name in res} for t in st.frames}
    ref_vals = {t: [] for t in st.frames}
    t0 = time.time()
    gen_s = 0.0
    for rep in tqdm(range(st.replicates), desc="replicates", mininterval=5, file=sys.stderr):
        # one draw of windows of 1 + max(T) frames and one generation of max(T) frames per replicate;
        # the setting "T generated frames" scores frames T-39..T of them
        win, who = draw_windows(real.test, tmax + 1, st.n, seed=1000 + rep)
        vwin, vwho = draw_windows(real.val, tmax + 1, st.n, seed=500000 + rep)
        refs = win[:, 0]
        sets = {REAL_FLOOR: (vwin, vwho)}
        tg = time.time()
        for r in rows:
            sets[r.name] = (np.concatenate([refs[:, None], safe_generate(r, refs, tmax, seed=rep, log=log)], 1), who)
        gen_s += time.time() - tg
        for t in st.frames:
            sl = slice(t + 1 - min(SCORE, t), t + 1)
            rp = M.prepare(win[:, sl], frozen)
            rs = M.real_stats(rp, refs, frozen, seed=rep, labels=who)
            ref_vals[t].append(M.real_reference_values(rs))
            remb = enc.embed(rp) if enc is not None and min(SCORE, t) == E.WINDOW else None
            for name, (x, lab) in sets.items():
                sc = x[:, sl]
                fin = np.isfinite(sc).all()
                pr = M.prepare(sc, frozen) if fin else sc
                m = M.tier_a(pr, x[:, 0], rs, frozen, seed=rep, labels=lab)
                m["fmd_e"] = (E.fmd_e(enc, pr, remb, np.random.default_rng(rep)) if remb is not None and fin
                              else float("nan"))
                per[t][name].append(m)
                if rep == 0:
                    _collect_curves(curves, name, t, sc, x[:, :t + 1])
                    if st.tier_c and t == tmax:
                        tc_sets[name] = sc
            if rep == 0:
                _collect_curves(curves, "real_test", t, win[:, sl], win[:, :t + 1])
                if st.tier_c and t == tmax:
                    tc_sets["real_test"] = win[:, sl]
    timing["generate_s"] = round(gen_s, 1)
    timing["tier_a_s"] = round(time.time() - t0 - gen_s, 1)
    for t in st.frames:
        for name, ms in per[t].items():
            res[name]["frames"][str(t)] = {k: M.mean_ci([m[k] for m in ms]) for k in ms[0]}
        reference[str(t)] = {k: M.mean_ci([v[k] for v in ref_vals[t]]) for k in ref_vals[t][0]}
    t0 = time.time()
    apd_refs, _ = draw_windows(real.test, 1, st.apd_refs, seed=777)
    drift_refs, _ = draw_windows(real.test, 1, st.drift_refs, seed=778)
    try:
        lag = LE.longest_lag(real.test)
        lreal = LE.real_stats(real.test, frozen, lag, seed=11)
        lfloor = LE.real_stats(real.val, frozen, min(lag, LE.longest_lag(real.val)), seed=12)
        band_pieces = real.every()
        try:
            oref = LE.band_reference(band_pieces, frozen=frozen, only_people=real.outside_train())
        except LE.LongEvalError:
            oref = None
        LE.use_band_reference(lreal, LE.band_reference(band_pieces, frozen=frozen), oref)
    except LE.LongEvalError as e:  # too little long real data for the long-horizon reference
        log(f"warning: the 60-s view is skipped: {e}")
        lreal = None
    n_streams = st.drift_refs * st.drift_seeds
    seg = min(LE.SEGMENT, st.drift_frames - 1)
    n_ftd = {w: n_streams * ((seg - w) // (w // 2) + 1) for w in (8, 20)}
    n_shape = n_streams * len(range(0, seg, LE.SHAPE_STRIDE))
    drift_floor = float("nan")
    if lreal is not None:
        rng = np.random.default_rng(0)
        ns = min(n_shape, len(lfloor.shape_a), len(lreal.shape_a))
        drift_floor = M.frechet_distance(lfloor.shape_a[rng.choice(len(lfloor.shape_a), ns, replace=False)],
                                         lreal.shape_a[rng.choice(len(lreal.shape_a), ns, replace=False)])
        fl = LE.score(lfloor, lreal, drift_floor, n_ftd, n_shape)
        fl.update(LE.floor_band_metrics(real.val, band_pieces, frozen, real.outside_train()))
        res[REAL_FLOOR]["drift"] = {"metrics": fl, "checks": LE.checks(fl),
                                    "pass": all(c["pass"] for c in LE.checks(fl).values())}
    for r in rows:
        gens = np.stack([safe_generate(r, apd_refs[:, 0], SCORE, seed=s, log=log) for s in range(st.apd_gens)])
        res[r.name]["apd"] = _apd_ci(gens)
        if lreal is None:
            continue
        roll = np.concatenate([safe_generate(r, drift_refs[:, 0], st.drift_frames - 1, seed=100 + s, log=log)
                               for s in range(st.drift_seeds)])
        m = LE.score(LE.segment_stats(roll[:, -seg:], np.tile(drift_refs[:, 0], (st.drift_seeds, 1, 1)), frozen),
                    lreal, drift_floor, n_ftd, n_shape)
        ck = LE.checks(m)
        dr = {"metrics": m, "checks": ck, "pass": all(c["pass"] for c in ck.values())}
        res[r.name]["drift"] = dr
        log(f"{r.name}: APD {res[r.name]['apd']['mean']:.4f}, 60-s long-horizon rules pass={dr['pass']} "
            f"{ {k: c['pass'] for k, c in ck.items()} }")
    timing["apd_drift_s"] = round(time.time() - t0, 1)
    tc = None
    if st.tier_c:
        t0 = time.time()
        tc = tier_c(tc_sets, st.tier_c_clips, st.tier_c_stride, log=log)
        timing["tier_c_s"] = round(time.time() - t0, 1)
    return {"rows": res, "reference": reference, "curves": curves, "timing": timing, "tier_c": tc,
            "drift_shape_fd_floor": drift_floor}


def _apd_ci(gens: np.ndarray) -> dict:
    """APD per reference (gens (S, M, T, 68, 2)) -> mean, ci95 over references, n."""
    if not np.isfinite(gens).all():
        return {"mean": float("nan"), "ci95": float("nan"), "n": 0}
    per = [M.apd(gens[:, i:i + 1]) for i in range(gens.shape[1])]
    return M.mean_ci(per)


def _collect_curves(curves: dict, name: str, t: int, scored: np.ndarray, full: np.ndarray) -> None:
    """What the plots need from replicate 0: PSDs, head speeds, the first sequence's frames."""
    key = f"{name}|{t}"
    if not np.isfinite(scored).all():
        return
    f, p = M.mean_psd(M.rigid_signals(scored))
    curves["spectra"][key] = (f.tolist(), p.tolist())
    c, dist, _, _ = M.rigid_canonical(scored)
    sp = np.linalg.norm(np.diff(c, axis=1), axis=-1) / np.median(dist, axis=1, keepdims=True)
    curves["speed"][key] = sp.ravel()
    curves["strip"][key] = full[0]


# ------------------------------------------------------------------------------------------- report
def fmt(m: dict | None, digits: int = 3, ci: bool = True) -> str:
    if not m or not np.isfinite(m.get("mean", np.nan)):
        return "n/a"
    v, c = m["mean"], m.get("ci95", np.nan)
    d = digits if abs(v) < 1000 else 0
    s = f"{v:.{d}f}"
    if ci and np.isfinite(c):
        s += f" ± {c:.{d}f}"
    return s


def write_report(out: Path, result: dict, st: Settings, info: dict) -> None:
    """report.md, report.json and the PNG plots."""
    out.mkdir(parents=True, exist_ok=True)
    rows = result["rows"]
    frames = [str(t) for t in st.frames]
    js = {"meta": info, "settings": st.__dict__, "timing": result["timing"], "reference_real_test": result["reference"],
          "metrics": {k: {"kind": v[0], "about": v[1]} for k, v in METRIC_INFO.items()}, "rows": {},
          "tier_c": result.get("tier_c"), "drift_shape_fd_floor": result.get("drift_shape_fd_floor")}
    for name, r in rows.items():
        js["rows"][name] = {"kind": r["kind"], "meta": r.get("meta", {}), "frames": r["frames"],
                            "apd": r.get("apd"), "drift": r.get("drift")}
    (out / "report.json").write_text(json.dumps(js, indent=1, default=_json_default) + "\n")
    plots = make_plots(out, result, st)
    L = [f"# Evaluation report: {out.name}", ""]
    L += [f"- command: `{info['command']}`", f"- real_test: {info['test_data']}; N = {st.n} sequences per side, "
          f"R = {st.replicates} replicates (seeds 0..{st.replicates - 1}), scored: the last {SCORE} frames of "
          f"{', '.join(frames)} generated frames" + (" (**--quick**: small N and R, drift on few references)" if st.quick else ""),
          f"- frozen Tier A transforms `{info['frozen']}` sha256 `{info['frozen_sha256']}`",
          f"- procedural amplitudes `{info['amplitudes']}` sha256 `{info['amplitudes_sha256']}`",
          f"- Tier B motion encoder `{info['encoder']}` sha256 `{info['encoder_sha256']}`",
          f"- Tier C: {info['tier_c']}", f"- time: {info['seconds']:.0f} s ({json.dumps(result['timing'])})", "",
          "Values are mean ± 1.96·std/√R over replicates. Distances (FLD, FTD, FVMD, FMD-E, LSD) are lower-is-better "
          "and must be read against the real-vs-real floor row; `*_ratio` are generated / real (ideal 1); other values "
          "should match the real_test values given below each table. The floor compares real_val (other people) "
          "with real_test while generated rows start from the real_test references themselves, so frame-level "
          "distances of generated rows can fall below the floor (they share the test identities); motion "
          "metrics (FTD, FVMD, FMD-E, spectra) are the ones to read.", ""]
    order = [REAL_FLOOR] + [n for n, r in rows.items() if r["kind"] == "baseline"] + [n for n, r in rows.items() if r["kind"] == "model"]

    def table(metrics, title, names=order, note=""):
        hdr = "| method | " + " | ".join(f"{m} @{t}" for t in frames for m in metrics) + " |"
        L.extend([f"## {title}", "", note, "", hdr, "|" + "---|" * (1 + len(metrics) * len(frames))])
        for n in names:
            cells = [fmt(rows[n]["frames"].get(t, {}).get(m)) for t in frames for m in metrics]
            L.append(f"| {n} | " + " | ".join(cells) + " |")
        L.append("")

    table(TABLE1, "Table 1: frame, sequence and motion Frechet distances (paper Table 1 layout)",
          note="FLD-frame ~ FID, t-FLD ~ t-FID, FTD-40 ~ FVD, FMD-E = Tier B encoder. Columns @T: T generated frames, last 40 scored.")
    table(TABLE2, "Table 2: FTD by chunk length (paper Table 2 layout)",
          note="FTD-W: DCT descriptors of W-frame windows (stride W/2) of the first 10 feature channels.")
    abl = [n for n, r in rows.items() if r["kind"] == "model" and r["meta"].get("ablation", "none") not in ("", "none")]
    if abl:
        full = [n for n, r in rows.items() if r["kind"] == "model" and r["meta"].get("ablation", "none") in ("", "none")
                and r["meta"].get("variant", "gan") == "gan"]
        table(TABLE1 + TABLE2[:2], "Table 3: ablations", names=full + abl,
              note="Models whose metadata `ablation` is not `none`, next to the full SUHMo model(s).")
    else:
        L += ["## Table 3: ablations", "", "No model with `ablation` metadata was given.", ""]
    for t in frames:
        hdr = "| method | " + " | ".join(DYNAMICS) + " |"
        L.extend([f"## Dynamics at {t} generated frames", "", hdr, "|" + "---|" * (1 + len(DYNAMICS))])
        for n in order:
            L.append(f"| {n} | " + " | ".join(fmt(rows[n]["frames"].get(t, {}).get(m), ci=False) for m in DYNAMICS) + " |")
        ref = result["reference"].get(t, {})
        L.append("| *real_test values* | " + " | ".join(
            fmt(ref.get(m), ci=False) if m in ref else ("1" if METRIC_INFO[m][0] == "ratio" else "floor")
            for m in DYNAMICS) + " |")
        L.append("")
    tc = result.get("tier_c")
    if tc:
        meta = tc["_meta"]
        L += ["## Tier C: the paper's FID and t-FID (subset)", "",
              f"**Subset**: the first {meta['clips']} sequences of replicate 0 at {max(st.frames)} generated frames, "
              f"every {meta['frame_stride']}th scored frame for FID ({meta['frames_per_side']} images per side, "
              "2048-d features: strongly biased, compare rows with each other only), one temporally weighted image "
              "per sequence for t-FID; vs real_test. Rasterised as the paper's code (224x224, one pixel per point). "
              f"Inception sha256 `{meta['inception_sha256']}`. FVD: {meta['fvd']}.", "",
              "| method | FID | t-FID |", "|---|---|---|"]
        for n in order:
            if n in tc:
                L.append(f"| {n} | {tc[n]['fid']:.1f} | {tc[n]['t_fid']:.1f} |")
        L.append("")
    L += ["Metric meanings:", ""] + [f"- `{k}` ({v[0]}): {v[1]}" for k, v in METRIC_INFO.items()] + [""]
    L += ["## Diversity (APD) and the 60-s view of the long-horizon rules", "",
          "| method | APD (IOD) | speed | bands inside real IQR (all / outside train) | worst mean band ratio | pose in real 99% | shape FD / floor | out of frame | pass |",
          "|---|---|---|---|---|---|---|---|---|"]
    for n in order:
        dr = rows[n].get("drift") or {}
        if not dr:
            continue
        m = dr["metrics"]
        bands = [m.get(f"{k}_{b}", np.nan) for k in ("pose", "shape") for b in LE.BAND_NAMES]
        worst = max(bands, key=lambda v: abs(np.log(max(v, 1e-30))) if np.isfinite(v) else np.inf)
        fails = [k for k, c in dr["checks"].items() if not c["pass"]]
        iq = [m.get(k) for k in ("band_rule_summary", "band_rule_outside_train_summary")]
        iqr = " / ".join(f"{x['inside']}/{x['total']}" for x in iq if x) or "n/a"
        L.append(f"| {n} | {fmt(rows[n].get('apd'), 4)} | {m.get('speed_ratio', np.nan):.3g} | {iqr} | {worst:.3g} | "
                 f"{m.get('pose_in_range', np.nan):.3f} | {m.get('shape_fd_ratio', np.nan):.3g} | {m['out_of_frame']:.3f} | "
                 f"{'yes' if dr['pass'] else 'no: ' + ', '.join(fails)} |")
    seg = min(LE.SEGMENT, st.drift_frames - 1)
    L += ["", f"60-s view: {st.drift_refs} references x {st.drift_seeds} seeds x {st.drift_frames} frames; the last "
          f"{seg} frames are judged against real people with the rules of `python -m training.evaluate long` "
          f"(METRICS.md Long-horizon drift; {', '.join(LE.RULES[k] for k in LE.RULES if k != 'ftd_20_growth')}). "
          f"Shape-FD floor (change of the shape features, real_val vs real_test): {result.get('drift_shape_fd_floor', float('nan')):.2f}. "
          "Minutes 10 to 60: `python -m training.evaluate long`. `bands inside real IQR`: of the 40 band cells (pooled "
          "pose and non-rigid, x, y, log-scale, roll and the 4 leading modes, 4 bands each), how many have the median "
          "over the streams inside the real people's interquartile range (all people with pieces of >= 10 s / the "
          "people outside train); `worst mean band ratio` (generated mean / mean real person) is a diagnostic.", "",
          "## Plots", ""]
    L += [f"![{p.stem}]({p.name})" for p in plots]
    (out / "report.md").write_text("\n".join(L) + "\n")


_json_default = LR._json   # numpy scalars and arrays, paths


# -------------------------------------------------------------------------------------------- plots
_REGION_LINES = [(0, 17, False), (17, 22, False), (22, 27, False), (27, 31, False), (31, 36, False),
                 (36, 42, True), (42, 48, True), (48, 60, True), (60, 68, True)]


def draw_face(ax, pts: np.ndarray, color="k", lw=0.8) -> None:
    """Landmarks (68, 2) as region polylines, y down."""
    for a, b, closed in _REGION_LINES:
        p = pts[a:b]
        if closed:
            p = np.concatenate([p, p[:1]])
        ax.plot(p[:, 0], p[:, 1], color=color, lw=lw)


def make_plots(out: Path, result: dict, st: Settings) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cur, rows = result["curves"], result["rows"]
    names = ["real_test", REAL_FLOOR] + [n for n in rows if n != REAL_FLOOR]
    t = str(max(st.frames))
    paths = []
    # head-speed histograms
    bins = np.logspace(-4, 0, 50)
    fig, axs = plt.subplots(int(np.ceil(len(names) / 3)), 3, figsize=(12, 2.6 * np.ceil(len(names) / 3)), squeeze=False)
    real = cur["speed"].get(f"real_test|{t}")
    for ax, n in zip(axs.ravel(), names):
        sp = cur["speed"].get(f"{n}|{t}")
        # share of frames per log bin (not a density: the first bin also holds the exact zeros)
        if real is not None:
            ax.hist(np.clip(real, 1e-4, 1), bins=bins, weights=np.full(len(real), 1 / len(real)), histtype="step",
                    color="k", label="real_test")
        if sp is not None and n != "real_test":
            ax.hist(np.clip(sp, 1e-4, 1), bins=bins, weights=np.full(len(sp), 1 / len(sp)), histtype="stepfilled",
                    alpha=0.5, label=n)
        ax.set_xscale("log"); ax.set_title(n, fontsize=9); ax.set_ylabel("share of frames", fontsize=8)
        ax.set_xlabel("head-centre speed (IOD / frame); first bin: < 1e-4 incl. 0", fontsize=7)
    for ax in axs.ravel()[len(names):]:
        ax.axis("off")
    fig.tight_layout(); paths.append(out / "head_speed_hist.png"); fig.savefig(paths[-1], dpi=90); plt.close(fig)
    # spectra
    labels = ["head x", "head y", "log IOD", "roll"]
    fig, axs = plt.subplots(1, 4, figsize=(16, 4))
    for n in names:
        sp = cur["spectra"].get(f"{n}|{t}")
        if sp is None:
            continue
        f, p = np.array(sp[0]), np.array(sp[1])
        for i, ax in enumerate(axs):
            ax.semilogy(f[1:], np.maximum(p[1:, i], 1e-14), lw=2.5 if n == "real_test" else 1, label=n,
                        color="k" if n == "real_test" else None)
    for i, ax in enumerate(axs):
        ax.set_title(f"PSD {labels[i]} (last {SCORE} of {t} frames)", fontsize=9); ax.set_xlabel("Hz")
    axs[0].legend(fontsize=7)
    fig.tight_layout(); paths.append(out / "spectra.png"); fig.savefig(paths[-1], dpi=90); plt.close(fig)
    # strips of frames
    strip_names = [n for n in names if f"{n}|{t}" in cur["strip"]]
    k = 9
    fig, axs = plt.subplots(len(strip_names), k, figsize=(1.6 * k, 1.8 * len(strip_names)), squeeze=False)
    for i, n in enumerate(strip_names):
        seq = cur["strip"][f"{n}|{t}"]
        idx = np.linspace(0, len(seq) - 1, k).astype(int)
        for j, fi in enumerate(idx):
            ax = axs[i, j]
            draw_face(ax, seq[fi])
            ax.set_xlim(0.15, 0.85); ax.set_ylim(0.85, 0.15); ax.set_aspect("equal"); ax.set_xticks([]); ax.set_yticks([])
            if i == 0:
                ax.set_title(f"t={fi}", fontsize=8)
            if j == 0:
                ax.set_ylabel(n, fontsize=7)
    fig.tight_layout(); paths.append(out / "frames_strip.png"); fig.savefig(paths[-1], dpi=80); plt.close(fig)
    return paths


# ------------------------------------------------------------------------------------- long streams
LONG_MINUTES = LE.MINUTES
LONG_MAX_MINUTES = 600


def long_settings(args) -> LE.LongSettings:
    """The sizes of ``evaluate long`` from its arguments (``--quick`` first, explicit flags win)."""
    st = LE.LongSettings(minutes=LE.QUICK_MINUTES, references=8, quick=True) if args.quick else LE.LongSettings()
    if args.minutes is not None:
        st.minutes = tuple(sorted(set(args.minutes)))
    if args.references is not None:
        st.references = args.references
    if args.seeds is not None:
        st.seeds = args.seeds
    st.python_minutes = args.python_minutes
    if not st.minutes or min(st.minutes) < 1 or max(st.minutes) > LONG_MAX_MINUTES:
        raise EvaluateError(f"--minutes must lie in 1..{LONG_MAX_MINUTES}, got {list(st.minutes)}")
    if st.references < 2:
        raise EvaluateError(f"--references must be >= 2 (FDs need several streams), got {st.references}")
    if st.seeds < 1 or st.seeds * max(st.minutes) * LE.FRAMES_PER_MINUTE > 1_000_000:
        raise EvaluateError(f"--seeds must be >= 1 and seeds x frames <= 1,000,000 per CLI call "
                            f"(got {st.seeds} x {max(st.minutes)} min); use fewer --seeds or --minutes")
    if st.python_minutes < 1:
        raise EvaluateError(f"--python-minutes must be >= 1, got {st.python_minutes}")
    return st


def default_long_models() -> list[str]:
    return [f"{p.stem}={p.relative_to(ROOT)}" for d in ("models", "comparison")
            for p in sorted((ROOT / "assets" / d).glob("*.safetensors"))]


def long_source(spec: str, cli_path, python_minutes: int, python: bool = False) -> LE.Source:
    """``NAME=PATH`` -> a Source: the Rust CLI for crate models, PyTorch for actor/hitdvae (and for crate
    models with ``python``: ``training.models.generate``, the reference inference of SPEC.md section 6, for a
    machine without the built CLI; no bound count then)."""
    name, path, meta = model_spec(spec)
    info = {"path": str(path), "sha256": M.sha256_file(path), **{k: meta.get(k, "") for k in ("kind", "variant", "version")}}
    if python and meta.get("kind") not in ("actor", "hitdvae"):
        row = model_row(spec)
        return LE.python_source(name or path.stem, "model", row.generate, None,
                               {**info, "runs_in": "PyTorch (training.models.generate, --python)"}, batch_refs=True)
    if meta.get("kind") in ("actor", "hitdvae"):
        row = model_row(spec)
        return LE.python_source(name or path.stem, "model", row.generate, python_minutes,
                               {**info, "runs_in": "PyTorch (training.vae)"}, batch_refs=True)
    if split_options(spec)[1]:
        raise EvaluateError(f"{spec}: row options (@...) run in PyTorch only: pass --python")
    if cli_path is None:
        cli_path = LE.find_cli()
    return LE.cli_source(name or path.stem, path, Path(cli_path), {**info, "runs_in": "headmotion CLI"})


def run_long(args, argv, log) -> int:
    """``evaluate long``: build the rows, run :func:`training.longeval.run`, write the report."""
    t_start = time.time()
    st = long_settings(args)
    cli = Path(args.cli) if args.cli else None
    if cli is not None and not cli.is_file():
        raise EvaluateError(f"--cli {cli} does not exist; build it with `cargo build --release -p headmotion-cli`")
    specs = default_long_models() if args.models is None else args.models
    sources = [long_source(sp, cli, st.python_minutes, python=args.python) for sp in specs]
    names = [b.strip() for b in args.baselines.split(",") if b.strip()]
    real = load_real(args.data, args.test_data)
    frozen, amp = load_frozen(lambda: real, log=log)
    rows = [LE.python_source(r.name, "baseline", r.generate, None, r.meta) for r in baseline_rows(names, amp)]
    rows += sources
    if len({r.name for r in rows}) != len(rows) or REAL_FLOOR in {r.name for r in rows}:
        raise EvaluateError("row names must be unique: give models distinct names with NAME=PATH")
    try:
        cli_used = cli or LE.find_cli()
    except LE.LongEvalError:
        cli_used = None  # no crate model asked for: strips are then skipped
    judged, other = (real.val, real.test) if args.people == "val" else (real.test, real.val)
    floor_name = REAL_FLOOR if args.people == "test" else "real (test vs val)"
    result = LE.run(rows, judged, other, frozen, st, log=log, floor_name=floor_name,
                    band_pieces=real.every(), outside_people=real.outside_train())
    info = {"command": "python -m training.evaluate " + " ".join(argv),
            "test_data": real.source if args.people == "test" else "the val split (checkpoint selection)",
            "frozen_sha256": M.sha256_file(FROZEN_PATH), "cli": (str(cli_used.resolve().relative_to(ROOT)) if cli_used and cli_used.resolve().is_relative_to(ROOT)
                    else str(cli_used) if cli_used else "not found"),
            "seconds": time.time() - t_start, "python": bool(args.python)}
    LR.write_report(Path(args.out), result, info, cli_used)
    log(f"wrote {args.out}/long.md in {time.time() - t_start:.0f} s")
    return 0


# ---------------------------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m training.evaluate",
                                 description="Score head-motion generators against real data (METRICS.md Tier A/B/C). "
                                             "Subcommands: report (default), long, ladder, freeze.")
    sub = ap.add_subparsers(dest="cmd")
    rp = sub.add_parser("report", help="score models and the reference rows, write report.md/json and plots")
    rp.add_argument("--models", nargs="*", default=[], help="weights files (PATH or NAME=PATH), headmotion-weights safetensors")
    rp.add_argument("--frames", nargs="+", type=int, default=[40, 80], help="generated frames per sequence; the last 40 are scored")
    rp.add_argument("--replicates", type=int, default=10, help="replicates R (seeds 0..R-1) for the ± CIs")
    rp.add_argument("--n", type=int, default=None, help="sequences per side and replicate (default 600, quick 250)")
    rp.add_argument("--out", required=True, help="output folder, for example reports/NAME")
    rp.add_argument("--quick", action="store_true", help="about a minute: N 250, R <= 3, small APD and drift")
    rp.add_argument("--tier-c", action="store_true", help="also the paper's FID and t-FID on a subset (slow on CPU; "
                    "needs training/requirements-tierc.txt; FVD is not implemented)")
    rp.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                    help="where the model rows generate: auto = cuda when PyTorch sees a GPU, else cpu")
    rp.add_argument("--tier-c-clips", type=int, default=32, help="sequences per side for Tier C")
    rp.add_argument("--baselines", default=",".join(BASELINES), help=f"comma list of baseline rows from {','.join(BASELINES)}")
    rp.add_argument("--drift-refs", type=int, default=None, help="references of the 60-s view of the long-horizon rules (default 100, quick 16)")
    rp.add_argument("--drift-seeds", type=int, default=None, help="seeds per 60-s reference (default 3, quick 1)")
    rp.add_argument("--drift-frames", type=int, default=None, help="frames of each 60-s roll-out incl. the reference (default 1500; >= 251)")
    for p in (rp,):
        p.add_argument("--test-data", default=None, help="folder of landmark npz used as real_test (default: the test split of --data)")
        p.add_argument("--data", default=None, help="data folder for real_train/real_val (default ../shared/data)")
        p.add_argument("--no-encoder", action="store_true", help="skip Tier B (FMD-E) if its weights are absent")
    ld = sub.add_parser("ladder", help="disturbance ladder on real data: does every metric rise with the disturbance?")
    ld.add_argument("--out", default=str(ROOT / "reports" / "ladder"), help="output folder (default: reports/ladder of the repository)")
    ld.add_argument("--n", type=int, default=400, help="windows per side and replicate")
    ld.add_argument("--replicates", type=int, default=3, help="replicates averaged per level")
    ld.add_argument("--quick", action="store_true", help="N 150 and 1 replicate")
    ld.add_argument("--test-data", default=None, help="folder of landmark npz used as real_test (default: the test split of --data)")
    ld.add_argument("--data", default=None, help="data folder for real_train/real_val (default ../shared/data)")
    ld.add_argument("--no-encoder", action="store_true", help="skip Tier B (FMD-E)")
    lg = sub.add_parser("long", help="free-run long streams (Rust CLI for crate models) and judge minutes 1, 10, 30, 60 "
                        "against real people (METRICS.md Long-horizon drift); writes long.md/json and plots")
    lg.add_argument("--models", nargs="*", default=None, metavar="NAME=PATH",
                    help="weights files (PATH or NAME=PATH); default: every assets/models/*.safetensors and "
                         "assets/comparison/*.safetensors")
    lg.add_argument("--minutes", nargs="+", type=int, default=None,
                    help=f"minutes to judge, each 1..{LONG_MAX_MINUTES} (default {' '.join(map(str, LONG_MINUTES))}; quick 1 10)")
    lg.add_argument("--references", type=int, default=None, help="real_test reference frames (default 16, quick 8)")
    lg.add_argument("--seeds", type=int, default=None, help="seeds per reference (default 2)")
    lg.add_argument("--python-minutes", type=int, default=10,
                    help="horizon of the Python-only comparison models (PyTorch is slow at 90,000 frames), minutes")
    lg.add_argument("--baselines", default=",".join(BASELINES), help=f"comma list of reference rows from {','.join(BASELINES)} ('' for none)")
    lg.add_argument("--quick", action="store_true", help="checkpoint selection: minutes 1 and 10, 8 references x 2 seeds "
                    "(about a minute per RNN-size model)")
    lg.add_argument("--people", choices=("test", "val"), default="test",
                    help="whom the streams are judged against: test (reports) or val (checkpoint selection; "
                         "the floor row is then test vs val)")
    lg.add_argument("--python", action="store_true",
                    help="run crate models through PyTorch (training.models.generate) instead of the headmotion CLI "
                         "(slower; no bound count)")
    lg.add_argument("--cli", default=None, help="the headmotion binary (default target/release/headmotion, then PATH)")
    lg.add_argument("--out", default="reports/long", help="output folder")
    lg.add_argument("--test-data", default=None, help="folder of landmark npz used as real_test (default: the test split of --data)")
    lg.add_argument("--data", default=None, help="data folder for real_val (default ../shared/data)")
    fr = sub.add_parser("freeze", help="refit the frozen Tier A transforms and procedural amplitudes on real_train")
    fr.add_argument("--data", default=None, help="data folder (default ../shared/data)")
    return ap


def _load_encoder(skip: bool, log):
    from . import encoder as E

    if skip:
        return None, "skipped (--no-encoder)"
    try:
        enc = E.load_frozen()
        return enc, enc.sha256
    except (E.EncoderError, M.MetricsError) as e:
        raise EvaluateError(f"{e} (or pass --no-encoder to score without Tier B)") from e


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("report", "ladder", "freeze", "long", "-h", "--help"):
        argv = ["report"] + argv
    args = build_parser().parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    t_start = time.time()
    try:
        if args.cmd == "freeze":
            freeze(load_real(args.data, None), log=log)
            return 0
        if args.cmd == "long":
            return run_long(args, argv, log)
        real = load_real(args.data, args.test_data)
        frozen, amp = load_frozen(lambda: real, log=log)
        enc, enc_sha = _load_encoder(args.no_encoder, log)
        info = {"command": "python -m training.evaluate " + " ".join(argv), "test_data": real.source,
                "frozen": str(FROZEN_PATH.relative_to(ROOT)), "frozen_sha256": M.sha256_file(FROZEN_PATH),
                "amplitudes": str(AMP_PATH.relative_to(ROOT)), "amplitudes_sha256": M.sha256_file(AMP_PATH),
                "encoder": "assets/eval/motion_encoder.safetensors", "encoder_sha256": enc_sha}
        log(f"frozen Tier A sha256 {info['frozen_sha256']}; motion encoder sha256 {enc_sha}")
        if args.cmd == "ladder":
            n, reps = (150, 1) if args.quick else (args.n, args.replicates)
            if n < 50 or reps < 1:
                raise EvaluateError("ladder: need --n >= 50 and --replicates >= 1")
            lad = ladder(real, frozen, enc, n, reps, log=log)
            write_ladder(Path(args.out), lad, {**info, "n": n, "replicates": reps})
            log(f"wrote {args.out}/report.md in {time.time() - t_start:.0f} s")
            return 0
        frames = sorted(set(args.frames))
        if any(f < 8 or f > 2000 for f in frames):
            raise EvaluateError(f"--frames must lie in 8..2000, got {frames}")
        if args.replicates < 1:
            raise EvaluateError(f"--replicates must be >= 1, got {args.replicates}")
        st = Settings.quick_mode(frames, args.replicates) if args.quick else Settings(frames=tuple(frames), replicates=args.replicates)
        if args.n is not None:
            st.n = args.n
        for k in ("drift_refs", "drift_seeds", "drift_frames"):
            if getattr(args, k) is not None:
                setattr(st, k, getattr(args, k))
        if st.n < 50 or st.drift_refs < 2 or st.drift_seeds < 1 or st.drift_frames < LE.NPERSEG + 1:
            raise EvaluateError(f"need --n >= 50, --drift-refs >= 2, --drift-seeds >= 1, --drift-frames >= {LE.NPERSEG + 1}")
        st.tier_c, st.tier_c_clips = args.tier_c, args.tier_c_clips
        if st.tier_c_clips < 4 or st.tier_c_clips > st.n:
            raise EvaluateError(f"--tier-c-clips must lie in 4..N ({st.n}), got {st.tier_c_clips}")
        if args.tier_c:
            ok, msg = tier_c_available()
            if not ok:
                raise EvaluateError(msg)
        names = [b.strip() for b in args.baselines.split(",") if b.strip()]
        from training import devices

        try:
            device = devices.resolve(args.device)
        except devices.DeviceError as e:
            raise EvaluateError(str(e)) from e
        rows = baseline_rows(names, amp) + [model_row(m, device) for m in args.models]
        if len({r.name for r in rows}) != len(rows) or REAL_FLOOR in {r.name for r in rows}:
            raise EvaluateError("row names must be unique: give models distinct names with NAME=PATH")
        result = evaluate(rows, real, frozen, enc, st, log=log)
        info["tier_c"] = ("FID and t-FID on a subset (see its table)" if args.tier_c else
                          "off (pass --tier-c; FID/t-FID on a subset, FVD not implemented)")
        info["seconds"] = time.time() - t_start
        write_report(Path(args.out), result, st, info)
        log(f"wrote {args.out}/report.md in {info['seconds']:.0f} s")
        return 0
    except (EvaluateError, M.MetricsError, P.ProceduralError, LE.LongEvalError) as e:
        log(f"error: {e}")
        return 2
    except Exception as e:  # data errors from training.data carry their own fix
        if type(e).__name__ in ("DataError", "EncoderError", "ModelConfigError"):
            log(f"error: {e}")
            return 2
        raise


if __name__ == "__main__":
    raise SystemExit(main())
