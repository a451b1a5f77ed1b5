"""Re-extracts a few shared clips with the project's extractor and compares them with the shared reference
landmarks: the figure the README quotes ("extraction matches the shared landmarks within X% of the IOD").

    .venv/bin/python scripts/reextract_report.py [--data ../shared/data] [--clips N] [--out reports/data]

Clips: one clip from each of N source repositories (in name order) whose reference detection rate is 1.0
and that last 2-10 s (a deterministic choice; ``--clip NAME`` picks explicitly, repeatable). Each is run through
``training.extract.extract_video`` at the video's own frame rate (``fps=0``, so frames align with the
reference) with otherwise default settings (those of the reference extraction). Error per frame: mean
distance of the 68 points to the reference's, over the reference's inter-ocular distance (outer eye
corners 36-45), on frames where both have a face. Writes ``reextract.md`` and ``reextract.json``.
Needs dlib (``dlib-bin``, ``face-recognition-models``: ``bash training/setup.sh``) and the videos.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from training import data, extract  # noqa: E402


def pick_clips(data_dir: Path, n: int) -> list[str]:
    rows = list(csv.DictReader(open(data_dir / "clips.tsv"), delimiter="\t"))
    rows = [r for r in rows if float(r["det_rate"]) >= 1.0 and 2.0 <= float(r["sec"]) <= 10.0
            and (data_dir / "videos" / r["clip"]).is_file()]
    rows.sort(key=lambda r: r["clip"])
    out, repos = [], set()
    for r in rows:
        if r["repo"] not in repos:
            out.append(r["clip"])
            repos.add(r["repo"])
        if len(out) == n:
            break
    return out


def compare(data_dir: Path, clip: str) -> dict:
    ref = np.load(data_dir / "landmarks" / (clip + ".npz"))
    t0 = time.time()
    got = extract.extract_video(data_dir / "videos" / clip, extract.ExtractConfig(fps=0))
    secs = time.time() - t0
    a, b = np.asarray(ref["landmarks"], np.float64), np.asarray(got["landmarks"], np.float64)
    t = min(len(a), len(b))
    a, b = a[:t], b[:t]
    ok = np.isfinite(a).all((1, 2)) & np.isfinite(b).all((1, 2))
    iod = np.linalg.norm(a[:, 45] - a[:, 36], axis=-1)
    err = np.linalg.norm(a - b, axis=-1).mean(-1) / iod
    e = err[ok]
    return {"clip": clip, "size": [int(v) for v in ref["size"]], "iod_px": float(np.median(iod[ok])), "frames": int(t), "frames_compared": int(ok.sum()), "reference_frames": int(len(ref["landmarks"])),
            "extracted_frames": int(len(got["landmarks"])), "mean_error_iod": float(e.mean()),
            "median_error_iod": float(np.median(e)), "p95_error_iod": float(np.percentile(e, 95)),
            "max_error_iod": float(e.max()), "exact_frames": float((err[ok] < 1e-9).mean()), "seconds": round(secs, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=data.DEFAULT_DATA_DIR, help="shared data folder (clips.tsv, videos/, landmarks/)")
    ap.add_argument("--clips", type=int, default=5, help="how many clips to re-extract (default 5)")
    ap.add_argument("--clip", action="append", default=None, help="a clip name from clips.tsv (repeatable)")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "data", help="output folder")
    a = ap.parse_args(argv)
    if not (a.data / "clips.tsv").is_file():
        print(f"error: {a.data}/clips.tsv not found; pass --data DIR with the shared data", file=sys.stderr)
        return 1
    clips = a.clip or pick_clips(a.data, a.clips)
    if not clips:
        print("error: no clip with a video and a full reference detection; pass --clip NAME", file=sys.stderr)
        return 1
    rows = []
    for c in clips:
        r = compare(a.data, c)
        print(f"{c}: mean {100 * r['mean_error_iod']:.2f}% IOD over {r['frames_compared']} frames ({r['seconds']} s)", flush=True)
        rows.append(r)
    a.out.mkdir(parents=True, exist_ok=True)
    cmd = "python scripts/reextract_report.py " + " ".join(argv if argv is not None else sys.argv[1:])
    (a.out / "reextract.json").write_text(json.dumps({"command": cmd.strip(), "clips": rows}, indent=1) + "\n")
    L = ["# Re-extraction against the shared reference landmarks", "",
         f"Command: `{cmd.strip()}`. Each clip's video re-extracted with `training.extract.extract_video` "
         "(dlib HOG detection on a 320-px copy every 4th frame, 68-point shape predictor; the video's own frame "
         "rate) and compared with `landmarks/<clip>.npz` frame by frame: mean point distance over the "
         "reference's inter-ocular distance (outer eye corners), frames where both found a face.", "",
         "| clip | video px | IOD px | frames compared | mean % IOD | median | p95 | max | identical frames | time s |",
         "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        L.append(f"| {r['clip']} | {r['size'][0]}x{r['size'][1]} | {r['iod_px']:.0f} | {r['frames_compared']} / {r['reference_frames']} | {100 * r['mean_error_iod']:.2f} | "
                 f"{100 * r['median_error_iod']:.2f} | {100 * r['p95_error_iod']:.2f} | {100 * r['max_error_iod']:.2f} | "
                 f"{100 * r['exact_frames']:.0f}% | {r['seconds']} |")
    allv = np.concatenate([[r["mean_error_iod"]] for r in rows])
    L += ["", f"Over the {len(rows)} clips: mean error {100 * allv.min():.2f}-{100 * allv.max():.2f}% of the IOD per clip "
          "(identical frames show the pipeline can reproduce the reference exactly; where frames differ, by about a "
          "pixel, the cause (video decoder, resize, or a detection box that moved) is not isolated)."]
    (a.out / "reextract.md").write_text("\n".join(L) + "\n")
    print(f"wrote {a.out}/reextract.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
