"""Issue 27 item 5: the reference set of "faces unlike the mean face" (role: build the references).

``python scripts/issue27_unusual_refs.py [--out reports/issue27/unusual-faces/refs.npz]``

Every candidate is a real FIRST frame of a piece of the val or test split (``data.load_pieces``, the shared
``data`` and ``data-long`` folders), normalised from itself (``data.fit_norm``, as reference inference
does). Its distance from the mean face is the Mahalanobis distance of its K = 24 mode coefficients with the
face model's variances: ``d = sqrt(sum_k a_k^2 / lambda_k)`` (``a = B^T (y - m)``, SPEC 9.3).

Groups (one reference per person in the real groups):
- ``unusual``: real references beyond the 90th percentile of ``d`` over all candidate first frames (the
  farthest piece of each such person);
- ``synthetic``: the mean face (``assets/faces/mean.json``) and two frontal bases (the real first frames
  with the smallest ``(a_1/s_1)^2 + (a_2/s_2)^2`` among 40 candidates nearest the median ``d``), each turned by +-2 sigma of mode 1 (yaw) and mode 2 (pitch) and with the mouth open (+2 sigma of mode 3):
  ``y' = y + 2 sqrt(lambda_j) B_j`` added to the aligned shape, the pose re-applied;
- ``typical``: the control group, the real references of other people whose ``d`` lies nearest the median.

Writes ``refs.npz`` (``refs (N, 136)`` f32 normalised, ``group``, ``name``, ``person``, ``dist``, ``a``
(N, K) of each reference as built, ``real40``: frame 40 of a real reference's own piece, NaN for synthetic) and ``refs.json`` (the same, readable, with the percentiles).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from training import data  # noqa: E402
from training import state as S  # noqa: E402

OUT = ROOT / "reports" / "issue27" / "unusual-faces"
N_UNUSUAL = 8
N_TYPICAL = 8
N_BASES_REAL = 2
SIGMAS = 2.0
VARIANTS = (("yaw+", 0, +1), ("yaw-", 0, -1), ("pitch+", 1, +1), ("pitch-", 1, -1), ("mouth+", 2, +1))


def coefficients(fm: S.FaceModel, x: np.ndarray) -> np.ndarray:
    """Mode coefficients (N, K) of normalised frames (N, 136)."""
    t = fm.torch()
    return S.encode(torch.from_numpy(np.asarray(x, np.float64)), torch.zeros(4, dtype=torch.float64),
                    t["mean"], t["basis"])[:, S.POSE:].numpy()


def mahalanobis(fm: S.FaceModel, a: np.ndarray) -> np.ndarray:
    return np.sqrt((a ** 2 / fm.lam).sum(-1))


def shift_mode(fm: S.FaceModel, x: np.ndarray, mode: int, sigmas: float) -> np.ndarray:
    """``x (136,)`` with ``sigmas sqrt(lambda_mode) B_mode`` added to its aligned shape, pose re-applied."""
    t = fm.torch()
    xt = torch.from_numpy(np.asarray(x, np.float64))[None]
    p = S.pose(xt, t["mean"])
    s = S.encode(xt, p, t["mean"], t["basis"])
    ident = S.identity(xt, t["mean"], t["basis"])
    s = s.clone()
    s[0, S.POSE + mode] += sigmas * float(np.sqrt(fm.lam[mode]))
    return S.decode(s, p, ident, t["basis"])[0].numpy()


def candidates() -> list[dict]:
    out = []
    for split in ("val", "test"):
        for i, p in enumerate(data.load_pieces(None, split=split)):
            f0 = p.landmarks[0]
            nrm = data.fit_norm(f0)
            x = data.normalise(f0, nrm).reshape(-1).astype(np.float64)
            x40 = data.normalise(p.landmarks[40], nrm).reshape(-1).astype(np.float64)
            out.append({"split": split, "person": p.person, "piece": i, "clip": p.clip, "x": x, "x40": x40})
    return out


def build(fm: S.FaceModel) -> dict:
    cand = candidates()
    x = np.stack([c["x"] for c in cand])
    a = coefficients(fm, x)
    d = mahalanobis(fm, a)
    p90, p50 = float(np.percentile(d, 90)), float(np.median(d))
    rows = []                                          # (group, name, person, x, real frame 40 or NaN)
    nan = np.full(x.shape[1], np.nan)

    # (a) unusual: beyond p90, the farthest piece of each person
    far = {}
    for i in np.argsort(-d):
        if d[i] <= p90:
            break
        far.setdefault(cand[i]["person"], i)
    unusual = list(far.values())[:N_UNUSUAL]
    for i in unusual:
        rows.append(("unusual", f"{cand[i]['split']}:{cand[i]['person']}", cand[i]["person"], x[i], cand[i]["x40"]))
    used = {cand[i]["person"] for i in unusual}

    # (c) typical: nearest the median, one per person, other people
    typ = {}
    for i in np.argsort(np.abs(d - p50)):
        pr = cand[i]["person"]
        if pr in used or pr in typ:
            continue
        typ[pr] = i
        if len(typ) == N_TYPICAL:
            break
    used |= set(typ)

    # (b) synthetic: mean face + frontal bases (the mean face, two near-median frontal real faces)
    mean = np.asarray(json.loads((ROOT / "assets" / "faces" / "mean.json").read_text())["points"], np.float64).reshape(-1)
    rows.append(("synthetic", "mean", "", mean, nan))
    front = (a[:, 0] ** 2 / fm.lam[0] + a[:, 1] ** 2 / fm.lam[1])
    near_med = [i for i in np.argsort(np.abs(d - p50)) if cand[i]["person"] not in used][:40]
    bases, seen = [], set()                            # (the mean face's own turns: a mean face turned is
                                                       #  still near the mean; CPU is scarce, left out)
    for i in sorted(near_med, key=lambda i: front[i]):
        if cand[i]["person"] in seen:
            continue
        seen.add(cand[i]["person"])
        bases.append((f"{cand[i]['split']}:{cand[i]['person']}", cand[i]["person"], x[i]))
        if len(bases) == N_BASES_REAL:
            break
    for bname, person, bx in bases:
        for vname, mode, sign in VARIANTS:
            rows.append(("synthetic", f"{bname} {vname}", person, shift_mode(fm, bx, mode, sign * SIGMAS), nan))
    for pr, i in typ.items():
        rows.append(("typical", f"{cand[i]['split']}:{pr}", pr, x[i], cand[i]["x40"]))

    refs = np.stack([r[3] for r in rows]).astype(np.float32)
    ar = coefficients(fm, refs)
    return {"refs": refs, "group": np.array([r[0] for r in rows]), "name": np.array([r[1] for r in rows]),
            "person": np.array([r[2] for r in rows]), "dist": mahalanobis(fm, ar), "a": ar,
            "real40": np.stack([r[4] for r in rows]).astype(np.float32),
            "info": {"candidates": len(cand), "people": len({c["person"] for c in cand}), "dist_p50": p50,
                     "dist_p90": p90, "dist_max": float(d.max()),
                     "bases": [b[0] for b in bases], "sigmas": SIGMAS}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(OUT / "refs.npz"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    fm = S.FaceModel.load()
    r = build(fm)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, **{k: v for k, v in r.items() if k != "info"})
    sq = np.sqrt(fm.lam)
    js = {**r["info"], "command": "python scripts/issue27_unusual_refs.py",
          "refs": [{"group": str(g), "name": str(n), "dist": round(float(dd), 3),
                    "a_over_sigma_1_3": [round(float(v), 2) for v in (aa[:3] / sq[:3])]}
                   for g, n, dd, aa in zip(r["group"], r["name"], r["dist"], r["a"])]}
    out.with_suffix(".json").write_text(json.dumps(js, indent=1) + "\n")
    for e in js["refs"]:
        print(f"{e['group']:<10} {e['name']:<28} d={e['dist']:6.2f} a1..3/s={e['a_over_sigma_1_3']}")
    print(f"{js['candidates']} candidate first frames of {js['people']} people: median d {js['dist_p50']:.2f}, "
          f"p90 {js['dist_p90']:.2f} -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
