"""Issue 27 item 5: faces unlike the mean face, measured (role: generate and measure every candidate).

``python scripts/issue27_unusual_faces.py [--configs plan] [--out reports/issue27/unusual-faces]``

Needs ``reports/issue27/unusual-faces/refs.npz`` (``scripts/issue27_unusual_refs.py``) and, for the rows with
the slow layer, ``/tmp/rnn-slow.safetensors`` (``python -m training.slow attach
assets/models/suhmo-rnn.safetensors /tmp/rnn-slow.safetensors``, default gain 0.6).

Streams: every reference twice (``np.repeat(refs, 2)``, one ``models.generate``-equivalent batch with seed
100, the default ``NoiseSettings`` unless a candidate changes them), as long as ``PLAN`` says (10 min for the
main rows, 2 min for the screening of the candidates), every 5th frame kept
(frame 5, 10, ...; frame 40 is among them). The loop is ``models.generate``'s (checked against it on the
first 50 frames of the first configuration).

Per group (unusual / synthetic / typical) and window (``all``: frames 5..T of the whole stream, ``m1``:
frames 1005-1500, ``last``: the last 500 frames of the stream (minute 10 for the main rows)):
- ``pose_in_range``: min over log-scale, roll, translation of the share of frames whose change from the
  reference (``longeval.pose_change``) lies inside the real 99% range (``longeval.change_ranges`` of
  ``longeval.real_stats`` on the test split at the longest lag, as ``longeval.score`` does), and each share;
  ``pose_in_range_train``: the same against the train people's 99% ranges at that lag (33 people);
- ``logscale_p95``: the 95th percentile of |log IOD_t / IOD_0|;
- ``residual_ratio``: mean Procrustes residual of the identity points vs the reference / real's at that lag;
- ``retrieval_40`` (and at minute 1 and the last frame): share of streams whose frame's Procrustes-nearest reference
  among all references of the set is its own (``metrics.retrieval_top1`` with the reference index as label);
  ``retrieval_40_real``: the same for frame 40 of a real reference's own piece (what real people score);
- ``drift``: mean of (a_t - a_0) / sqrt(lambda) per mode (modes 1-3) over the group's streams, and the
  ``retained`` share of the start deviation, mean of a_t / a_0 over streams with |a_0| > 1 sigma (1 = the
  face keeps its turn, 0 = pulled to the mean face), at 20 s, minute 1 and minute 10;
- ``pull``: the regression slope of (a_t - a_0) on a_0 (modes 1-3) over the group's streams (real people
  at the same lag: ``real_pull``; a model that pulled faces to the mean face scores -1);
- ``engaged``: share of frames on which the reference row's bound engaged (exact count of the stream), and
  per coordinate (pose, modes 1-3, any mode) on the kept frames.
Writes ``measure.json`` (every number; per reference too).
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn.utils import parametrize

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from training import data, export, models  # noqa: E402
from training import evaluate as EV  # noqa: E402
from training import longeval as LE  # noqa: E402
from training import metrics as M  # noqa: E402
from training import state as S  # noqa: E402

OUT = ROOT / "reports" / "issue27" / "unusual-faces"
MODEL = ROOT / "assets" / "models" / "suhmo-rnn.safetensors"
SLOW_MODEL = Path("/tmp/rnn-slow.safetensors")
STRIDE = 5
SEEDS = 2
SEED = 100
GROUPS = ("unusual", "synthetic", "typical")
TURNED = ("yaw+", "yaw-", "pitch+", "pitch-")
NO_AUG = dict(flip_prob=0.0, rescale_min=1.0, translate=0.0)
CONFIGS = {
    "today": {},
    "bound centred on a0": {"bound_origin": 1.0},
    "partner aug off": {"noise": NO_AUG},
    "partner flip off": {"noise": {"flip_prob": 0.0}},
    "leak off": {"leak": 1.0},
    "modes from a0": {"mode_origin": 1.0},
    "modes from a0/2": {"mode_origin": 0.5},
    "modes from a0 + bound on a0": {"mode_origin": 1.0, "bound_origin": 1.0},
    "as shipped": {"mode_origin": None},          # the model's own settings (its config keys; with --model)
}
# the plan: (config, with the slow layer, minutes). The CPU share of this machine is small (two training runs
# own the cores), so the main rows run 10 min and the screening rows 2 min (the pull settles within 20 s).
PLAN = (("today", False, 10), ("modes from a0", False, 10),
        ("today", False, 2), ("bound centred on a0", False, 2), ("partner aug off", False, 2),
        ("partner flip off", False, 2), ("leak off", False, 2), ("modes from a0/2", False, 2),
        ("modes from a0 + bound on a0", False, 2),
        ("today", True, 10), ("modes from a0", True, 10), ("modes from a0/2", False, 10),
        ("bound centred on a0", False, 10))
DRIFT_AT = {"20s": 500, "m1": 1500, "m5": 7500, "m10": 15000}


def run_streams(gen, refs: np.ndarray, n_frames: int, settings: models.NoiseSettings, seed: int,
                mode_origin: float = 0.0, bound_origin: float = 0.0, stride: int = STRIDE) -> dict:
    """``models.generate``'s loop, keeping every ``stride``-th frame (frame ``stride``, ``2 stride``, ...),
    the reference rows' shown states and bound centres, and the exact engagement counts."""
    rng = np.random.default_rng(seed)
    pairs = [models.make_pair(face, settings, rng) for face in np.asarray(refs, np.float32)]
    frames = torch.from_numpy(np.concatenate([p[0] for p in pairs]))[:, None]
    vel0 = torch.from_numpy(np.concatenate([p[1] for p in pairs]))
    ref = frames[0::2, 0].repeat_interleave(2, 0)
    keep_x, keep_s = [], []
    gen.eval()
    with torch.no_grad(), parametrize.cached():
        keys = np.array([models.latent_key(seed, r) for r in range(frames.shape[0])], np.uint64)
        st, _ = gen.begin(frames, vel0, ref=ref, latent_keys=keys, latent_scale=settings.latent,
                          slow_scale=settings.slow, mode_origin=mode_origin, bound_origin=bound_origin)
        s0 = st.shown[0::2].clone()
        for t in range(n_frames):
            p = st.advance()
            if (t + 1) % stride == 0:
                keep_x.append(p[0::2].clone())
                keep_s.append(st.shown[0::2].clone())
    return {"x": torch.stack(keep_x, 1).numpy().reshape(len(refs), -1, 68, 2),
            "s": torch.stack(keep_s, 1).numpy(), "s0": s0.numpy(), "centre": st.centre[0::2].numpy(),
            "engaged": (st.engaged[0::2].double() / n_frames).numpy()}


def real_pull(fm: S.FaceModel, pieces, lags: dict) -> dict:
    """Regression slope of (a_{t+L} - a_t) on a_t (modes 1-3), real pieces normalised from their first frame,
    every frame pair L apart, per lag (the mean-reversion real faces have), and the number of pairs."""
    out = {}
    st = [fm.encode_seq(data.normalise(p.landmarks, data.fit_norm(p.landmarks[0])).reshape(len(p), -1)[None]
                        .astype(np.float64))[0][:, S.POSE:S.POSE + 3] for p in pieces]
    for name, lag in lags.items():
        a0, d = [], []
        for a in st:
            if len(a) > lag:
                a0.append(a[:-lag])
                d.append(a[lag:] - a[:-lag])
        if not a0:
            continue
        a0, d = np.concatenate(a0), np.concatenate(d)
        a0c = a0 - a0.mean(0)
        out[name] = {"slope": [float(v) for v in (a0c * (d - d.mean(0))).sum(0) / (a0c ** 2).sum(0)],
                     "pairs": int(len(a0))}
    return out


def slope(a0: np.ndarray, d: np.ndarray) -> list:
    a0c = a0 - a0.mean(0)
    return [float(v) for v in (a0c * (d - d.mean(0))).sum(0) / np.maximum((a0c ** 2).sum(0), 1e-30)]


def nearest_is_own(frames: np.ndarray, cands: np.ndarray, own: np.ndarray) -> np.ndarray:
    """Per frame (N, 68, 2): is its Procrustes-nearest candidate (M, 68, 2) (identity points, as
    ``metrics.retrieval_top1``) the index ``own (N,)``?"""
    a = M._complex_centered(frames[:, M.IDENTITY_POINTS].astype(np.float64))
    b = M._complex_centered(cands[:, M.IDENTITY_POINTS].astype(np.float64))
    ab = np.conj(b) @ a.T
    rr = np.sum(np.abs(a) ** 2, -1)[None] - np.abs(ab) ** 2 / np.sum(np.abs(b) ** 2, -1)[:, None]
    return np.argmin(rr, 0) == own


def measure(res: dict, refs: dict, fm: S.FaceModel, ranges: dict, real_residual: float, n_frames: int,
            ranges_train: dict | None = None) -> dict:
    x, s, s0 = res["x"], res["s"], res["s0"]                       # (N, T', 68, 2), (N, T', D), (N, D)
    n = len(x)
    rp = np.repeat(refs["refs"], SEEDS, 0).reshape(n, 68, 2).astype(np.float64)
    idx = np.repeat(np.arange(len(refs["refs"])), SEEDS)
    group, name = refs["group"][idx], refs["name"][idx]
    fr = (np.arange(x.shape[1]) + 1) * STRIDE                       # frame number of each kept frame
    windows = {"all": fr >= 1, "m1": (fr > 1000) & (fr <= 1500), "last": (fr > n_frames - 500)}
    sq = np.sqrt(fm.lam)
    lo, hi = fm.lo, fm.hi
    # per stream pose change shares
    per_stream = {}
    for w, sel in windows.items():
        if not sel.any():
            continue
        ch = LE.pose_change(x[:, sel].astype(np.float64), rp)
        ins = {q: ((ch[q] >= ranges[q][0]) & (ch[q] <= ranges[q][1])).reshape(n, -1) for q in LE.POSE_QUANTITIES}
        ins_tr = ({q: ((ch[q] >= ranges_train[q][0]) & (ch[q] <= ranges_train[q][1])).reshape(n, -1)
                   for q in LE.POSE_QUANTITIES} if ranges_train else None)
        per_stream[w] = {"ins": ins, "ins_train": ins_tr, "ls": np.abs(ch["logscale"]).reshape(n, -1),
                         "res": M.procrustes_residual(x[:, sel].astype(np.float64), rp[:, None])}
    out = {"groups": {}, "refs": {}}
    u = s - res["centre"][:, None]                                  # what the bound saw (after it)
    eng_c = (u < lo) | (u > hi)                                     # (N, T', D)
    for g in (*GROUPS, "turned"):
        m = (group == g) if g != "turned" else np.array([any(nm.endswith(v) for v in TURNED) for nm in name])
        if not m.any():
            continue
        r = {}
        for w, ps in per_stream.items():
            sh = {q: float(ps["ins"][q][m].mean()) for q in LE.POSE_QUANTITIES}
            tr = {q: float(ps["ins_train"][q][m].mean()) for q in LE.POSE_QUANTITIES} if ps["ins_train"] else {}
            r[w] = {"pose_in_range": min(sh.values()), **{f"pose_in_{q}": v for q, v in sh.items()},
                    **({"pose_in_range_train": min(tr.values())} if tr else {}),
                    **{f"pose_in_{q}_train": v for q, v in tr.items()},
                    "logscale_p95": float(np.percentile(ps["ls"][m], 95)),
                    "residual_ratio": float(ps["res"][m].mean() / real_residual)}
        # retrieval among all references of the set (each reference its own label)
        for tag, f in (("40", 40), ("m1", 1500), ("last", n_frames)):
            k = f // STRIDE - 1
            if k < x.shape[1]:
                hit = nearest_is_own(x[:, k], refs["refs"].reshape(-1, 68, 2), idx)
                r[f"retrieval_{tag}"] = float(hit[m].mean())
        # the same for real people: frame 40 of the reference's own piece
        ok = np.isfinite(refs["real40"]).all(-1)
        mr = ok & ((refs["group"] == g) if g != "turned" else np.zeros(len(ok), bool))
        if mr.any():
            hit = nearest_is_own(refs["real40"][mr].reshape(-1, 68, 2), refs["refs"].reshape(-1, 68, 2),
                                 np.flatnonzero(mr))
            r["retrieval_40_real"] = float(hit.mean())
        # drift of modes 1-3 in sigma units
        drift, retained, pull = {}, {}, {}
        for tag, f in DRIFT_AT.items():
            k = f // STRIDE - 1
            if k >= s.shape[1]:
                continue
            a_t, a_0 = s[m, k, 4:7], s0[m, 4:7]
            drift[tag] = [float(v) for v in ((a_t - a_0) / sq[:3]).mean(0)]
            rt = []
            for j in range(3):
                big = np.abs(a_0[:, j]) > sq[j]
                rt.append(float((a_t[big, j] / a_0[big, j]).mean()) if big.any() else None)
            retained[tag] = rt
            pull[tag] = slope(a_0, a_t - a_0)
        r["drift_sigma"], r["retained"], r["pull"] = drift, retained, pull
        r["engaged"] = float(res["engaged"][m].mean())
        r["engaged_kept"] = {"pose": float(eng_c[m][..., :4].any(-1).mean()),
                             **{f"a{j + 1}": float(eng_c[m][..., 4 + j].mean()) for j in range(3)},
                             "any_mode": float(eng_c[m][..., 4:].any(-1).mean())}
        r["streams"] = int(m.sum())
        out["groups"][g] = r
    # per reference (both seeds)
    for i, nm in enumerate(refs["name"]):
        m = idx == i
        ps = per_stream["all"]
        sh = {q: float(ps["ins"][q][m].mean()) for q in LE.POSE_QUANTITIES}
        k = s.shape[1] - 1
        out["refs"][str(nm)] = {"group": str(refs["group"][i]), "pose_in_range": min(sh.values()), **sh,
                                "logscale_p95": float(np.percentile(ps["ls"][m], 95)),
                                "a0_sigma": [float(v) for v in (s0[m][0, 4:7] / sq[:3])],
                                "a_end_sigma": [float(v) for v in (s[m, k, 4:7] / sq[:3]).mean(0)],
                                "engaged": float(res["engaged"][m].mean())}
    # mean drift curves for the figure (modes 1, 2 in sigma, every 5 s)
    step = 125 // STRIDE
    out["curves"] = {"t_s": [float((k + 1) * STRIDE / 25) for k in range(step - 1, s.shape[1], step)]}
    for g in (*GROUPS, "turned"):
        m = (group == g) if g != "turned" else np.array([any(nm.endswith(v) for v in TURNED) for nm in name])
        sg = np.sign(s0[m, 4:6])
        out["curves"][g] = [[float(v) for v in ((s[m, step - 1::step, 4 + j] - s0[m, None, 4 + j]) * sg[:, None, j]
                                                 / sq[j]).mean(0)] for j in range(2)]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--configs", default="plan", help="plan (PLAN: main rows 10 min, screening rows 2 min), "
                    "all, or comma-separated names of CONFIGS (each --minutes long, with and without the slow layer)")
    ap.add_argument("--no-slow", action="store_true", help="skip the rows with the slow layer")
    ap.add_argument("--model", default=str(MODEL),
                    help="the model of the rows without the slow layer (default: the shipped SUHMo-RNN); with "
                         "--configs 'as shipped' a composed file runs with its own slow layer, origin and activity")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--refs", default=str(OUT / "refs.npz"))
    ap.add_argument("--keep-strip", action="store_true", help="save the kept frames of 'today' and the fix")
    ap.add_argument("--append", action="store_true", help="add the rows to an existing measure.json")
    ap.add_argument("--slow-only", action="store_true", help="with --configs NAMES: only the rows with the slow layer")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n_frames = int(round(args.minutes * 1500))
    z = np.load(args.refs)
    refs = {k: z[k] for k in z.files}
    fm = S.FaceModel.load()
    real = EV.load_real(None, None)
    frozen, _ = EV.load_frozen(lambda: real)
    lag = LE.longest_lag(real.test)
    rs = LE.real_stats(real.test, frozen, lag)
    ranges = LE.change_ranges(rs)
    # the train people's ranges at the same lag (33 people; the test split's are set by one piece whose
    # scale changes by up to -0.6: see the report)
    ch = {q: [] for q in LE.POSE_QUANTITIES}
    for p in real.train:
        if len(p) > lag:
            lm = p.landmarks.astype(np.float64)
            for q, v in LE.pose_change(lm[lag:][:, None], lm[:-lag]).items():
                ch[q].append(v)
    ranges_train = LE.change_ranges(LE.Stats({}, None, None, None, {q: np.concatenate(v) for q, v in ch.items()},
                                             0.0, None, 0.0))
    lags = {"1s": 25, "5s": 125, "10s": 250, "20s": 500}
    result = {"command": "python scripts/issue27_unusual_faces.py " + shlex.join(sys.argv[1:] if argv is None else argv),
              "minutes": args.minutes, "seeds": SEEDS, "stride": STRIDE, "lag_frames": lag,
              "real_ranges": ranges, "real_ranges_train": ranges_train, "real_residual": rs.residual,
              "real_logscale_p95": {"test": float(np.percentile(np.abs(rs.change["logscale"]), 95))},
              "real_pull": {"all people": real_pull(fm, real.every(), lags), "test": real_pull(fm, real.test, lags)},
              "rows": {}}
    base = export.load(str(args.model))
    slowm = export.load(str(SLOW_MODEL)) if not args.no_slow and SLOW_MODEL.exists() else None
    if args.configs == "plan":
        todo = [p for p in PLAN if slowm is not None or not p[1]]
    else:
        names = list(CONFIGS) if args.configs == "all" else [c.strip() for c in args.configs.split(",")]
        todo = ([] if args.slow_only else [(n, False, args.minutes) for n in names]) + \
            ([(n, True, args.minutes) for n in names] if slowm else [])
    if args.append and (out / "measure.json").exists():
        old = json.loads((out / "measure.json").read_text())
        old["commands"] = old.get("commands", [old["command"]]) + [result["command"]]
        old["rows"].update(result["rows"])
        result = old
    checked = False
    for name, with_slow, minutes in todo:
        n_frames = int(round(minutes * 1500))
        cfg = CONFIGS[name]
        gen = slowm if with_slow else base
        leak0 = gen.cfg.leak
        if "leak" in cfg:
            gen.cfg.leak = cfg["leak"]
        settings = models.NoiseSettings(**cfg.get("noise", {}))
        rr = np.repeat(refs["refs"], SEEDS, 0)
        if not checked:                                            # the loop is models.generate's
            a = models.generate(gen, rr, 50, settings, SEED, mode_origin=cfg.get("mode_origin", 0.0),
                                bound_origin=cfg.get("bound_origin", 0.0))
            b = run_streams(gen, rr, 50, settings, SEED, cfg.get("mode_origin", 0.0), cfg.get("bound_origin", 0.0), 1)
            assert np.array_equal(a.reshape(b["x"].shape), b["x"]), "loop differs from models.generate"
            checked = True
        t0 = time.time()
        res = run_streams(gen, rr, n_frames, settings, SEED, cfg.get("mode_origin", 0.0), cfg.get("bound_origin", 0.0))
        gen.cfg.leak = leak0
        row = (f"{name} + slow" if with_slow else name) + ("" if minutes == 10 else f" ({minutes:g} min)")
        result["rows"][row] = {"config": {k: v for k, v in cfg.items()}, "slow": with_slow, "minutes": minutes,
                               "seconds": round(time.time() - t0, 1), **measure(res, refs, fm, ranges, rs.residual, n_frames, ranges_train)}
        if args.keep_strip and name in ("today", "modes from a0") and not with_slow and minutes == 10:
            np.savez_compressed(out / f"frames_{name.replace(' ', '_')}.npz",
                                x=res["x"][:, [0, 1500 // STRIDE - 1, n_frames // STRIDE - 1]], names=np.repeat(refs["name"], SEEDS))
        g = result["rows"][row]["groups"]
        print(f"{row:<36} " + "  ".join(f"{k}: in {g[k]['all']['pose_in_range']:.3f}/{g[k]['all']['pose_in_range_train']:.3f} ls95 {g[k]['all']['logscale_p95']:.3f} "
                                         f"ret40 {g[k]['retrieval_40']:.2f} eng {g[k]['engaged']:.3f}" for k in GROUPS)
              + f"  ({result['rows'][row]['seconds']} s)", flush=True)
        (out / "measure.json").write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
