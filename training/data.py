"""The real head-motion dataset: cleaning, data folders, splits, training and evaluation windows, statistics.

The path from video to training windows (docs/SPEC.md sections 1-3 are the contract), by module:

- ``training.extract``: video -> 68 dlib landmarks per frame, in the npz format of the shared reference;
- here: ``load_clip`` / ``clean_clip`` / ``load_pieces``: npz -> cleaned 25 fps pieces (short glitches and
  gaps interpolated, split at discontinuities and long gaps, short pieces dropped) for ANY folder of such
  npz; ``make_splits``: person-disjoint splits; ``WindowSampler`` / ``eval_windows``: training pairs and
  evaluation windows; ``write_stats``: the per-split statistics report;
- ``training.landmarks`` (re-exported here): ``fit_norm`` / ``normalise`` / ``denormalise``, the one
  causal, invertible pixel <-> model mapping (SPEC.md section 2); ``derivatives``, velocities and
  accelerations, THE function used for real and generated sequences; ``flip`` / ``augment``.

Command line (``python -m training.data -h``): ``extract``, ``clean``, ``split``, ``stats``.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import os
import sys
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from training import extract
from training.landmarks import (  # noqa: F401  (the model-space conventions, re-exported: data.normalise, ...)
    FACE_SIZE, FPS, MIRROR, N_POINTS, REGIONS, DataError, NormParams, augment, denormalise, derivatives, fit_norm,
    flip, normalise)

# --------------------------------------------------------------------------------------------------
# constants
# --------------------------------------------------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA_DIR = Path(os.environ.get("HEADMOTION_DATA", ROOT.parent / "shared" / "data"))
"""The shared real data folder: ``$HEADMOTION_DATA`` or ``<repo>/../shared/data``."""
DEFAULT_LONG_DIR = Path(os.environ.get("HEADMOTION_DATA_LONG", ROOT.parent / "shared" / "data-long"))
"""The long real clips (15-71 s, 6 people, all in train): ``$HEADMOTION_DATA_LONG`` or
``<repo>/../shared/data-long``. The default data (no ``--data``) is both folders (:func:`data_folders`)."""
SPLITS_FILE = ROOT / "training" / "splits.json"
"""The committed person-disjoint split of the shared data (``python -m training.data split``)."""
SPLIT_NAMES = ("train", "val", "test")
SPLIT_FRACTIONS = {"train": 0.70, "val": 0.15, "test": 0.15}
SPLIT_SEED = 0

FPS_OVERRIDES = {
    # Tagged 10 fps, but its per-frame motion (median mouth-opening change 0.011 IOD per frame, head
    # centre 0.006 IOD per frame) matches the 25 fps clips (0.019 / 0.011) and would be 2.5x too slow as
    # real 10 fps: it is VoxCeleb footage (25 fps) with a wrong container rate. Read it as 25 fps.
    "wyhsirius+LIA/data/vox/driving1.mp4": 25.0,
}
"""Clips (as named in ``clips.tsv``) whose container frame rate is wrong: clip -> true fps."""

NPZ_KEYS = ("landmarks", "detected", "det_score", "fps", "size", "repo", "path", "blob")


# --------------------------------------------------------------------------------------------------
# clips and pieces
# --------------------------------------------------------------------------------------------------
@dataclass
class Clip:
    """One extracted video, as stored in an npz (pixel coordinates, the clip's own frame rate)."""

    name: str
    landmarks: np.ndarray      # (T, 68, 2) float32 pixels, NaN where no face
    detected: np.ndarray       # (T,) int8: 1 detected, 2 tracked, 0 detection failed (tracked), -1 none
    det_score: np.ndarray      # (T,) float32, NaN on frames without a detection
    fps: float
    size: tuple[int, int]      # (width, height) pixels
    repo: str = ""
    path: str = ""
    blob: str = ""


@dataclass
class Piece:
    """A cleaned, continuous stretch of one clip at 25 fps (pixel coordinates)."""

    name: str                  # "<clip>#<index>"
    person: str
    clip: str
    start: int                 # index of the first frame in the clip's 25 fps timeline (t = start / 25 s)
    landmarks: np.ndarray      # (T, 68, 2) float32 pixels, all finite

    def __len__(self) -> int:
        return int(self.landmarks.shape[0])


def load_clip(path: str | os.PathLike, name: str | None = None) -> Clip:
    """Read one npz in the shared format; a malformed file raises :class:`DataError` naming the problem."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            files = set(z.files)
            if "landmarks" not in files:
                raise DataError(f"{path}: no 'landmarks' array; re-extract it with "
                                f"`python -m training.data extract`")
            lm = np.asarray(z["landmarks"], dtype=np.float32)
            if lm.ndim != 3 or lm.shape[1:] != (N_POINTS, 2):
                raise DataError(f"{path}: landmarks have shape {lm.shape}, expected (T, 68, 2) "
                                f"(68 dlib points per frame)")
            t = lm.shape[0]
            if "detected" in files:
                det = np.asarray(z["detected"]).astype(np.int8)
            else:
                det = np.where(np.isfinite(lm).all(axis=(1, 2)), 1, -1).astype(np.int8)
            score = (np.asarray(z["det_score"], dtype=np.float32) if "det_score" in files
                     else np.full(t, np.nan, np.float32))
            if det.shape != (t,) or score.shape != (t,):
                raise DataError(f"{path}: 'detected'/'det_score' must have one value per frame ({t})")
            fps = float(z["fps"]) if "fps" in files else float("nan")
            if not (math.isfinite(fps) and 1.0 <= fps <= 1000.0):
                raise DataError(f"{path}: fps {fps} is missing or implausible; store the video's frame "
                                f"rate in 'fps'")
            size = tuple(int(v) for v in np.asarray(z["size"]).ravel()[:2]) if "size" in files else (0, 0)
            meta = {k: str(z[k]) if k in files else "" for k in ("repo", "path", "blob")}
    except DataError:
        raise
    except Exception as e:  # zipfile / OSError / bad pickle flag ...
        raise DataError(f"{path}: cannot read as npz ({e}); re-extract it with "
                        f"`python -m training.data extract`") from e
    lm = lm.copy()
    bad = ~np.isfinite(lm).all(axis=(1, 2)) | (det < 0)
    lm[bad] = np.nan
    det = det.copy()
    det[bad] = -1
    return Clip(name=name if name is not None else path.name.removesuffix(".npz"), landmarks=lm,
                detected=det, det_score=score, fps=fps, size=size, **meta)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------------
# cleaning
# --------------------------------------------------------------------------------------------------
@dataclass
class CleanConfig:
    """Thresholds of :func:`clean_clip` (motion in face sizes, durations in seconds)."""

    jump: float = 0.15         # a frame-to-frame median point displacement above this (face sizes) is a jump
    max_glitch: float = 0.2    # a jump away and back within this many seconds is a glitch (interpolated)
    max_gap: float = 0.2       # missing runs up to this many seconds are interpolated, longer ones split
    min_frames: int = 46       # pieces shorter than this (at 25 fps) are dropped


@dataclass
class CleanReport:
    """What :func:`clean_clip` changed or removed (frame counts at the clip's own frame rate)."""

    clips: int = 0
    frames_in: int = 0
    frames_missing: int = 0            # no face in the input
    frames_glitch: int = 0             # valid but rejected as a detector glitch
    frames_interpolated: int = 0       # filled by interpolation (short gaps and glitches)
    frames_trimmed: int = 0            # missing at the start/end of a clip, or inside long gaps
    splits_discontinuity: int = 0
    splits_gap: int = 0
    pieces_kept: int = 0
    pieces_dropped: int = 0
    frames_dropped_short: int = 0      # frames (25 fps) in pieces shorter than min_frames
    seconds_in: float = 0.0
    seconds_kept: float = 0.0
    dropped: list[str] = field(default_factory=list)   # "<clip>: <why>" for removed stretches

    def add(self, other: "CleanReport") -> None:
        for k, v in asdict(other).items():
            if k == "dropped":
                self.dropped.extend(other.dropped)
            else:
                setattr(self, k, getattr(self, k) + v)

    def summary(self) -> str:
        return (f"{self.clips} clips, {self.seconds_in:.1f} s in, {self.seconds_kept:.1f} s kept in "
                f"{self.pieces_kept} pieces; frames: {self.frames_missing} without face, "
                f"{self.frames_glitch} glitches, {self.frames_interpolated} interpolated, "
                f"{self.frames_trimmed} trimmed; splits: {self.splits_discontinuity} at discontinuities, "
                f"{self.splits_gap} at missing runs; {self.pieces_dropped} short pieces dropped "
                f"({self.frames_dropped_short} frames at 25 fps)")


def face_size_px(lm: np.ndarray) -> np.ndarray:
    """(..., 68, 2) -> (...): bounding-box size ``max(width, height)`` of each frame (NaN if missing)."""
    return np.maximum(np.ptp(lm[..., 0], axis=-1), np.ptp(lm[..., 1], axis=-1))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open runs ``[a, b)`` where the boolean ``mask`` is true."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[0::2].tolist(), d[1::2].tolist()))


def _resample(lm: np.ndarray, fps: float, first: int) -> tuple[int, np.ndarray]:
    """Linear resampling of frames ``first..first+T-1`` (times i/fps) to the 25 fps grid k/25 inside them.

    Returns ``(k0, (T', 68, 2))`` with ``k0`` the first 25 fps index. Identity when fps == 25.
    """
    t_n = lm.shape[0]
    if abs(fps - FPS) < 1e-6:
        return first, lm.astype(np.float32)
    t0, t1 = first / fps, (first + t_n - 1) / fps
    k0, k1 = int(math.ceil(t0 * FPS - 1e-9)), int(math.floor(t1 * FPS + 1e-9))
    if k1 < k0:
        return k0, np.zeros((0, N_POINTS, 2), np.float32)
    src = (np.arange(k0, k1 + 1) / FPS) * fps - first          # fractional source index
    src = np.clip(src, 0.0, t_n - 1)
    i0 = np.floor(src).astype(int)
    i1 = np.minimum(i0 + 1, t_n - 1)
    w = (src - i0)[:, None, None]
    return k0, ((1.0 - w) * lm[i0] + w * lm[i1]).astype(np.float32)


def clean_clip(clip: Clip, person: str = "", cfg: CleanConfig | None = None,
               fps: float | None = None) -> tuple[list[Piece], CleanReport]:
    """Clean one clip into 25 fps pieces.

    At the clip's own rate (``fps`` overrides ``clip.fps``, see :data:`FPS_OVERRIDES`):
    1. frames with NaN or ``detected == -1`` are missing;
    2. jumps: ``j_t = median_i |p_t,i - p_t-1,i| / size_t-1`` between consecutive present frames; a jump
       away followed within ``max_glitch`` s by a jump back to where it left (the frames after it are within
       ``jump`` of the frame before it) is a glitch: those frames become missing; any other jump is a
       discontinuity and the clip is split there;
    3. missing runs of at most ``max_gap`` s between present frames are linearly interpolated, longer runs
       split the clip, missing frames at either end are trimmed;
    4. each piece is resampled to 25 fps (linear in time) and dropped if shorter than ``min_frames``.
    """
    cfg = cfg or CleanConfig()
    fps = float(fps or clip.fps)
    lm = clip.landmarks.astype(np.float64)
    t_n = lm.shape[0]
    rep = CleanReport(clips=1, frames_in=t_n, seconds_in=t_n / fps)
    present = np.isfinite(lm).all(axis=(1, 2)) & (clip.detected >= 0)
    rep.frames_missing = int((~present).sum())
    size = face_size_px(lm)
    present &= size > 1.0            # a degenerate (collapsed) face counts as missing
    max_glitch = max(1, int(round(cfg.max_glitch * fps)))
    max_gap = max(1, int(round(cfg.max_gap * fps)))

    def jump(a: int, b: int) -> float:
        return float(np.median(np.linalg.norm(lm[b] - lm[a], axis=-1)) / size[a])

    # 2. glitches and discontinuities, walking present frames in order
    cuts: list[int] = []             # a piece starts at each cut
    idx = np.flatnonzero(present)
    k = 1
    while k < len(idx):
        a, b = idx[k - 1], idx[k]
        if b - a <= max_gap + 1 and jump(a, b) > cfg.jump:
            back = None              # first present frame within max_glitch after b that returns near a
            for kk in range(k + 1, len(idx)):
                c = idx[kk]
                if c - a > max_glitch + 1:
                    break
                if jump(a, c) <= cfg.jump:
                    back = kk
                    break
            if back is not None:
                glitch = idx[k:back]
                present[glitch] = False
                rep.frames_glitch += len(glitch)
                rep.dropped.append(f"{clip.name}: glitch at frames {glitch[0]}-{glitch[-1]} interpolated")
                k = back + 1
                continue
            cuts.append(int(b))
            rep.splits_discontinuity += 1
        k += 1

    # 3. gaps: interpolate short interior runs (unless a discontinuity lies across them), split at long ones
    cut_set = set(cuts)
    merged: list[list[int]] = []
    for a, b in _runs(present):
        if merged:
            e = merged[-1][1]                      # first missing frame after the previous run
            if a - e <= max_gap and a not in cut_set:
                left, right, n = lm[e - 1], lm[a], a - e + 1
                for j, t in enumerate(range(e, a), start=1):
                    lm[t] = left + (right - left) * (j / n)
                rep.frames_interpolated += a - e
                merged[-1][1] = b
                continue
            if a not in cut_set:
                rep.splits_gap += 1
                rep.dropped.append(f"{clip.name}: missing run of {a - e} frames at {e}-{a - 1}, split")
        merged.append([a, b])
    # discontinuities between adjacent present frames split inside a run
    final: list[tuple[int, int]] = []
    for a, b in merged:
        edges = [a] + sorted(c for c in cut_set if a < c < b) + [b]
        final.extend(zip(edges[:-1], edges[1:]))
    rep.frames_trimmed = t_n - sum(b - a for a, b in final)

    # 4. resample and drop short pieces
    pieces: list[Piece] = []
    for a, b in final:
        k0, res = _resample(lm[a:b], fps, a)
        if res.shape[0] < cfg.min_frames:
            rep.pieces_dropped += 1
            rep.frames_dropped_short += int(res.shape[0])
            rep.dropped.append(f"{clip.name}: piece at frames {a}-{b - 1} is {res.shape[0]} frames at 25 fps "
                               f"(< {cfg.min_frames}), dropped")
            continue
        pieces.append(Piece(name=f"{clip.name}#{len(pieces)}", person=person or clip.name, clip=clip.name,
                            start=k0, landmarks=res))
    rep.pieces_kept = len(pieces)
    rep.seconds_kept = sum(len(p) for p in pieces) / FPS
    return pieces, rep


# --------------------------------------------------------------------------------------------------
# data folders and splits
# --------------------------------------------------------------------------------------------------
@dataclass
class ClipEntry:
    """One clip of a data folder: its name, npz path, person and duration."""

    clip: str
    npz: Path
    person: str
    seconds: float
    fps: float | None = None   # override of the npz fps (FPS_OVERRIDES), None = trust the npz


def data_folders(data_dir=None) -> list[Path]:
    """The folders a data setting names: ``None`` or ``""`` -> the default data, :data:`DEFAULT_DATA_DIR`
    and :data:`DEFAULT_LONG_DIR` (when it holds a ``clips.tsv``); a string with ``os.pathsep`` (``a:b``) or
    a list -> each folder; any other path -> that folder alone (``--data ../shared/data`` pins the one shared
    folder without the long clips)."""
    if data_dir is None or (isinstance(data_dir, str) and not data_dir):
        return [DEFAULT_DATA_DIR] + ([DEFAULT_LONG_DIR] if (DEFAULT_LONG_DIR / "clips.tsv").is_file() else [])
    if isinstance(data_dir, (list, tuple)):
        return [Path(d) for d in data_dir]
    if isinstance(data_dir, str) and os.pathsep in data_dir:
        return [Path(d) for d in data_dir.split(os.pathsep) if d]
    return [Path(data_dir)]


def describe_data(data_dir=None) -> str:
    """The folders of a data setting, for logs and reports (``shared/data + shared/data-long``)."""
    return " + ".join("/".join(Path(d).resolve().parts[-2:]) for d in data_folders(data_dir))


def list_clips(data_dir=None) -> list[ClipEntry]:
    """The clips of the data folders of ``data_dir`` (:func:`data_folders`; default both shared folders),
    in folder order; a clip name met twice raises :class:`DataError`."""
    out: list[ClipEntry] = []
    seen: set[str] = set()
    for d in data_folders(data_dir):
        for e in _list_folder(d):
            if e.clip in seen:
                raise DataError(f"clip {e.clip} is in two data folders ({d}); give each folder once")
            seen.add(e.clip)
            out.append(e)
    return out


def _list_folder(data_dir: str | os.PathLike | None = None) -> list[ClipEntry]:
    """The clips of one data folder.

    With ``clips.tsv`` (the shared layout): one entry per row, npz at ``landmarks/<clip>.npz`` (or
    ``<clip>.npz`` directly below the folder). Without it: every ``*.npz`` below the folder is a clip named
    by its relative path (minus ``.npz``) and its person is its file stem (``alice.mp4.npz`` -> ``alice``).
    """
    d = Path(data_dir) if data_dir is not None else DEFAULT_DATA_DIR
    if not d.is_dir():
        raise DataError(f"data folder {d} does not exist; pass --data DIR or set HEADMOTION_DATA")
    tsv = d / "clips.tsv"
    out: list[ClipEntry] = []
    if tsv.is_file():
        base = d / "landmarks" if (d / "landmarks").is_dir() else d
        with open(tsv, newline="") as f:
            rows = list(csv.DictReader(f, delimiter="\t"))
        if not rows or "clip" not in rows[0] or "person" not in rows[0]:
            raise DataError(f"{tsv}: needs a header with at least 'clip' and 'person' columns")
        for r in rows:
            npz = base / (r["clip"] + ".npz")
            try:
                sec = float(r.get("sec") or "nan")
            except ValueError:
                sec = float("nan")
            fix = FPS_OVERRIDES.get(r["clip"])
            if fix is not None:
                sec = float("nan")      # recomputed below from the frame count at the true rate
            out.append(ClipEntry(r["clip"], npz, r["person"] or r["clip"], sec, fix))
    else:
        for npz in sorted(d.rglob("*.npz")):
            clip = npz.relative_to(d).as_posix().removesuffix(".npz")
            person = Path(clip).name.split(".")[0] or clip
            out.append(ClipEntry(clip, npz, person, float("nan")))
    if not out:
        raise DataError(f"no clips in {d}: expected clips.tsv or *.npz files "
                        f"(make them with `python -m training.data extract VIDEO_DIR {d}`)")
    for e in out:
        if not math.isfinite(e.seconds) and e.npz.is_file():
            try:
                with np.load(e.npz, allow_pickle=False) as z:
                    e.seconds = z["landmarks"].shape[0] / float(e.fps or z["fps"])
            except Exception:
                e.seconds = 0.0
    return out


def make_splits(entries: Sequence[ClipEntry], fractions: dict[str, float] | None = None,
                seed: int = SPLIT_SEED) -> dict:
    """Deterministic person-disjoint split of ``entries``, close to ``fractions`` of the seconds.

    People are ordered by decreasing seconds (ties by ``sha256(f"{seed}:{person}")``, so the result does
    not depend on file order) and each goes, in that order, to the split whose seconds are furthest below
    its target (deficit relative to the target). Returns the split-file dict.
    """
    fractions = fractions or SPLIT_FRACTIONS
    secs: dict[str, float] = {}
    clips: dict[str, list[str]] = {}
    for e in entries:
        secs[e.person] = secs.get(e.person, 0.0) + (e.seconds if math.isfinite(e.seconds) else 0.0)
        clips.setdefault(e.person, []).append(e.clip)
    total = sum(secs.values())
    order = sorted(secs, key=lambda p: (-secs[p], hashlib.sha256(f"{seed}:{p}".encode()).hexdigest()))
    have = {s: 0.0 for s in fractions}
    persons: dict[str, list[str]] = {s: [] for s in fractions}
    for p in order:
        best = max(fractions, key=lambda s: (fractions[s] * total - have[s]) / fractions[s])
        persons[best].append(p)
        have[best] += secs[p]
    return {
        "format": "headmotion-splits", "version": "1", "seed": seed,
        "method": "people by decreasing seconds (ties by sha256(seed:person)), each to the split with "
                  "the largest relative deficit of seconds",
        "fractions": fractions,
        "seconds": {s: round(have[s], 2) for s in fractions},
        "persons": {s: sorted(v) for s, v in persons.items()},
        "clips": {s: sorted(c for p in v for c in clips[p]) for s, v in persons.items()},
    }


def extend_splits(sp: dict, entries: Sequence[ClipEntry], to: str = "train") -> dict:
    """The split file ``sp`` with every person of ``entries`` it does not hold added to split ``to`` (every
    existing assignment kept: the shipped models were trained and tested on it; a fresh :func:`make_splits`
    would reshuffle everyone). Seconds and clips are recounted from ``entries``; ``added`` lists who was
    added to which split."""
    table = {p: s for s, ps in sp["persons"].items() for p in ps}
    secs: dict[str, float] = {}
    clips: dict[str, list[str]] = {}
    for e in entries:
        secs[e.person] = secs.get(e.person, 0.0) + (e.seconds if math.isfinite(e.seconds) else 0.0)
        clips.setdefault(e.person, []).append(e.clip)
    new = sorted(p for p in secs if p not in table)
    persons = {s: sorted([*ps, *(new if s == to else [])]) for s, ps in sp["persons"].items()}
    out = {**sp, "persons": persons,
           "seconds": {s: round(sum(secs.get(p, 0.0) for p in ps), 2) for s, ps in persons.items()},
           "clips": {s: sorted(c for p in ps for c in clips.get(p, [])) for s, ps in persons.items()}}
    if new:
        out["added"] = [*sp.get("added", []), {"split": to, "persons": new,
                                               "method": "people absent from the split file, added without "
                                                         "moving anyone (data.extend_splits)"}]
    return out


def _split_for(entries: Sequence[ClipEntry], splits_file: Path | None) -> dict[str, str]:
    """person -> split name, from the split file when it covers every person, else computed."""
    people = {e.person for e in entries}
    f = splits_file if splits_file is not None else SPLITS_FILE
    if f.is_file():
        try:
            sp = json.loads(f.read_text())
            table = {p: s for s, ps in sp["persons"].items() for p in ps}
        except Exception as e:
            raise DataError(f"{f}: unreadable split file ({e}); rebuild it with "
                            f"`python -m training.data split`") from e
        if people <= set(table):
            return table
        if people & set(table):
            warnings.warn(f"{f} does not cover {len(people - set(table))} people of this folder; "
                          f"computing a fresh split for it (run `python -m training.data split --data DIR`)")
    sp = make_splits(entries)
    return {p: s for s, ps in sp["persons"].items() for p in ps}


def load_pieces(data_dir: str | os.PathLike | None = None, split: str | None = None, min_frames: int = 46,
                cfg: CleanConfig | None = None, splits_file: str | os.PathLike | None = None,
                report: CleanReport | None = None) -> list[Piece]:
    """Cleaned 25 fps pieces of a data folder (see :func:`list_clips` and :func:`clean_clip`).

    ``split`` in {"train", "val", "test", None}: None means every clip. The split comes from
    ``training/splits.json`` when it covers every person of the folder, otherwise it is computed with
    :func:`make_splits`. A clip whose npz is missing or unreadable is skipped with a warning (and listed in
    ``report.dropped`` when a report is given); ``report`` accumulates what cleaning removed.
    """
    if split not in (None, *SPLIT_NAMES):
        raise DataError(f"split {split!r} is not one of train, val, test (or None for all)")
    if min_frames < 1:
        raise DataError(f"min_frames must be >= 1, got {min_frames}")
    entries = list_clips(data_dir)
    if split is not None:
        table = _split_for(entries, Path(splits_file) if splits_file else None)
        entries = [e for e in entries if table.get(e.person) == split]
    cfg = CleanConfig(**{**asdict(cfg or CleanConfig()), "min_frames": min_frames})
    pieces: list[Piece] = []
    for e in entries:
        try:
            clip = load_clip(e.npz, name=e.clip)
        except (DataError, FileNotFoundError) as err:
            warnings.warn(f"skipping {e.clip}: {err}")
            if report is not None:
                report.dropped.append(f"{e.clip}: unreadable ({err})")
            continue
        ps, rep = clean_clip(clip, person=e.person, cfg=cfg, fps=e.fps)
        pieces.extend(ps)
        if report is not None:
            report.add(rep)
    return pieces


# --------------------------------------------------------------------------------------------------
# flip, augmentation, windows
# --------------------------------------------------------------------------------------------------
class WindowSampler:
    """Random training pairs of windows from cleaned pieces.

    Each row: a piece chosen with probability proportional to its number of valid offsets, an offset
    ``o >= 1`` (so that ``vel0 = pos_0 - pos_-1`` is real), frames ``o-1 .. o+K+horizon-1`` normalised by
    :func:`fit_norm` on frames ``o .. o+K-1`` (its own observed frames), then :func:`augment` (when enabled)
    applied to the whole stretch, so ``vel0`` is augmented consistently. Rows 2i and 2i+1 are a pair of
    independent draws. Deterministic for a given seed (the sequence of calls included).
    """

    def __init__(self, pieces: Sequence[Piece], horizon: int = 40, observed: tuple[int, int] = (1, 5),
                 augment: bool = True, face_size: float = FACE_SIZE, seed: int = 0,
                 rescale: tuple[float, float] = (0.7, 1.0), flip_prob: float = 0.5, translate: bool = True):
        if horizon < 1 or observed[0] < 1 or observed[1] < observed[0]:
            raise DataError(f"WindowSampler: need horizon >= 1 and 1 <= observed[0] <= observed[1], "
                            f"got horizon={horizon}, observed={observed}")
        self.horizon, self.observed = int(horizon), (int(observed[0]), int(observed[1]))
        self.augment, self.face_size = augment, face_size
        self.rescale, self.flip_prob, self.translate = rescale, flip_prob, translate
        need = 1 + self.observed[1] + self.horizon
        self.pieces = [p for p in pieces if len(p) >= need]
        if not self.pieces:
            raise DataError(f"WindowSampler: no piece has the {need} frames a window needs "
                            f"(1 + {self.observed[1]} observed + {self.horizon}); use a shorter horizon or "
                            f"more data")
        self.rng = np.random.default_rng(seed)

    def _draw(self, k: int) -> tuple[int, int]:
        n = np.array([len(p) - k - self.horizon for p in self.pieces], dtype=np.float64)  # offsets 1..n
        i = int(self.rng.choice(len(self.pieces), p=n / n.sum()))
        return i, int(self.rng.integers(1, int(n[i]) + 1))

    def sample(self, n_pairs: int, observed: int | tuple[int, int] | None = None) -> dict:
        """``dict(pos (2n, K+horizon, 136) f32, vel0 (2n, 136) f32, observed=K, piece (2n,), offset (2n,),
        ref (2n, 136) f32)``; ``ref`` is each row's window frame 0 before augmentation (the semantic
        state's reference pose, SPEC 9.5)."""
        if n_pairs < 1:
            raise DataError(f"sample: n_pairs must be >= 1, got {n_pairs}")
        rng_k = observed if observed is not None else self.observed
        if isinstance(rng_k, (int, np.integer)):
            rng_k = (int(rng_k), int(rng_k))
        if rng_k[0] < 1 or rng_k[1] > self.observed[1] or rng_k[1] < rng_k[0]:
            raise DataError(f"sample: observed must lie in 1..{self.observed[1]} (the sampler's maximum), "
                            f"got {observed}")
        k = int(self.rng.integers(rng_k[0], rng_k[1] + 1))
        length = k + self.horizon
        pos = np.empty((2 * n_pairs, length, 2 * N_POINTS), np.float32)
        vel0 = np.empty((2 * n_pairs, 2 * N_POINTS), np.float32)
        ref = np.empty((2 * n_pairs, 2 * N_POINTS), np.float32)
        which = np.empty(2 * n_pairs, np.int64)
        offs = np.empty(2 * n_pairs, np.int64)
        for r in range(2 * n_pairs):
            i, o = self._draw(k)
            lm = self.pieces[i].landmarks
            ext = normalise(lm[o - 1:o + length], fit_norm(lm[o:o + k], self.face_size))
            ref[r] = ext[1].reshape(-1)
            if self.augment:
                ext = augment(ext, self.rng, self.rescale, self.translate, self.flip_prob)
            flat = ext.reshape(length + 1, 2 * N_POINTS)
            pos[r], vel0[r] = flat[1:], flat[1] - flat[0]
            which[r], offs[r] = i, o
        return {"pos": pos, "vel0": vel0, "observed": k, "piece": which, "offset": offs, "ref": ref}


def eval_windows(pieces: Sequence[Piece], length: int, n: int, seed: int = 0,
                 face_size: float = FACE_SIZE, persons: bool = False):
    """Deterministic evaluation windows: ``(windows (n, length, 68, 2) f32, vel0 (n, 136) f32)``, and with
    ``persons=True`` also the person of each window ``(n,) str`` (for identity retrieval).

    THE window-drawing scheme of the project (training validation, evaluation, the frozen transforms):
    ``n`` pieces drawn at once with probability proportional to their number of offsets, then one random
    offset >= 1 per window; normalised from frame 0 of the window only (K = 1), no augmentation;
    ``vel0 = window_0 - frame_before`` (normalised).
    """
    if length < 1 or n < 1:
        raise DataError(f"eval_windows: need length >= 1 and n >= 1, got length={length}, n={n}")
    ok = [p for p in pieces if len(p) >= length + 1]
    if not ok:
        raise DataError(f"eval_windows: no piece has {length + 1} frames; use a shorter length or more data")
    rng = np.random.default_rng(seed)
    counts = np.array([len(p) - length for p in ok], dtype=np.float64)
    pick = rng.choice(len(ok), n, p=counts / counts.sum())
    win = np.empty((n, length, N_POINTS, 2), np.float32)
    vel0 = np.empty((n, 2 * N_POINTS), np.float32)
    who = np.empty(n, dtype=object)
    for r, i in enumerate(pick):
        o = int(rng.integers(1, int(counts[i]) + 1))
        lm = ok[i].landmarks
        ext = normalise(lm[o - 1:o + length], fit_norm(lm[o], face_size))
        win[r], vel0[r] = ext[1:], (ext[1] - ext[0]).reshape(-1)
        who[r] = ok[i].person
    return (win, vel0, who.astype(str)) if persons else (win, vel0)


# --------------------------------------------------------------------------------------------------
# statistics report
# --------------------------------------------------------------------------------------------------
def pose_features(lm: np.ndarray) -> dict[str, np.ndarray]:
    """Per-frame head descriptors of a (T, 68, 2) pixel sequence (image-plane proxies, no 3D fit).

    - ``iod``: distance between eye centres (mean of 36-41 and of 42-47), pixels;
    - ``roll``: angle of the right-eye -> left-eye vector, degrees (0 = level, positive = clockwise on screen);
    - ``yaw``: horizontal offset of the nose tip (30) from the eye midpoint, in IOD (sign = direction);
    - ``pitch``: vertical distance nose tip - eye midpoint, in IOD (smaller = head tilted back or forward);
    - ``speed``: frame-to-frame speed of the face centre (mean of points 27-47), IOD per second at 25 fps.
    """
    re, le = lm[:, 36:42].mean(axis=1), lm[:, 42:48].mean(axis=1)
    v = le - re
    d = np.linalg.norm(v, axis=-1)
    mid = (re + le) / 2
    nose = lm[:, 30]
    centre = lm[:, 27:48].mean(axis=1)
    # rotate the nose offset into the eye frame so roll does not leak into yaw/pitch
    c, s_ = v[:, 0] / d, v[:, 1] / d
    off = nose - mid
    along, across = off[:, 0] * c + off[:, 1] * s_, -off[:, 0] * s_ + off[:, 1] * c
    speed = np.linalg.norm(np.diff(centre, axis=0), axis=-1) / d[1:] * FPS
    return {"iod": d, "roll": np.degrees(np.arctan2(v[:, 1], v[:, 0])), "yaw": along / d, "pitch": across / d,
            "speed": speed}


def split_stats(pieces: Sequence[Piece]) -> tuple[dict, dict[str, np.ndarray]]:
    """Summary numbers and the pooled per-frame features of a set of pieces."""
    feats: dict[str, list[np.ndarray]] = {}
    for p in pieces:
        for k, v in pose_features(p.landmarks.astype(np.float64)).items():
            feats.setdefault(k, []).append(v)
    pooled = {k: np.concatenate(v) for k, v in feats.items()} if feats else {}
    frames = sum(len(p) for p in pieces)
    out = {"seconds": round(frames / FPS, 1), "frames": frames, "people": len({p.person for p in pieces}),
           "clips": len({p.clip for p in pieces}), "pieces": len(pieces)}
    for k in ("speed", "roll", "yaw", "pitch", "iod"):
        if k in pooled and pooled[k].size:
            q = np.percentile(pooled[k], [1, 5, 50, 95, 99])
            out[k] = {"mean": round(float(pooled[k].mean()), 4), "std": round(float(pooled[k].std()), 4),
                      **{f"p{n}": round(float(x), 4) for n, x in zip((1, 5, 50, 95, 99), q)}}
    return out, pooled


def write_stats(data_dir: str | os.PathLike | None, out_dir: str | os.PathLike, min_frames: int = 46) -> dict:
    """Per-split statistics (seconds, people, head speed, pose ranges) as stats.json, stats.md and
    histogram PNGs in ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rep = CleanReport()
    allp = load_pieces(data_dir, min_frames=min_frames, report=rep)
    table = _split_for(list_clips(data_dir), None)
    per = {s: [p for p in allp if table.get(p.person) == s] for s in SPLIT_NAMES}
    stats, pooled = {}, {}
    for s in SPLIT_NAMES:
        stats[s], pooled[s] = split_stats(per[s])
    stats["all"], _ = split_stats(allp)
    result = {"data": describe_data(data_dir), "min_frames": min_frames,
              "cleaning": {k: v for k, v in asdict(rep).items() if k != "dropped"}, "splits": stats}
    (out / "stats.json").write_text(json.dumps(result, indent=1) + "\n")

    units = {"speed": "head-centre speed (IOD / s)", "roll": "roll (degrees)",
             "yaw": "yaw proxy: nose offset along the eye line (IOD)",
             "pitch": "pitch proxy: nose below the eye line (IOD)"}
    pngs = []
    for k, label in units.items():
        fig, ax = plt.subplots(figsize=(6, 3.6), dpi=100)
        vals = np.concatenate([pooled[s][k] for s in SPLIT_NAMES if k in pooled[s]])
        lo, hi = np.percentile(vals, [0.5, 99.5])
        bins = np.linspace(lo, hi, 60)
        for s in SPLIT_NAMES:
            if k in pooled[s]:
                ax.hist(np.clip(pooled[s][k], lo, hi), bins=bins, density=True, histtype="step", linewidth=1.5,
                        label=f"{s} ({stats[s]['seconds']:.0f} s)")
        ax.set_xlabel(label)
        ax.set_ylabel("density")
        ax.legend()
        ax.set_title(f"{label.split(' (')[0].split(':')[0]} per split (1 frame = 1 count, 25 fps)", fontsize=9)
        fig.tight_layout()
        name = f"hist_{k}.png"
        fig.savefig(out / name)
        plt.close(fig)
        pngs.append(name)

    lines = ["# Dataset statistics", "",
             f"Data: `{describe_data(data_dir)}`, cleaned 25 fps pieces of at least {min_frames} "
             f"frames; split by person (`training/splits.json`). Regenerate with "
             f"`python -m training.data stats`.", "",
             "| split | seconds | people | clips | pieces | speed median (IOD/s) | speed p95 | roll p5..p95 (deg) "
             "| yaw p5..p95 (IOD) | pitch p5..p95 (IOD) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for s in (*SPLIT_NAMES, "all"):
        t = stats[s]
        if "speed" not in t:
            lines.append(f"| {s} | {t['seconds']} | {t['people']} | {t['clips']} | {t['pieces']} | | | | | |")
            continue
        lines.append(f"| {s} | {t['seconds']} | {t['people']} | {t['clips']} | {t['pieces']} | "
                     f"{t['speed']['p50']:.3f} | {t['speed']['p95']:.3f} | "
                     f"{t['roll']['p5']:.1f} .. {t['roll']['p95']:.1f} | {t['yaw']['p5']:.3f} .. {t['yaw']['p95']:.3f} | "
                     f"{t['pitch']['p5']:.3f} .. {t['pitch']['p95']:.3f} |")
    lines += ["", "## Cleaning", "", rep.summary() + ".", ""]
    lines += [f"- {d}" for d in rep.dropped]
    lines += ["", "## Histograms", ""] + [f"![{n}]({n})" for n in pngs] + [""]
    lines += ["Pose values are image-plane proxies from the landmarks (no 3D fit): roll = angle of the eye line, "
              "yaw = nose-tip offset along the eye line, pitch = nose-tip distance below it, both in IOD.", ""]
    (out / "stats.md").write_text("\n".join(lines))
    return result


# --------------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------------
def _cmd_split(args: argparse.Namespace) -> int:
    entries = list_clips(args.data)
    out = Path(args.out)
    if out.is_file() and not args.fresh:       # keep every assignment; new people go to train
        sp = extend_splits(json.loads(out.read_text()), entries)
    else:
        sp = make_splits(entries, seed=args.seed)
    sp["data"] = " + ".join(Path(d).name for d in data_folders(args.data))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(sp, indent=1) + "\n")
    total = sum(sp["seconds"].values()) or 1.0
    for s in sp["persons"]:
        print(f"{s:5s}: {len(sp['persons'][s]):3d} people, {len(sp['clips'][s]):3d} clips, "
              f"{sp['seconds'][s]:7.1f} s ({100 * sp['seconds'][s] / total:.1f}%)")
    print(f"wrote {out}")
    return 0


def _cmd_clean(args: argparse.Namespace) -> int:
    rep = CleanReport()
    cfg = CleanConfig(jump=args.jump, max_glitch=args.max_glitch, max_gap=args.max_gap,
                      min_frames=args.min_frames)
    pieces = load_pieces(args.data, split=args.split, min_frames=args.min_frames, cfg=cfg, report=rep)
    print(rep.summary())
    if args.verbose:
        for line in rep.dropped:
            print("  " + line)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"config": asdict(cfg), "report": asdict(rep),
                                   "pieces": [{"name": p.name, "person": p.person, "start": p.start,
                                               "frames": len(p)} for p in pieces]}, indent=1) + "\n")
        print(f"wrote {out}")
    return 0


def _cmd_extract(args: argparse.Namespace) -> int:
    cfg = extract.ExtractConfig(detect_every=args.detect_every, detect_width=args.detect_width, face=args.face,
                                fps=args.fps, upsample=args.upsample)
    rep = extract.extract_folder(args.video_dir, args.out_dir, cfg, repo=args.repo, overwrite=args.overwrite)
    print(rep.summary())
    print(f"report: {Path(args.out_dir) / 'extract_report.json'}")
    return 1 if rep.failed and not rep.written else 0


def _cmd_stats(args: argparse.Namespace) -> int:
    res = write_stats(args.data, args.out, min_frames=args.min_frames)
    for s in (*SPLIT_NAMES, "all"):
        t = res["splits"][s]
        print(f"{s:5s}: {t['seconds']:7.1f} s, {t['people']:3d} people, {t['clips']:3d} clips, {t['pieces']:3d} pieces")
    print(f"wrote {Path(args.out) / 'stats.md'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m training.data", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)

    p = sub.add_parser("extract", help="extract 68 dlib landmarks from every video of a folder into npz files")
    p.add_argument("video_dir", help="folder searched recursively for videos (or a single video file)")
    p.add_argument("out_dir", help="output folder: <relative video path>.npz per video, plus extract_report.json")
    p.add_argument("--detect-every", type=int, default=4, help="run the face detector every K frames (default 4)")
    p.add_argument("--detect-width", type=int, default=320,
                   help="width in pixels of the grayscale copy the detector sees (default 320)")
    p.add_argument("--face", default="largest",
                   help="'largest' (default) or a face number: 0 = leftmost face at the first detection")
    p.add_argument("--fps", type=float, default=float(FPS),
                   help="output frame rate by nearest timestamp (default 25; 0 keeps the video's own frames)")
    p.add_argument("--upsample", type=int, default=0, help="detector upsampling passes (1 finds smaller faces)")
    p.add_argument("--repo", default="", help="value of the npz 'repo' key (provenance), default empty")
    p.add_argument("--overwrite", action="store_true", help="re-extract videos whose npz already exists")
    p.set_defaults(fn=_cmd_extract)

    p = sub.add_parser("split", help="write the deterministic person-disjoint train/val/test split file")
    p.add_argument("--data", default=None, help="data folder (clips.tsv + landmarks/, or any folder of npz); "
                                                "default ../shared/data + ../shared/data-long ($HEADMOTION_DATA, $HEADMOTION_DATA_LONG); "
                                                "several folders joined with ':'")
    p.add_argument("--out", default=str(SPLITS_FILE), help="split file to write (default training/splits.json)")
    p.add_argument("--seed", type=int, default=SPLIT_SEED, help="seed of the person order (default 0)")
    p.add_argument("--fresh", action="store_true",
                   help="recompute every assignment (make_splits) instead of keeping the file's and adding new "
                        "people to train")
    p.set_defaults(fn=_cmd_split)

    p = sub.add_parser("stats", help="per-split statistics report (stats.md, stats.json, histogram PNGs)")
    p.add_argument("--data", default=None, help="data folder(s) (default ../shared/data + ../shared/data-long; 'a:b' for several)")
    p.add_argument("--out", default=str(ROOT / "reports" / "data"), help="output folder (default reports/data)")
    p.add_argument("--min-frames", type=int, default=46, help="drop pieces shorter than this at 25 fps")
    p.set_defaults(fn=_cmd_stats)

    p = sub.add_parser("clean", help="clean a data folder and report what was interpolated, split and removed")
    p.add_argument("--data", default=None, help="data folder(s) (default ../shared/data + ../shared/data-long; 'a:b' for several)")
    p.add_argument("--split", default=None, choices=SPLIT_NAMES, help="only this split (default all clips)")
    p.add_argument("--min-frames", type=int, default=46, help="drop pieces shorter than this at 25 fps")
    p.add_argument("--jump", type=float, default=CleanConfig.jump,
                   help="frame-to-frame median point motion (face sizes) counted as a jump")
    p.add_argument("--max-glitch", type=float, default=CleanConfig.max_glitch,
                   help="a jump away and back within this many seconds is a glitch and is interpolated")
    p.add_argument("--max-gap", type=float, default=CleanConfig.max_gap,
                   help="missing runs up to this many seconds are interpolated, longer ones split the clip")
    p.add_argument("--out", default=None, help="optional JSON file for the report and the list of pieces")
    p.add_argument("-v", "--verbose", action="store_true", help="list every glitch, split and dropped piece")
    p.set_defaults(fn=_cmd_clean)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
