"""The paper's ablations (its Tables 2 and 3) at one equal budget: the arms, their scores and the verdicts.

    python -m training.pipeline ablations train --stage pilot   # the full arm from scratch: where its val score flattens
    python -m training.pipeline ablations train   # four arms x 3 seeds from the pilot's snapshot (one runner per core)
    python -m training.ablations report        # scores every arm, writes reports/ablations/ (= pipeline ablations eval)
    python -m training.ablations ship          # the seed-1 weights of each arm into assets/ablations/ (= pipeline ablations ship)

Arms (``ARMS``): ``full`` (SUHMo-RNN), ``no-window-d`` (the marginal and joint window Ds score one window, the
whole 40-frame sequence, instead of the multi-scale windows), ``no-joint-d`` (no pair D: one-sample D) and
``no-pair-g`` (no pair mixing in G: one-sample G). Every arm runs the same recipe from the same generator
(the recipe ``training/recipes/ablations.toml``); the frame D and the long-horizon slow D stay in every arm.

``report`` runs ``python -m training.evaluate report`` once on every arm's exported weights (the test people,
N sequences per side, R replicates) and aggregates per arm over the seeds: a seed's value is its mean over
the R replicates; an arm's value is the mean over its seeds with a 95% interval from the seed-to-seed spread
(Student t, seeds - 1 degrees of freedom), so the interval holds training variance and evaluation noise
together. A claim of the paper is *reproduced* when the difference ablation - full (a distance: positive
means the switch helps) has a 95% Welch interval above 0, *not reproduced* when it lies below 0 (the
ablation is better), and *inconclusive* otherwise.
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ARMS = ("full", "no-window-d", "no-joint-d", "no-pair-g")
ARM_TEXT = {"full": "SUHMo-RNN (multi-scale window D, joint D, pair-mixing G)",
            "no-window-d": "w/o window-based D (one window: the whole sequence)",
            "no-joint-d": "1-sample D (no joint D)",
            "no-pair-g": "1-sample G (no pair mixing)"}
SEEDS = (1, 2, 3)
#: the paper's Table 2: the window metric on short chunks (its 10, 20, 40 frames; our FTD windows 8, 20, 40)
TABLE2 = ("ftd_8", "ftd_20", "ftd_40")
#: the paper's Table 3 (pair mixing): sequence and dynamics metrics
TABLE3 = ("t_fld", "fvmd_lm", "spectrum_lsd_db", "speed_ratio", "accel_ratio", "diversity_ratio",
          "roll_kurtosis", "retrieval_top1")
#: the distances of Table 3 that the pair-mixing claims are judged on too (the ratios have no direction)
TABLE3_DISTANCES = ("t_fld", "fvmd_lm", "spectrum_lsd_db")
CLAIMS = (("no-window-d", "the multi-scale window D helps at every chunk length (most on 10-20 frames)", TABLE2),
          ("no-joint-d", "pair mixing in D (the joint D) helps", TABLE2 + TABLE3_DISTANCES),
          ("no-pair-g", "pair mixing in G helps", TABLE2 + TABLE3_DISTANCES))


class AblationError(RuntimeError):
    """An arm or a file that is missing; the message names the command that makes it."""


def run_name(arm: str, seed: int) -> str:
    return f"{arm}-s{seed}"


def finished(runs: Path, arm: str, seed: int) -> bool:
    """Whether the run ended (its log holds the ``end`` record that ``training.train`` writes last)."""
    log = runs / run_name(arm, seed) / "log.jsonl"
    return log.is_file() and any(json.loads(line).get("type") == "end" for line in log.read_text().splitlines())


def weights_path(runs: Path, arm: str, seed: int) -> Path:
    """The arm's exported final generator (``last.pt`` at the budget, its EMA), made by :func:`export_final`."""
    name = run_name(arm, seed)
    return runs / name / f"{name}-final.safetensors"


def export_final(runs: Path, arm: str, seed: int) -> Path:
    """Exports ``RUN/last.pt`` (the EMA generator at the end of the budget) unless done; returns the file.

    The final checkpoint, not the best validation one (``best.pt``, which the run exported itself): at
    this budget the validations scatter by a factor of two between neighbours, so a best-of-six choice
    adds selection noise and may pick the first validation, the shared warm-up's generator itself."""
    from training import export

    out = weights_path(runs, arm, seed)
    last = runs / run_name(arm, seed) / "last.pt"
    if not out.is_file() or out.stat().st_mtime < last.stat().st_mtime:
        export.export_checkpoint(last, out)
    return out


def student_t(df: int) -> float:
    """Two-sided 95% quantile of Student's t with ``df`` degrees of freedom (inf -> 1.96)."""
    from scipy import stats

    return float(stats.t.ppf(0.975, df)) if df > 0 else float("nan")


def seed_stats(values: list[float]) -> dict:
    """Mean over seeds and its 95% interval from their spread."""
    v = np.asarray(values, float)
    n = len(v)
    sd = float(v.std(ddof=1)) if n > 1 else float("nan")
    return {"mean": float(v.mean()), "ci95": student_t(n - 1) * sd / math.sqrt(n) if n > 1 else float("nan"),
            "sd": sd, "n": n, "seeds": [float(x) for x in v]}


def welch(a: list[float], b: list[float]) -> dict:
    """Difference ``mean(b) - mean(a)`` with its 95% Welch interval."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    se = math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1)) if se > 0 else 1e9
    d = float(b.mean() - a.mean())
    ci = student_t(max(1, int(math.floor(df)))) * se
    return {"diff": d, "ci95": ci, "lo": d - ci, "hi": d + ci, "df": df,
            "rel": d / float(a.mean()) if a.mean() else float("nan")}


def verdict(w: dict) -> str:
    """``reproduced`` (the ablation worse, interval above 0), ``not reproduced`` (the ablation better,
    interval below 0) or ``inconclusive``."""
    return "reproduced" if w["lo"] > 0 else ("not reproduced" if w["hi"] < 0 else "inconclusive")


def evaluate(runs: Path, out: Path, replicates: int, n: int, frames: list[int], reuse: bool) -> dict:
    """``training.evaluate report`` on every arm's weights (once; ``reuse`` keeps an earlier report.json)."""
    missing = [run_name(a, s) for a in ARMS for s in SEEDS if not finished(runs, a, s)]
    if missing:
        raise AblationError(f"unfinished arms {', '.join(missing)}: run `python -m training.pipeline ablations train` "
                            f"(it resumes unfinished arms) and wait for it to finish")
    for a in ARMS:
        for s in SEEDS:
            export_final(runs, a, s)
    report = out / "eval" / "report.json"
    if not (reuse and report.is_file()):
        cmd = [sys.executable, "-m", "training.evaluate", "report", "--models",
               *[f"{run_name(a, s)}={weights_path(runs, a, s)}" for a in ARMS for s in SEEDS],
               "--frames", *map(str, frames), "--replicates", str(replicates), "--n", str(n),
               "--baselines", "static", "--drift-refs", "16", "--drift-seeds", "1", "--out", str(out / "eval")]
        print("+", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
    return json.loads(report.read_text())


def aggregate(rep: dict, frames: list[int]) -> dict:
    """``{arm: {T: {metric: seed_stats}}}`` and the real floor ``{T: {metric: value}}``."""
    rows = rep["rows"]
    arms = {}
    for arm in ARMS:
        arms[arm] = {}
        for t in frames:
            per = {}
            for m in (*TABLE2, *TABLE3):
                vals = [rows[run_name(arm, s)]["frames"][str(t)][m]["mean"] for s in SEEDS]
                per[m] = seed_stats(vals)
            arms[arm][t] = per
    real = {t: {m: rows["real (val vs test)"]["frames"][str(t)][m]["mean"] for m in (*TABLE2, *TABLE3)}
            for t in frames}
    return {"arms": arms, "real": real}


def claims(agg: dict, frames: list[int]) -> list[dict]:
    out = []
    for arm, text, metrics in CLAIMS:
        for t in frames:
            for m in metrics:
                w = welch(agg["arms"]["full"][t][m]["seeds"], agg["arms"][arm][t][m]["seeds"])
                out.append({"ablation": arm, "claim": text, "frames": t, "metric": m, **w, "verdict": verdict(w)})
    return out


def fmt(s: dict) -> str:
    return f"{s['mean']:.3g} ± {s['ci95']:.2g}"


def val_curves(runs: Path) -> dict:
    """``{run: [(iteration, score, fd, speed_ratio), ...]}`` of the pilot and every arm's validations."""
    curves = {}
    for name in ["pilot"] + [run_name(a, s) for a in ARMS for s in SEEDS]:
        log = runs / name / "log.jsonl"
        if not log.is_file():
            continue
        pts = []
        for line in log.read_text().splitlines():
            r = json.loads(line)
            if r.get("type") == "val":
                pts.append((r["iter"], r["score"], r["fd"], r["speed_ratio"]))
        curves[name] = pts
    return curves


def plot_curves(curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(12, 4.2))
    if "pilot" in curves:
        it, sc, fd, _ = zip(*curves["pilot"])
        ax[0].plot(it, sc, "k.-", label="score (fd + late fd + |log speed| terms)")
        ax[0].plot(it, fd, "b.-", label="fd (first 80 frames)")
        ax[0].set_yscale("log")
        ax[0].set_title("pilot: the full arm from scratch (seed 0)")
        ax[0].set_xlabel("iteration")
        ax[0].legend(fontsize=8)
    colors = dict(zip(ARMS, ("k", "tab:red", "tab:blue", "tab:green")))
    for name, pts in curves.items():
        if name == "pilot" or not pts:
            continue
        arm = name.rsplit("-s", 1)[0]
        it, sc, _, _ = zip(*pts)
        ax[1].plot(it, sc, ".-", color=colors[arm], alpha=0.7,
                   label=arm if name.endswith("-s1") else None)
    ax[1].set_yscale("log")
    ax[1].set_title("arms (3 seeds each) from the pilot's snapshot: val score")
    ax[1].set_xlabel("iteration of the arm (the first are the Ds' warm-up)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def pilot_text(runs: Path, warm: int) -> str:
    """The pilot's val score at the warm-up iteration and its range after it, in words."""
    pts = val_curves(runs).get("pilot", [])
    at = [sc for it, sc, _, _ in pts if it == warm]
    after = [sc for it, sc, _, _ in pts if it > warm]
    if not at or not after:
        return "no pilot log here"
    first = pts[0]
    return (f"from {first[1]:,.0f} at iteration {first[0]} to {at[0]:,.0f}, then between "
            f"{min(after):,.0f} and {max(after):,.0f} without falling further up to iteration "
            f"{max(it for it, *_ in pts):,}, where it was stopped")


def training_rows(runs: Path) -> list[dict]:
    out = []
    for a in ARMS:
        for s in SEEDS:
            name = run_name(a, s)
            end = None
            for line in (runs / name / "log.jsonl").read_text().splitlines():
                r = json.loads(line)
                if r.get("type") == "end":
                    end = r
            if end:
                out.append({"run": name, "iter": end["iter"], "minutes": end["minutes"],
                            "best_iter": end["best_iter"], "best_score": end["best_score"]})
    return out


def claim_summaries(cl: list[dict], frames: list[int]) -> dict:
    """One sentence per claim: its overall verdict, the counts and which way the ablation leans."""
    summaries = {}
    for arm, text, _ in CLAIMS:
        mine = [c for c in cl if c["ablation"] == arm]
        counts = {v: sum(c["verdict"] == v for c in mine) for v in ("reproduced", "inconclusive", "not reproduced")}
        mean_rel = float(np.mean([c["rel"] for c in mine]))
        better = sum(c["diff"] < 0 for c in mine)
        overall = ("reproduced" if counts["reproduced"] == len(mine) else
                   "not reproduced" if counts["not reproduced"] and not counts["reproduced"] else
                   "partly reproduced" if counts["reproduced"] else "inconclusive")
        lean = (f"the ablation is on average {100 * -mean_rel:.0f}% better than the full arm (the paper's "
                "direction is worse)" if mean_rel < 0 else
                f"the ablation is on average {100 * mean_rel:.0f}% worse than the full arm (the paper's direction)")
        summaries[arm] = (f"- **{text}** ({arm}): {overall} at this budget: of {len(mine)} comparisons "
              f"({', '.join(sorted(set(c['metric'] for c in mine), key=lambda m: (*TABLE2, *TABLE3).index(m)))} "
              f"at {' and '.join(map(str, frames))} frames) {counts['reproduced']} reproduced, "
              f"{counts['not reproduced']} not reproduced, {counts['inconclusive']} inconclusive; {lean}, and "
              f"better in {better} of {len(mine)}.")
    return summaries


def write_report(out: Path, agg: dict, cl: list[dict], frames: list[int], settings: dict,
                 runs: Path, budget: dict) -> None:
    summaries = claim_summaries(cl, frames)
    L = ["# The paper's ablations at one equal budget", "",
         "Made by `python -m training.ablations report` from the runs of `training/recipes/ablations.toml` "
         f"(the warm-up: the pilot at iteration {budget['WARM_ITER']}; every arm {budget['D_WARM']} iterations of the "
         f"Ds alone, then {budget['ARM_ITERS']} of G and D).", "",
         "## What was trained", "",
         "- Recipe (every arm): SUHMo-RNN, `cpu` preset, semantic state (24 modes, the shipped face model), "
         "persistent streams (4 cohorts), mean reversion 4 s, latent 8 (hold 20), EMA, lr D 4e-4, bound loss 5, "
         "D jitter 0, both data folders (train people); no two-rate parts (no slow layer, no activity "
         "envelope, no mode origin). The frame D and the long-horizon slow D (8 s at 5 fps) stay in every arm.",
         f"- Pilot: the full arm from scratch (seed 0) validated every 100 iterations; its val score falls "
         f"until iteration {budget['WARM_ITER']} ({pilot_text(runs, budget['WARM_ITER'])}; the plot): that sets the "
         "budget.",
         f"- Every arm: the pilot's generator (and its EMA) at iteration {budget['WARM_ITER']}, fresh "
         f"discriminators of the arm's own structure (`--init-fresh-d`), {budget['D_WARM']} iterations of the "
         f"Ds alone (G frozen), then {budget['ARM_ITERS']} iterations of G and D with the arm's switch; EMA 0.99 "
         "(time constant 100 iterations, so the exported generator is the arm's own); every arm is scored "
         "with its final checkpoint (`last.pt`, the EMA generator at the end of the budget), not its best "
         "validation one: the validations scatter by up to 2x between neighbours (the curves), so a best-of-6 "
         "choice would add selection noise and could pick the first validation, the warm-up itself. So the switch governs the second half of a 1,000-"
         "iteration generator budget; the shared warm-up was trained with every switch on (for `no-pair-g` "
         "that is a generator that learnt with pair mixing for its first half).",
         "- 3 seeds per arm (seeds 1-3: the Ds' initialisation, the batches, the noise). The Transformer arms "
         "of the paper's Table 3 were not run: the 2-core machine's budget went to 3 seeds of the RNN.", "",
         "Commands:", "", "```",
         f"python -m training.pipeline ablations train --stage pilot   # stopped after iteration 1,000; the arms "
         f"start from its snapshot at {budget['WARM_ITER']}",
         f"python -m training.pipeline ablations train   # one runner per core: {budget['D_WARM']} iterations of the "
         f"Ds alone, then {budget['ARM_ITERS']} of G and D",
         f"python -m training.ablations report --replicates {settings['replicates']} --n {settings['n']}",
         "```", "",
         f"Evaluation: `training.evaluate report` on the test people, N = {settings['n']} sequences per side, "
         f"R = {settings['replicates']} replicates, frames {', '.join(map(str, frames))} (the last 40 scored); "
         "an arm's value is the mean over its 3 seeds (each the mean of its R replicates) ± the 95% Student-t "
         "interval of the seeds (2 degrees of freedom), so it holds training variance. Per-seed values and "
         "the replicate intervals: `eval/report.md`. The real floor is real_val scored against real_test.", ""]
    rows = training_rows(runs)
    if rows:
        L += ["| run | iterations | minutes | best val iteration | best val score |", "|---|---:|---:|---:|---:|"]
        L += [f"| {r['run']} | {r['iter']} | {r['minutes']:.1f} | {r['best_iter']} | {r['best_score']:.0f} |"
              for r in rows]
        L += [""]
    L += ["![validation curves](val_curves.png)", ""]
    ratios = ", ".join(f"{m} {agg['arms']['full'][t][m]['mean'] / agg['real'][t][m]:.1f}x" for t in frames[:1]
                       for m in TABLE2)
    L += [f"How far this budget is from a finished model: the full arm's {ratios} the real floor at {frames[0]} "
          "frames (the shipped SUHMo-RNN, trained for hours: 1.7x, 1.2x, 1.4x), so these are the paper's "
          "switches early in training, judged with their training variance.", ""]
    for title, metrics in (("Table 2: the window metric by chunk length (paper Table 2; FVD is not "
                            "implemented here, FTD-40 is its analogue)", TABLE2),
                           ("Table 3: dynamics (paper Table 3)", TABLE3)):
        L += [f"## {title}", ""]
        for t in frames:
            L += [f"{t} generated frames (last 40 scored):", "",
                  "| arm | " + " | ".join(metrics) + " |", "|---|" + "---:|" * len(metrics)]
            L += [f"| real floor | " + " | ".join(f"{agg['real'][t][m]:.3g}" for m in metrics) + " |"]
            for arm in ARMS:
                L += [f"| {arm}: {ARM_TEXT[arm]} | " + " | ".join(fmt(agg['arms'][arm][t][m]) for m in metrics) + " |"]
            L += [""]
        L += ([summaries["no-window-d"], ""] if metrics == TABLE2 else
              [summaries["no-joint-d"], summaries["no-pair-g"], ""])
    L += ["## The paper's claims at this budget", "",
          "Difference = ablation - full on a distance (positive: the switch helps), with its 95% Welch interval "
          "over the 3 + 3 seeds, and relative to the full arm.", "",
          "| claim | frames | metric | full | ablation | difference (95%) | relative | verdict |",
          "|---|---:|---|---:|---:|---:|---:|---|"]
    for c in cl:
        full, abl = agg["arms"]["full"][c["frames"]][c["metric"]], agg["arms"][c["ablation"]][c["frames"]][c["metric"]]
        L += [f"| {c['ablation']}: {c['claim']} | {c['frames']} | {c['metric']} | {full['mean']:.3g} | "
              f"{abl['mean']:.3g} | {c['diff']:+.3g} [{c['lo']:+.3g}, {c['hi']:+.3g}] | {100 * c['rel']:+.0f}% | "
              f"**{c['verdict']}** |"]
    L += [""]
    L += [summaries[arm] for arm, _, _ in CLAIMS]
    L += [""]
    (out / "README.md").write_text("\n".join(L) + "\n")


def report(args) -> int:
    out, runs = Path(args.out), Path(args.runs)
    out.mkdir(parents=True, exist_ok=True)
    frames = list(args.frames)
    rep = evaluate(runs, out, args.replicates, args.n, frames, args.reuse)
    agg = aggregate(rep, frames)
    cl = claims(agg, frames)
    plot_curves(val_curves(runs), out / "val_curves.png")
    budget = {"WARM_ITER": args.warm_iter, "D_WARM": args.d_warm, "ARM_ITERS": args.arm_iters}
    settings = {"replicates": args.replicates, "n": args.n}
    write_report(out, agg, cl, frames, settings, runs, budget)
    (out / "ablations.json").write_text(json.dumps({"settings": settings, "budget": budget, "frames": frames,
                                                    "arms": {a: {str(t): v for t, v in d.items()}
                                                             for a, d in agg["arms"].items()},
                                                    "real": {str(t): v for t, v in agg["real"].items()},
                                                    "claims": cl, "training": training_rows(runs)}, indent=1))
    print((out / "README.md").read_text())
    return 0


def ship(args) -> int:
    """Seed 1 of every arm through ``training.ship`` (its final checkpoint, as scored) into ``assets/ablations/``."""
    runs = Path(args.runs)
    for arm in ARMS:
        run = runs / run_name(arm, args.seed)
        if not (run / "last.pt").is_file():
            raise AblationError(f"{run}/last.pt is missing: run `python -m training.pipeline ablations train` first")
        cmd = [sys.executable, "-m", "training.ship", str(run), f"ablation-{arm}", "--assets", str(args.assets),
               "--checkpoint", "last.pt", "--selection",
               "the final checkpoint at the equal budget, as the ablation study scores every arm "
               "(reports/ablations/README.md); the warm-up it continued is committed as "
               "checkpoints-shared/ablations-warmup-it000500.pt", "--recipe", f"training/recipes/ablations.toml:{arm}"]
        print("+", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.ablations", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    rp = sub.add_parser("report", help="score every arm and write the tables, the claims and the val curves")
    rp.add_argument("--runs", default=str(ROOT / "runs" / "ablations"), help="the runs of training/recipes/ablations.toml")
    rp.add_argument("--out", default=str(ROOT / "reports" / "ablations"))
    rp.add_argument("--replicates", type=int, default=5, help="evaluation replicates R per model (>= 5)")
    rp.add_argument("--n", type=int, default=600, help="sequences per side and replicate")
    rp.add_argument("--frames", type=int, nargs="+", default=[40, 80])
    rp.add_argument("--reuse", action="store_true", help="keep OUT/eval/report.json when it exists")
    rp.add_argument("--warm-iter", type=int, default=500, help="the budget the runs used (for the report's text)")
    rp.add_argument("--d-warm", type=int, default=100)
    rp.add_argument("--arm-iters", type=int, default=500)
    sp = sub.add_parser("ship", help="one seed of every arm into assets/ablations/ (weights and cards)")
    sp.add_argument("--runs", default=str(ROOT / "runs" / "ablations"))
    sp.add_argument("--assets", default=str(ROOT / "assets" / "ablations"))
    sp.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    try:
        return report(args) if args.cmd == "report" else ship(args)
    except AblationError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
