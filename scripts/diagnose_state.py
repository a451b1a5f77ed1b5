"""Where a semantic model's streams sit in the state (issue 16 diagnosis): free-runs a model from every
val piece's first frame and reports, against the same val people,

- the mean change of log-scale from the reference, per second (in landmarks and in the state): a
  constant offset that the D's pose jitter could hide;
- the spread of every expression mode within a stream over its last 10 s (in units of sqrt(lambda), RMS
  over streams) against the real spread of the same mode within the val pieces;
- the speed per second against the real val speed.

Usage: ``python scripts/diagnose_state.py MODEL.safetensors [--seconds 30] [--out reports/training/diagnose-NAME.md]``
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from training import data, longeval as LE, models, export  # noqa: E402
from training.state import FaceModel  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", type=Path)
    ap.add_argument("--seconds", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    gen = export.load(args.model)
    if not gen.cfg.semantic:
        print("error: a landmark-state model has no semantic state to diagnose", file=sys.stderr)
        return 2
    pcs = data.load_pieces(None, split="val")
    norm = [data.normalise(p.landmarks, data.fit_norm(p.landmarks[0], data.FACE_SIZE)).reshape(len(p), 136) for p in pcs]
    refs = np.stack([x[0] for x in norm]).astype(np.float32)
    n = args.seconds * data.FPS
    x = models.generate(gen, refs, n, models.NoiseSettings(), seed=args.seed)
    fm = FaceModel.load()
    ls = LE.pose_change(x.reshape(len(refs), n, 68, 2), refs.reshape(-1, 68, 2))["logscale"].reshape(len(refs), n)
    st = np.stack([fm.encode_seq(x[i], refs[i]) for i in range(len(refs))])
    lam = np.sqrt(fm.lam)
    # within-stream spread (RMS over streams of the std over time), so identity differences do not count
    gen_sd = np.sqrt((st[:, -250:, 4:].std(1) ** 2).mean(0)) / lam
    real_sd = np.sqrt(np.mean([fm.encode_seq(v)[:, 4:].std(0) ** 2 for v in norm], 0)) / lam
    sp = np.linalg.norm(np.diff(np.concatenate([refs[:, None], x], 1).reshape(len(refs), n + 1, 68, 2), axis=1), axis=-1).mean((0, 2))
    real_sp = float(np.mean(np.concatenate([np.linalg.norm(np.diff(v.reshape(-1, 68, 2), axis=0), axis=-1).mean(-1) for v in norm])))
    secs = range(0, n, data.FPS)
    lines = [f"# State diagnosis: `{args.model}`", "",
             f"Made by `python scripts/diagnose_state.py {args.model}`: {len(refs)} val references (each val piece's "
             f"first frame), seed {args.seed}, {args.seconds} s free-run, default noise.", "",
             "| second | mean log-scale change (landmarks) | mean dlog_scale (state) | speed / real |", "|---:|---:|---:|---:|"]
    for s in secs:
        lines.append(f"| {s // data.FPS} | {ls[:, s].mean():+.3f} | {st[:, s, 2].mean():+.3f} | "
                     f"{sp[s:s + data.FPS].mean() / real_sp:.2f} |")
    lines += ["", "Expression modes: spread within a stream (last 10 s) or a real val piece, sqrt(lambda) units, RMS over streams:", "",
              "| mode | " + " | ".join(str(k + 1) for k in range(fm.modes)) + " |",
              "|---|" + "---:|" * fm.modes,
              "| generated | " + " | ".join(f"{v:.2f}" for v in gen_sd) + " |",
              "| real | " + " | ".join(f"{v:.2f}" for v in real_sd) + " |",
              "| ratio | " + " | ".join(f"{g / r:.2f}" for g, r in zip(gen_sd, real_sd)) + " |", ""]
    text = "\n".join(lines)
    out = args.out or ROOT / "reports" / "training" / f"diagnose-{args.model.stem}.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
