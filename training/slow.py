"""Fitting the slow layer (docs/SPEC.md 9.8) to real people, checking it, and adding it to weights files.

Real heads sway at periods of 2-10 s (``../shared/docs/STATE.md`` section 6). This module fits that slow
motion as a linear-Gaussian process at a low rate; the layer itself (:class:`SlowLayer`, what a weights file
holds and what a stream adds to the generator's state before the bound) is ``training.slow_layer``:

- **Signals**: the semantic state of every real piece (``training.state``: pose ``dx, dy, dlog_scale,
  droll`` relative to the piece's first frame and the face model's mode coefficients), the 4 pose numbers
  and the first :data:`LEAD_MODES` modes, each piece's mean removed (the layer adds zero-mean motion).
- **Band limit**: a zero-phase Butterworth band-pass (order 2) over :data:`BAND` = 0.05-0.5 Hz at 25 fps,
  then every 5th frame (``RATE`` = 5 fps); only pieces of at least :data:`MIN_SECONDS` s.
- **Fit**: a VAR(2) at 5 fps, ``z_t = A_1 z_{t-1} + A_2 z_{t-2} + e_t``, ``e ~ N(0, Q)``, by weighted
  least squares in which every person weighs the same (each regression row ``1 / rows of its person``),
  ``Q`` the weighted residual covariance; a tiny ridge keeps the normal equations well posed.
- **Output at 25 fps**: the 5-fps samples linearly interpolated (:func:`simulate`), optionally scaled by a
  gain (the amplitude a slider would set; 0 = off).

Checks (:func:`check`, ``python -m training.slow report``): the simulated layer's band powers per signal
(Welch 10-s segments of 20-s stretches, as ``training.longeval``) against the real people's, every person the
mean of their pieces and weighing the same, on the train people (the fit's own) and on the val people (not
fitted): where the median stream sits in each band among the people (the band rule of METRICS.md: inside
the interquartile range), and the analytic VAR spectrum against the simulated one (:func:`var_psd`).

``python -m training.slow fit`` writes the fitted layer (``assets/state/slow_layer.safetensors``),
``python -m training.slow attach`` adds it to a weights file (:func:`attach`).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch
from scipy import signal as ssignal

from training import data, export
from training import state as state_mod
from training.slow_layer import BAND, DEFAULT_GAIN, DEFAULT_PATH, FPS, STEP, SlowError, SlowLayer, VarModel

LEAD_MODES = 8
ORDER = 2
MIN_SECONDS = 10.0
SEGMENT = 500          # 20 s, the long-stream evaluation's segment
NPERSEG = 250          # 10-s Welch segments (0.1 Hz resolution), as training.longeval
CHECK_BANDS = ((0.1, 0.5), (0.5, 2.0), (2.0, 6.0))


def signal_names(lead: int = LEAD_MODES) -> tuple:
    return state_mod.POSE_NAMES + tuple(f"mode{i + 1}" for i in range(lead))


# ------------------------------------------------------------------------------------------- signals
def piece_states(pieces, fm: state_mod.FaceModel, lead: int = LEAD_MODES, min_seconds: float = MIN_SECONDS):
    """[(person, states (T, 4 + lead))] of every piece of at least ``min_seconds``: the semantic state
    relative to the piece's first frame (pose) and its mode coefficients, the piece's mean removed."""
    out = []
    for p in pieces:
        if len(p) < min_seconds * FPS:
            continue
        x = data.normalise(p.landmarks, data.fit_norm(p.landmarks[0])).reshape(len(p), -1)
        s = fm.encode_seq(x)[:, :state_mod.POSE + lead]
        out.append((p.person, s - s.mean(0)))
    return out


def band_limit(x: np.ndarray, band=BAND, fs: float = FPS) -> np.ndarray:
    """Zero-phase band-pass (Butterworth, order 2) of ``x (T, D)`` along time."""
    sos = ssignal.butter(2, band, btype="band", fs=fs, output="sos")
    return ssignal.sosfiltfilt(sos, x, axis=0)


def slow_series(states, band=BAND):
    """[(person, z (n, D))] at :data:`RATE`: each piece band-limited at 25 fps, then every 5th frame."""
    return [(who, band_limit(s, band)[::STEP]) for who, s in states]


# ----------------------------------------------------------------------------------------------- fit

def fit_var(series, order: int = ORDER, ridge: float = 1e-6, names=None) -> VarModel:
    """Weighted least-squares VAR(order) over ``series`` [(person, z (n, D))], every person weighing the
    same (each row ``1 / rows of its person``). ``ridge`` (relative to the mean diagonal) stabilises it."""
    rows: dict = {}
    for who, z in series:
        if len(z) > order:
            rows[who] = rows.get(who, 0) + len(z) - order
    if not rows:
        raise SlowError(f"no series longer than {order} samples: need pieces of >= {MIN_SECONDS} s")
    d = series[0][1].shape[1]
    zz = np.zeros((order * d, order * d))
    yz = np.zeros((d, order * d))
    yy = np.zeros((d, d))
    wsum = 0.0
    for who, z in series:
        if len(z) <= order:
            continue
        w = 1.0 / rows[who]
        y = z[order:]
        lag = np.concatenate([z[order - 1 - k:len(z) - 1 - k] for k in range(order)], 1)
        zz += w * lag.T @ lag
        yz += w * y.T @ lag
        yy += w * y.T @ y
        wsum += w * len(y)
    reg = ridge * np.trace(zz) / zz.shape[0]
    b = np.linalg.solve(zz + reg * np.eye(len(zz)), yz.T).T          # (d, order d)
    q = (yy - b @ yz.T - yz @ b.T + b @ zz @ b.T) / wsum
    q = (q + q.T) / 2
    a = np.stack([b[:, k * d:(k + 1) * d] for k in range(order)])
    return VarModel(a, q, tuple(names) if names is not None else tuple(f"s{i}" for i in range(d)),
                    info={"people": len(rows), "series": sum(1 for _, z in series if len(z) > order),
                          "rows": int(sum(rows.values()))})


# ----------------------------------------------------------------------------------------- simulate
def simulate_slow(model: VarModel, n: int, streams: int, seed: int = 0, burn: int = 200) -> np.ndarray:
    """(streams, n, D) samples at the model's rate from its stationary regime (``burn`` samples dropped)."""
    rng = np.random.default_rng(seed)
    p, d = model.A.shape[0], model.dims
    chol = np.linalg.cholesky(model.Q + 1e-15 * np.eye(d))
    z = np.zeros((streams, n + burn + p, d))
    e = rng.standard_normal((streams, n + burn + p, d)) @ chol.T
    for t in range(p, n + burn + p):
        z[:, t] = e[:, t] + sum(z[:, t - 1 - k] @ model.A[k].T for k in range(p))
    return z[:, burn + p:]


def simulate(model: VarModel, frames: int, streams: int, seed: int = 0, gain: float = 1.0) -> np.ndarray:
    """The layer's output at 25 fps, (streams, frames, D): 5-fps samples linearly interpolated, x gain."""
    step = FPS // model.rate
    n = frames // step + 2
    z = simulate_slow(model, n, streams, seed)
    t_knots = np.arange(n) * step
    t = np.arange(frames)
    out = np.empty((streams, frames, model.dims))
    for i in range(model.dims):
        for s in range(streams):
            out[s, :, i] = np.interp(t, t_knots, z[s, :, i])
    return gain * out


def var_psd(model: VarModel, freqs: np.ndarray) -> np.ndarray:
    """The analytic one-sided PSD (nf, D) of the VAR's signals at ``freqs`` (Hz, below rate / 2), in units
    per Hz: ``S(f) = 2 / rate * diag(H Q H^*)``, ``H = (I - sum_k A_k e^{-i w (k+1)})^{-1}``."""
    d = model.dims
    out = []
    for f in freqs:
        w = 2 * np.pi * f / model.rate
        m = np.eye(d, dtype=complex) - sum(model.A[k] * np.exp(-1j * w * (k + 1)) for k in range(model.A.shape[0]))
        h = np.linalg.inv(m)
        out.append(np.real(np.diag(h @ model.Q @ h.conj().T)) * 2 / model.rate)
    return np.array(out)


def fit_layer(lead: int = LEAD_MODES, gain: float = DEFAULT_GAIN, log=print) -> SlowLayer:
    """Fit the layer on the train people (both data folders) as :func:`run_report` does."""
    fm = state_mod.FaceModel.load()
    tr = piece_states(data.load_pieces(None, split="train"), fm, lead)
    model = fit_var(slow_series(tr), names=signal_names(lead))
    model.info.update({"face_model": str(state_mod.DEFAULT_PATH.relative_to(data.ROOT)),
                       "data": data.describe_data(None), "train_pieces": len(tr),
                       "train_seconds": round(sum(len(s) for _, s in tr) / FPS, 1)})
    layer = SlowLayer.from_var(model, gain)
    log(f"slow: VAR({model.A.shape[0]}) over {model.dims} signals, {model.info['people']} people, "
        f"spectral radius {model.spectral_radius():.3f}, gain {gain}")
    return layer


def attach(src, out, layer: SlowLayer, static: bool = False) -> dict:
    """Copy weights file ``src`` to ``out`` with ``layer`` added (its tensors and config keys; the model's
    networks unchanged: the open-loop sum, not a model trained with the layer). ``static``: also zero the
    generator's last layer, so its head emits 0 and the face moves by the slow layer alone (the evaluation
    row "slow layer alone on a static face")."""
    gen, meta = export.load_with_meta(src)
    if not gen.cfg.semantic:
        raise SlowError(f"{src} is a landmark-state model: the slow layer needs a semantic model")
    layer.validate(gen.cfg.width)
    gen.set_slow_layer(layer)
    if static:
        last = gen.out.fc3 if gen.cfg.kind == "suhmo-rnn" else gen.head.fc2
        with torch.no_grad():
            last.weight.zero_()
            last.bias.zero_()
    try:
        train = json.loads(meta.get("train", "{}"))
    except json.JSONDecodeError:
        train = {}
    train["slow_layer"] = {"attached": True, "gain": layer.gain, "static": bool(static), **{k: v for k, v in layer.info.items()
                                                                      if k in ("people", "rows", "data")}}
    tensors, _ = export._read(src)
    f16 = any(t.dtype == torch.float16 for k, t in tensors.items() if not k.startswith(("face.", "bound.")))
    return export.save(gen, out, dtype="f16" if f16 else "f32",
                       variant=meta.get("variant"), ablation=meta.get("ablation", "none"), train_info=train)


# -------------------------------------------------------------------------------------------- checks
def band_powers(x: np.ndarray, bands=CHECK_BANDS, fs: float = FPS) -> np.ndarray:
    """Per sequence band powers (N, nb, D) of x (N, T, D): Welch 10-s segments (linear detrend), the sum
    of PSD bins in each band (``training.longeval``'s convention)."""
    nper = min(NPERSEG, x.shape[1])
    f, p = ssignal.welch(x, fs=fs, nperseg=nper, noverlap=nper // 2, detrend="linear", axis=1)
    return np.stack([p[:, (f >= lo - 1e-9) & (f < hi - 1e-9)].sum(1) for lo, hi in bands], 1)


def people_powers(states, bands=CHECK_BANDS) -> dict:
    """person -> band powers (nb, D) of their raw (not band-limited) state pieces, each person the mean of
    their pieces weighted by Welch segments (as ``training.longeval.band_reference``)."""
    acc: dict = {}
    for who, s in states:
        n = 1 + (len(s) - NPERSEG) // (NPERSEG // 2)
        a = acc.setdefault(who, [0.0, 0])
        a[0] = a[0] + n * band_powers(s[None], bands)[0]
        a[1] += n
    return {k: v[0] / v[1] for k, v in sorted(acc.items())}


def check(model: VarModel, people: dict, streams: int = 64, seed: int = 0, gain: float = 1.0) -> dict:
    """The simulated layer (``streams`` x 20 s) against ``people`` (person -> (nb, D)): per band and signal
    the median stream's power, the people's quartiles and mean, and where the median stream ranks."""
    x = simulate(model, SEGMENT, streams, seed, gain)
    sim = band_powers(x)                                   # (N, nb, D)
    med = np.median(sim, 0)
    pp = np.array(list(people.values()))                   # (P, nb, D)
    q25, q50, q75 = np.percentile(pp, [25, 50, 75], axis=0)
    mean = pp.mean(0)
    rank = (pp < med[None]).mean(0)
    out = {"people": len(people), "streams": streams, "gain": gain, "bands": [list(b) for b in CHECK_BANDS],
           "signals": list(model.names), "cells": {}}
    for i, b in enumerate(CHECK_BANDS):
        for j, n in enumerate(model.names):
            out["cells"][f"{n}_{b[0]:g}_{b[1]:g}"] = {
                "median_stream": float(med[i, j]), "q25": float(q25[i, j]), "median_person": float(q50[i, j]),
                "q75": float(q75[i, j]), "mean_person": float(mean[i, j]), "rank": float(rank[i, j]),
                "inside_iqr": bool(q25[i, j] <= med[i, j] <= q75[i, j])}
    return out


# ---------------------------------------------------------------------------------------------- report
def run_report(out: Path, lead: int = LEAD_MODES, streams: int = 64, seed: int = 0, log=print) -> dict:
    """Fit on the train people, check against train and val people, write ``slow.md`` / ``slow.json``."""
    fm = state_mod.FaceModel.load()
    tr = piece_states(data.load_pieces(None, split="train"), fm, lead)
    va = piece_states(data.load_pieces(None, split="val"), fm, lead)
    te = piece_states(data.load_pieces(None, split="test"), fm, lead)
    names = signal_names(lead)
    model = fit_var(slow_series(tr), names=names)
    model.info.update({"face_model": str(state_mod.DEFAULT_PATH.relative_to(data.ROOT)),
                       "data": data.describe_data(None), "train_pieces": len(tr),
                       "train_seconds": round(sum(len(s) for _, s in tr) / FPS, 1)})
    rho = model.spectral_radius()
    ptr, pva, pout = people_powers(tr), people_powers(va), people_powers(va + te)
    ctr, cva = check(model, ptr, streams, seed), check(model, pva, streams, seed)
    cout = check(model, pout, streams, seed)
    # the gain that puts the median stream at the median train person in 0.1-0.5 Hz (median over signals):
    # the equal-weight fit is the MEAN person, and the mean sits above the median (a few mobile people)
    g = [math.sqrt(v["median_person"] / v["median_stream"]) for k, v in ctr["cells"].items() if k.endswith("_0.1_0.5")]
    gain = float(np.median(g))
    ctr_g, cva_g, cout_g = (check(model, pp, streams, seed, gain) for pp in (ptr, pva, pout))
    # the analytic spectrum of the VAR against the simulated 5-fps samples (the model's own band powers)
    z = simulate_slow(model, 4000, 16, seed + 1)
    f, pz = ssignal.welch(z, fs=model.rate, nperseg=256, axis=1)
    sel = (f >= 0.1) & (f < 0.5)
    sim_b = pz[:, sel].mean(0).sum(0) * (f[1] - f[0])
    ana_b = var_psd(model, f[sel]).sum(0) * (f[1] - f[0])
    x = simulate(model, SEGMENT, streams, seed)
    bp = band_powers(x, ((0.0, 0.5), (0.5, 12.5)))
    res = {"model": model.to_json(), "spectral_radius": rho, "check_train": ctr, "check_val": cva,
           "check_outside_train": cout, "median_gain": gain, "gains_per_signal": g,
           "check_train_gain": ctr_g, "check_val_gain": cva_g, "check_outside_train_gain": cout_g,
           "share_above_0.5": (bp[:, 1].sum(0) / bp.sum((0, 1))).tolist(),
           "val_people": len(pva), "train_people": len(ptr), "outside_train_people": len(pout),
           "spectrum_0.1_0.5": {"simulated": sim_b.tolist(), "analytic": ana_b.tolist()}}
    out.mkdir(parents=True, exist_ok=True)
    (out / "slow.json").write_text(json.dumps(res, indent=1) + "\n")
    (out / "slow.md").write_text("\n".join(report_lines(res)) + "\n")
    log(f"slow: wrote {out / 'slow.md'}")
    return res


def _table(c: dict, band: str = "_0.1_0.5") -> list[str]:
    L = ["| signal | median stream | people q25 | median person | q75 | mean person | rank | inside IQR |",
         "|---|---:|---:|---:|---:|---:|---:|---|"]
    for k, v in c["cells"].items():
        if k.endswith(band):
            L.append(f"| {k[:-len(band)]} | {v['median_stream']:.3g} | {v['q25']:.3g} | {v['median_person']:.3g} | "
                     f"{v['q75']:.3g} | {v['mean_person']:.3g} | {v['rank']:.2f} | {'yes' if v['inside_iqr'] else '**no**'} |")
    ins = [v["inside_iqr"] for k, v in c["cells"].items() if k.endswith(band)]
    return L + ["", f"Inside the people's interquartile range: {sum(ins)}/{len(ins)} signals.", ""]


def report_lines(res: dict) -> list[str]:
    m = res["model"]
    L = ["# The slow layer, first fit (issue 27 item 3; Python only)", "",
         "Made by `python -m training.slow report` (`training/slow.py`: what is fitted and how). A VAR(2) at 5 fps over "
         f"the semantic state's pose and the first {len(m['names']) - 4} face-model modes, band-limited to "
         f"{m['band_hz'][0]}-{m['band_hz'][1]} Hz, fitted on the train people with every person weighing the same "
         f"({m['info']['people']} people, {m['info']['series']} pieces of >= {MIN_SECONDS:g} s, "
         f"{m['info']['train_seconds']} s; data {m['info']['data']}). Spectral radius of the companion matrix: "
         f"{res['spectral_radius']:.3f} (stable below 1). Not yet in the weights file, the crate or training.", "",
         "Check: 64 simulated 20-s streams of the layer alone (linear interpolation to 25 fps), 0.1-0.5 Hz power "
         "per signal (Welch 10-s segments, the sum of the PSD bins, state units squared: dx, dy in normalised "
         "face units, dlog_scale, droll in radians, mode coefficients), against each real person's raw state "
         "(not band-limited; each person the mean of their pieces of >= 10 s, every person weighing the same). "
         "`rank` = share of people below the median stream; the band rule of METRICS.md asks for 0.25-0.75. "
         f"The layer alone keeps {100 * max(res['share_above_0.5']):.1f}% or less of each signal's power above "
         "0.5 Hz (the generator's part), so only 0.1-0.5 Hz is judged here.", "",
         f"People with pieces of >= 10 s: train {res['train_people']}, val {res['val_people']}, outside train (val + "
         f"test) {res['outside_train_people']}. The val split has a single such person, so the val check is one "
         "person's powers; the people outside train are shown as a diagnostic (no choice below uses them).", "",
         "## Gain 1 (the fit as it is: the mean person)", "", "### Train people (the fit's own)", ""]
    L += _table(res["check_train"])
    L += ["### Val people (not fitted)", ""] + _table(res["check_val"])
    L += ["### People outside train (val + test; diagnostic)", ""] + _table(res["check_outside_train"])
    g = res["median_gain"]
    L += [f"## Gain {g:.2f} (the median stream at the median train person)", "",
          "Weighting people equally fits the mean person, and the mean lies above the median person (a few mobile "
          "people set it: see the mean and median columns), so at gain 1 the layer is livelier than most people. "
          f"Per signal, sqrt(median person / median stream) on the train people is "
          f"{', '.join(f'{x:.2f}' for x in res['gains_per_signal'])}; their median, {g:.2f}, scales every signal:", "",
          "### Train people", ""] + _table(res["check_train_gain"])
    L += ["### Val people", ""] + _table(res["check_val_gain"])
    L += ["### People outside train (diagnostic)", ""] + _table(res["check_outside_train_gain"])
    sp = res["spectrum_0.1_0.5"]
    L += ["## The fitted spectrum", "",
          "Power in 0.1-0.5 Hz of the 5-fps VAR samples (16 streams x 4,000 samples, Welch 256): simulated vs the "
          "analytic VAR spectrum (`slow.var_psd`), per signal:", "",
          "| signal | simulated | analytic | ratio |", "|---|---:|---:|---:|"]
    for n, a, b in zip(m["names"], sp["simulated"], sp["analytic"]):
        L.append(f"| {n} | {a:.3g} | {b:.3g} | {a / b:.3f} |")
    L += ["", "## What is next", "",
          "- One gain for every stream makes every stream the same kind of person; real people differ by an order "
          "of magnitude. A per-stream gain drawn from the people's spread would make the streams' spread real too "
          "(and the median stream typical).",
          "- The layer is to be added to the generator's state before the bound and trained with it in the loop "
          "(issue 27 items 3-4); the generator then has to stop filling 1-2 Hz.", ""]
    return L


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.slow", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("report", help="fit on the train people, check on train and val, write slow.md/json")
    r.add_argument("--out", default=str(data.ROOT / "reports" / "issue27" / "slow-layer"))
    r.add_argument("--modes", type=int, default=LEAD_MODES, help="leading modes modelled (default 8)")
    r.add_argument("--streams", type=int, default=64)
    r.add_argument("--seed", type=int, default=0)
    f = sub.add_parser("fit", help="fit the layer on the train people and write it (safetensors)")
    f.add_argument("--out", default=str(DEFAULT_PATH))
    f.add_argument("--modes", type=int, default=LEAD_MODES)
    f.add_argument("--gain", type=float, default=DEFAULT_GAIN, help=f"the file's amplitude (default {DEFAULT_GAIN})")
    a = sub.add_parser("attach", help="add a fitted layer to a semantic weights file (open loop)")
    a.add_argument("src")
    a.add_argument("out")
    a.add_argument("--layer", default=str(DEFAULT_PATH))
    a.add_argument("--gain", type=float, default=None, help="override the layer's amplitude")
    a.add_argument("--static", action="store_true",
                   help="zero the generator's head: the face moves by the slow layer alone")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "report":
            run_report(Path(args.out), args.modes, args.streams, args.seed)
        elif args.cmd == "fit":
            p = fit_layer(args.modes, args.gain).save(args.out)
            print(f"slow: wrote {p}")
        else:
            attach(args.src, args.out, SlowLayer.load(args.layer, args.gain), static=args.static)
            print(f"slow: wrote {args.out}")
    except (SlowError, data.DataError, state_mod.StateError, export.ExportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
