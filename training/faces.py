"""Reference faces and the landmark-order figure shipped in ``assets/``.

``python -m training.faces [--data DIR] [--out assets]`` writes, from the TRAIN split only:

- ``assets/faces/mean.json``: the mean face. Every train frame is normalised on its own (docs/SPEC.md
  section 2, K = 1: bounding-box centre at (0.5, 0.5), size ``face_size``), then averaged point-wise.
- ``assets/faces/face<i>.json``: one single frame per chosen person (the frame of their longest piece
  that is closest to that piece's median shape, so the face is neither blinking nor mid-word), normalised
  the same way. The viewer and the CLI list them.
- ``assets/landmarks.png``: the mean face with every point numbered and the regions coloured, the figure
  of the README's Conventions section.

Face files are JSON: ``{"points": [[x, y] x 68], "coords": "normalised", "source": ...}``.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from training import data


def _normalised_frames(piece: data.Piece) -> np.ndarray:
    """Every frame of a piece normalised on its own, (T, 68, 2)."""
    out = np.empty_like(piece.landmarks)
    for t, frame in enumerate(piece.landmarks):
        out[t] = data.normalise(frame, data.fit_norm(frame[None]))
    return out


def representative_frame(piece: data.Piece) -> np.ndarray:
    """The frame of a piece closest (RMS, normalised) to the piece's median normalised shape, (68, 2)."""
    frames = _normalised_frames(piece)
    med = np.median(frames, axis=0)
    d = np.sqrt(((frames - med) ** 2).sum(-1).mean(-1))
    return frames[int(np.argmin(d))]


def _write_face(path: Path, points: np.ndarray, source: str) -> None:
    obj = {"points": np.round(points.astype(float), 6).tolist(), "coords": "normalised", "source": source}
    path.write_text(json.dumps(obj) + "\n")


def draw_landmark_figure(points: np.ndarray, path: Path) -> None:
    """Numbered 68 points, one colour per region, y down as in images."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    colours = plt.get_cmap("tab10")
    for i, (name, idx) in enumerate(data.REGIONS.items()):
        p = points[idx]
        closed = name.endswith("eye") or name.endswith("lips")
        q = np.vstack([p, p[:1]]) if closed else p
        ax.plot(q[:, 0], q[:, 1], "-", color=colours(i), lw=1.5, label=f"{name} {idx[0]}-{idx[-1]}")
        ax.scatter(p[:, 0], p[:, 1], s=12, color=colours(i), zorder=3)
    for j, (x, y) in enumerate(points):
        ax.annotate(str(j), (x, y), fontsize=7, xytext=(3, -3), textcoords="offset points")
    ax.set_xlim(0.2, 0.8)
    ax.set_ylim(0.8, 0.2)  # y down
    ax.set_aspect("equal")
    ax.set_title("68 landmarks, iBUG/dlib order (subject's right = image left), model space")
    ax.legend(loc="lower left", fontsize=7, ncol=3)
    ax.set_xlabel("x (right)")
    ax.set_ylabel("y (down)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="data folder (default: the shared real data)")
    ap.add_argument("--out", default=str(data.ROOT / "assets"),
                    help="assets folder to write faces/ and landmarks.png into (default: the repository's assets/)")
    ap.add_argument("--faces", type=int, default=4, help="how many single reference faces to write")
    ap.add_argument("--seed", type=int, default=0, help="seed for choosing the people")
    args = ap.parse_args(argv)

    pieces = data.load_pieces(args.data, split="train")
    if not pieces:
        raise SystemExit("faces: no train pieces found; point --data at a folder with clips.tsv and landmarks/")
    out = Path(args.out)
    (out / "faces").mkdir(parents=True, exist_ok=True)

    frames = np.concatenate([_normalised_frames(p) for p in pieces])
    mean = frames.mean(axis=0)
    _write_face(out / "faces" / "mean.json", mean, f"mean of {len(frames)} train frames")

    longest: dict[str, data.Piece] = {}
    for p in pieces:
        if p.person not in longest or len(p) > len(longest[p.person]):
            longest[p.person] = p
    people = sorted(longest)
    rng = np.random.default_rng(args.seed)
    chosen = sorted(rng.choice(people, size=min(args.faces, len(people)), replace=False))
    for i, person in enumerate(chosen):
        p = longest[person]
        name = f"face{i + 1}"
        _write_face(out / "faces" / f"{name}.json", representative_frame(p), f"{p.clip} (train split)")
        print(f"faces: {name}.json from {p.clip}")
    draw_landmark_figure(mean, out / "landmarks.png")
    print(f"faces: mean of {len(frames)} frames -> {out / 'faces' / 'mean.json'}; figure {out / 'landmarks.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
