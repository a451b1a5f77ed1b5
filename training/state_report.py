"""``python -m training.state_report``: the semantic state's report (``reports/state/``).

What it measures (docs/SPEC.md section 9), all on the shared data's person-disjoint splits:

- K: reconstruction error of real val and test frames through encode and decode (each piece relative
  to its first frame: ``decode(encode(x_t; P(x_0)); P(x_0), I(x_0))``), mean and p99 in % of the
  inter-ocular distance, for K = 4 .. 40, beside the variance share and the detector's re-extraction
  noise; the rule that picks K is stated in the report.
- The first modes drawn at -2, 0, +2 sqrt(lambda) on the mean face (``modes.png``).
- The bound knees and margins, the measured real ranges behind them, and how far unseen people reach
  (``|a_k| / sqrt(lambda_k)`` percentiles).
- Bound engagement on the real val and test streams (every piece encoded relative to its first frame,
  and relative to frames 5 s apart): it must be 0.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from training import data, metrics, state

K_GRID = (4, 8, 12, 16, 20, 24, 28, 32, 40)
REEXTRACT = (0.45, 0.49)
"""Re-extraction noise of the detector, % of IOD (two clips re-extracted with dlib, README status)."""


def _normalised(p: data.Piece, start: int = 0) -> np.ndarray:
    lm = p.landmarks[start:]
    return data.normalise(lm, data.fit_norm(lm[0])).reshape(len(lm), -1).astype(np.float64)


def recon_errors(fm: state.FaceModel, pieces) -> np.ndarray:
    """Per-frame round-trip error (% of IOD) of every frame of every piece (frames 1.. of each piece)."""
    out = []
    for p in pieces:
        x = _normalised(p)
        xr = fm.roundtrip(x[None])[0]
        e = np.linalg.norm((xr - x).reshape(-1, 68, 2), axis=-1).mean(-1) / metrics.iod(x.reshape(-1, 68, 2))
        out.append(100 * e[1:])
    return np.concatenate(out)


def engagement(fm: state.FaceModel, pieces, every: int = 125) -> dict:
    """Frames whose state (relative to a reference frame of the same piece) lies outside a knee: with the
    piece's first frame as reference, and with references every ``every`` frames."""
    first, many, n_first, n_many, worst = 0, 0, 0, 0, -np.inf
    for p in pieces:
        x = _normalised(p)
        s = fm.encode_seq(x[None])[0]
        first += int(fm.engaged(s).sum())
        n_first += len(s)
        for r in range(0, len(p) - 1, every):
            xs = _normalised(p, r)
            sr = fm.encode_seq(xs[None])[0]
            many += int(fm.engaged(sr).sum())
            n_many += len(sr)
            over = np.maximum(sr - fm.hi, fm.lo - sr) / (fm.hi - fm.lo)
            worst = max(worst, float(over.max()))
    return {"engaged_first_ref": first, "frames_first_ref": n_first, "engaged_refs_every_5s": many,
            "frames_refs_every_5s": n_many, "closest_to_knee": worst}


def draw_modes(fm: state.FaceModel, path: Path, n: int = 8) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = fm.mean.reshape(68, 2)
    fig, axes = plt.subplots(n, 3, figsize=(6.0, 2.0 * n))
    for k in range(n):
        for j, c in enumerate((-2.0, 0.0, 2.0)):
            y = (fm.mean + c * np.sqrt(fm.lam[k]) * fm.basis[:, k]).reshape(68, 2)
            ax = axes[k, j]
            for name, idx in data.REGIONS.items():
                closed = name in ("right_eye", "left_eye", "outer_lips", "inner_lips")
                pts = y[np.r_[idx, idx[:1]] if closed else idx]
                ax.plot(pts[:, 0], pts[:, 1], "-", lw=1.0, color="k" if c == 0 else ("tab:blue" if c < 0 else "tab:red"))
            if c != 0:
                ax.plot(m[:, 0], m[:, 1], ".", ms=1.0, color="0.7")
            ax.set_aspect("equal")
            ax.invert_yaxis()
            ax.axis("off")
            if j == 0:
                ax.set_title(f"mode {k + 1}: -2 sd", fontsize=8)
            elif j == 2:
                ax.set_title("+2 sd", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


MODE_NAMES = {
    # named by looking at modes.png (K = 24 fit of the committed face model); refit -> look again
    1: "yaw (the head turns left/right: nose line and features shift sideways, the jaw outline goes asymmetric)",
    2: "pitch (the head nods: nose length and the vertical spacing of brows, nose and mouth change)",
    3: "mouth opening (jaw drop: lips part, chin goes down)",
    4: "mouth width (stretched/smiling lips at +2 sd, narrow puckered lips at -2 sd)",
    5: "eye opening against brow height (eyes wide at -2 sd, narrowed eyes and raised brows at +2 sd: blinks)",
    6: "brows and upper lip together (subtle; brow lowering with lip press at -2 sd)",
    7: "lip shape (flat, stretched lips at -2 sd, rounded at +2 sd) with a little yaw",
    8: "face length with lip pucker (small mouth and lowered brows at -2 sd)",
}


def draw_state_figure(fm: state.FaceModel, ref: np.ndarray, path: Path) -> None:
    """The README/SPEC figure: a reference face, what pose and modes do to it, and the bound."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = fm.torch()
    x = torch_from(ref)
    rp = state.pose(x, t["mean"])
    ident = state.identity(x, t["mean"], t["basis"])
    s0 = state.encode(x, rp, t["mean"], t["basis"])

    def face(ds):
        s = s0.clone()
        for i, v in ds.items():
            s[i] += v
        return state.decode(s, rp, ident, t["basis"]).numpy().reshape(68, 2)

    sd = np.sqrt(fm.lam)
    panels = [("reference: state 0\n(decodes to itself)", {}),
              ("pose: droll +0.2 rad,\ndlog_scale +0.1, dx +0.03", {3: 0.2, 2: 0.1, 0: 0.03}),
              ("mode 1 +2 sd (yaw)", {4: 2 * sd[0]}),
              ("mode 3 +2.5 sd (mouth open)", {6: 2.5 * sd[2]}),
              ("mode 5 +2.5 sd (blink)", {8: 2.5 * sd[4]})]
    fig, axes = plt.subplots(1, len(panels) + 1, figsize=(3.0 * (len(panels) + 1), 3.4))
    base = face({})
    for ax, (title, ds) in zip(axes, panels):
        y = face(ds)
        ax.plot(base[:, 0], base[:, 1], ".", ms=1.5, color="0.75")
        for name, idx in data.REGIONS.items():
            closed = name in ("right_eye", "left_eye", "outer_lips", "inner_lips")
            pts = y[np.r_[idx, idx[:1]] if closed else idx]
            ax.plot(pts[:, 0], pts[:, 1], "-", lw=1.2, color="k")
        ax.set_xlim(0.2, 0.8)
        ax.set_ylim(0.8, 0.2)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(title, fontsize=9)
    ax = axes[-1]
    v = np.linspace(-3, 3, 400)
    b, _ = state.bound(torch_from(v[:, None]), torch_from([-1.0]), torch_from([1.0]), torch_from([0.5]))
    ax.plot(v, v, ":", color="0.6", label="no bound")
    ax.plot(v, b.numpy()[:, 0], "-", color="tab:red", label="bound")
    ax.axvspan(-1, 1, color="0.92")
    ax.set_title("bound: identity inside the real\nrange (grey), tanh beyond", fontsize=9)
    ax.set_xlabel("state coordinate (units of the knee)", fontsize=8)
    ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("The semantic state: s = [dx, dy, dlog_scale, droll, a_1..a_K]; "
                 "x = T_pose(identity + B a)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def torch_from(a):
    import torch

    return torch.from_numpy(np.asarray(a, dtype=np.float64))


NOISE_SETTINGS = {
    "default": dict(flip_prob=0.5, rescale_min=0.8, translate=1.0, init_vel=0.01),
    "none": dict(flip_prob=0.0, rescale_min=1.0, translate=0.0, init_vel=0.0),
    "maximal": dict(flip_prob=1.0, rescale_min=0.01, translate=1.0, init_vel=1.0),
}
"""The viewer's noise sliders at their defaults, all at zero, and all at their extremes."""


def noise_diversity(model_path: Path, refs: np.ndarray, seeds: int = 5, frames: int = 250) -> dict:
    """APD across seeds (metrics.apd, IOD units) of a semantic model's roll-outs for each noise setting,
    plus the mean bound engagement (steps with the bound engaged, share of frames)."""
    import torch

    from training import export, reference

    gen = export.load(model_path)
    out = {}
    for name, kw in NOISE_SETTINGS.items():
        st = reference.NoiseSettings(**kw)
        gens, engaged = [], []
        for seed in range(seeds):
            gens.append(reference.generate(gen, refs, frames, st, seed=seed).reshape(len(refs), frames, 68, 2))
            rng = np.random.default_rng(seed)
            pairs = [reference.make_pair(r, st, rng) for r in refs]
            f = torch.from_numpy(np.concatenate([p[0] for p in pairs]))[:, None]
            v = torch.from_numpy(np.concatenate([p[1] for p in pairs]))
            ref = f[0::2, 0].repeat_interleave(2, 0)
            with torch.no_grad():
                stream, _ = gen.begin(f, v, ref=ref)
                for _ in range(frames):
                    stream.advance()
            engaged.append(float(stream.engaged[0::2].float().mean()) / frames)
        out[name] = {"apd": metrics.apd(np.stack(gens)), "engaged_share": float(np.mean(engaged)), **kw}
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m training.state_report",
                                 description="write reports/state (K, reconstruction, modes figure, ranges, bounds)")
    ap.add_argument("--data", default="", help="landmark folder (default: ../shared/data)")
    ap.add_argument("--out", default=str(data.ROOT / "reports" / "state"), help="report folder")
    ap.add_argument("--modes", type=int, default=state.DEFAULT_MODES, help="K of the committed face model")
    ap.add_argument("--model", default="", help="a semantic weights file: adds the noise-diversity table (APD "
                    "across seeds for default, no and maximal noise)")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tr = data.load_pieces(args.data or None, split="train")
    va = data.load_pieces(args.data or None, split="val")
    te = data.load_pieces(args.data or None, split="test")
    if not tr or not va or not te:
        print("error: the report needs the train, val and test splits of the shared data (../shared/data)")
        return 1
    full = state.fit(tr, modes=max(K_GRID), max_modes=max(K_GRID))
    rows = []
    for k in K_GRID:
        fm = full.with_modes(k)
        ev, et = recon_errors(fm, va), recon_errors(fm, te)
        rows.append({"K": k, "variance_share": full.meta["variance_share_all"][k - 1],
                     "val_mean": float(ev.mean()), "val_p99": float(np.percentile(ev, 99)),
                     "test_mean": float(et.mean()), "test_p99": float(np.percentile(et, 99))})
    fm = state.FaceModel.load(state.DEFAULT_PATH) if state.DEFAULT_PATH.exists() else full.with_modes(args.modes)
    if fm.modes != args.modes:
        print(f"note: the committed face model has K={fm.modes}; the report describes it")
    draw_modes(fm, out / "modes.png")
    from training import fixtures

    draw_state_figure(fm, fixtures.reference_face(fixtures.DEFAULT_OUT).astype(np.float64), out / "state.png")
    reach = {}
    for name, ps in (("val", va), ("test", te)):
        s = np.concatenate([fm.encode_seq(_normalised(p)[None])[0] for p in ps])
        z = np.abs(s[:, state.POSE:]) / np.sqrt(fm.lam)
        reach[name] = {"p99.9": float(np.percentile(z, 99.9)), "max": float(z.max())}
    eng = {name: engagement(fm, ps) for name, ps in (("train", tr), ("val", va), ("test", te))}
    rec_test = recon_errors(fm, te)
    rec_val = recon_errors(fm, va)
    result = {"K_grid": rows, "K": fm.modes, "reconstruction_test": {"mean": float(rec_test.mean()),
              "p99": float(np.percentile(rec_test, 99))}, "reconstruction_val": {"mean": float(rec_val.mean()),
              "p99": float(np.percentile(rec_val, 99))}, "reach": reach, "engagement": eng,
              "knees_lo": fm.lo.tolist(), "knees_hi": fm.hi.tolist(), "margin": fm.margin.tolist(),
              "sqrt_lambda": np.sqrt(fm.lam).tolist(), "fit": {k: v for k, v in fm.meta.items() if k != "ranges"},
              "ranges": fm.meta.get("ranges", {})}
    if getattr(args, "model", ""):
        refs = np.stack([_normalised(p)[0] for p in te[:16]]).astype(np.float32)
        result["noise"] = {"model": str(args.model), "references": len(refs), "seeds": 5, "frames": 250,
                           "settings": noise_diversity(Path(args.model), refs)}
    (out / "report.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "report.md").write_text(_markdown(result, fm))
    print(f"wrote {out}/report.md, report.json, modes.png")
    return 0


def _markdown(r: dict, fm: state.FaceModel) -> str:
    names = list(state.POSE_NAMES) + [f"a{k + 1}" for k in range(fm.modes)]
    L = ["# The semantic state: face model, reconstruction, bounds", "",
         "Made by `python -m training.state_report` (fit: `python -m training.state fit`, the committed",
         "`assets/state/face_model.safetensors`); docs/SPEC.md section 9 defines every quantity.", "",
         f"Fit: train split only, {r['fit'].get('frames')} frames of {r['fit'].get('pieces')} pieces, "
         f"{r['fit'].get('people')} people, plus their mirror images (training flips faces). Errors are",
         "the round trip of real frames of unseen people: every piece encoded relative to its first frame",
         "and decoded with that frame's identity, so they include both frames' detector noise.", "",
         "## K: reconstruction error against the cost", "",
         "| K | variance share (train) | val mean % IOD | val p99 | test mean | test p99 |", "|---:|---:|---:|---:|---:|---:|"]
    for row in r["K_grid"]:
        L.append(f"| {row['K']} | {100 * row['variance_share']:.1f}% | {row['val_mean']:.2f} | {row['val_p99']:.2f} | "
                 f"{row['test_mean']:.2f} | {row['test_p99']:.2f} |")
    L += ["", f"For scale: re-extracting a clip with the same detector moves points by {REEXTRACT[0]}-{REEXTRACT[1]}% "
          "of IOD; a round trip involves two frames, so its noise floor is about "
          f"{np.sqrt(2) * REEXTRACT[0]:.2f}-{np.sqrt(2) * REEXTRACT[1]:.2f}%.", "",
          f"**K = {r['K']}** (state width D = {4 + r['K']}). Rule: the smallest K whose val p99 is under 2% of IOD and "
          "after which four more modes buy less than 0.1% of IOD of mean error on the val people. The cost of a",
          "larger K is small in compute (the step input is 2D = 56 numbers instead of 272) but every mode is a",
          "dimension the GAN must learn to move like a person; the modes beyond ~24 carry mostly detector noise",
          "(each under 0.3% of the variance).", "",
          f"Committed model, K = {r['K']}: val {r['reconstruction_val']['mean']:.2f}% mean / "
          f"{r['reconstruction_val']['p99']:.2f}% p99, test {r['reconstruction_test']['mean']:.2f}% / "
          f"{r['reconstruction_test']['p99']:.2f}% of IOD.", "",
          "## The modes", "", "![first modes at -2, 0, +2 sqrt(lambda)](modes.png)", "",
          "Blue -2 sd, black the mean face, red +2 sd (grey dots: the mean). What each mode does (looked at):", ""]
    L += [f"- mode {k}: {v}" for k, v in MODE_NAMES.items()] or ["- (see the figure)"]
    L += ["", "## Ranges and bounds", "",
          "Knees: the train range (pose change from a piece's first frame at any lag; mode coefficients of all",
          f"frames and their mirror images) widened by {int(100 * state.KNEE_WIDEN)}% of the half-range on each side; "
          f"margin {int(100 * state.MARGIN)}% of the widened half-range. Pose: translation in model units (the face is",
          "0.45 wide), log-scale, roll in radians.", "",
          "| coordinate | knee lo | knee hi | margin | sqrt(lambda) |", "|---|---:|---:|---:|---:|"]
    sl = [None] * 4 + r["sqrt_lambda"]
    for i, n in enumerate(names):
        L.append(f"| {n} | {r['knees_lo'][i]:.4f} | {r['knees_hi'][i]:.4f} | {r['margin'][i]:.4f} | "
                 f"{'' if sl[i] is None else f'{sl[i]:.4f}'} |")
    rg = r["ranges"]
    if rg:
        L += ["", "Real pose change from the first frame (train), percentiles 0.1 / 1 / 50 / 99 / 99.9:", ""]
        for i, n in enumerate(state.POSE_NAMES):
            vals = " / ".join(f"{rg['pose_change_percentiles'][q][i]:.3f}" for q in ("0.1", "1", "50", "99", "99.9"))
            L.append(f"- {n}: {vals}")
        L += ["", "Partner augmentation offsets (training sampler, rescale 0.7-1, flip, translation): "
              + ", ".join(f"{n} {lo:.2f}..{hi:.2f}" for n, lo, hi in
                          zip(state.POSE_NAMES, rg["augment_offset_lo"], rg["augment_offset_hi"]))
              + ". The bound acts on the pose change from a row's own start, so these do not widen it."]
    L += ["", "Reach of unseen people, |a_k| / sqrt(lambda_k) over all modes: " +
          "; ".join(f"{k} p99.9 {v['p99.9']:.1f}, max {v['max']:.1f}" for k, v in r["reach"].items()) +
          " (the +-3 sqrt(lambda) rule of Active Shape Models would clip real faces).", "",
          "## Bound engagement on real streams (must be 0)", "",
          "| split | frames (ref = first frame) | engaged | frames (refs every 5 s) | engaged | closest approach |",
          "|---|---:|---:|---:|---:|---:|"]
    for k, e in r["engagement"].items():
        L.append(f"| {k} | {e['frames_first_ref']} | {e['engaged_first_ref']} | {e['frames_refs_every_5s']} | "
                 f"{e['engaged_refs_every_5s']} | {e['closest_to_knee']:+.3f} |")
    L += ["", "Closest approach: max over frames and coordinates of (distance beyond the knee) / (knee range);",
          "negative means every real value stayed inside by that share of the range."]
    if "noise" in r:
        nz = r["noise"]
        L += ["", "## Inference noise keeps its meaning", "",
              f"`{nz['model']}` from {nz['references']} test references x {nz['seeds']} seeds x {nz['frames']} frames: "
              "APD across seeds (metrics.apd, IOD units) and the share of frames on which the reference row's "
              "bound engaged, for the viewer's noise sliders at their defaults, at zero and at their extremes.", "",
              "| noise | flip_prob | rescale_min | translate | init_vel | APD | bound engaged |", "|---|---:|---:|---:|---:|---:|---:|"]
        for name, v in nz["settings"].items():
            L.append(f"| {name} | {v['flip_prob']} | {v['rescale_min']} | {v['translate']} | {v['init_vel']} | "
                     f"{v['apd']:.3f} | {100 * v['engaged_share']:.2f}% |")
        L += ["", "No noise gives APD 0 by construction (both rows are the reference, zero initial velocity, a "
              "deterministic generator); the default and maximal settings must give APD > 0."]
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    sys.exit(main())
