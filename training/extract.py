"""Extraction: video -> 68 dlib landmarks per frame, in the npz format of the shared reference
(``landmarks`` (T,68,2) float32 pixels with NaN where no face, ``detected`` int8, ``det_score`` float32,
``fps``, ``size`` (w,h), ``repo``, ``path``, ``blob``); ``python -m training.data extract`` runs
:func:`extract_folder`.

Detected codes (same as the shared reference): 1 detected, 2 tracked from the last detection,
0 detection ran and failed (box tracked), -1 no face (landmarks NaN).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from training.landmarks import N_POINTS, DataError

VIDEO_EXTS = (".mp4", ".mov", ".webm", ".mpg", ".mpeg", ".avi", ".mkv", ".m4v", ".flv", ".wmv", ".ts")


@dataclass
class ExtractConfig:
    """Settings of :func:`extract_video` (defaults reproduce the shared reference extraction)."""

    detect_every: int = 4       # run the face detector on every K-th output frame, carry the box between
    detect_width: int = 320     # the detector sees a grayscale copy resized to this width (up or down)
    face: str = "largest"       # "largest" face at each detection, or an integer id: faces numbered left to
                                # right at the first detection, then followed by overlap
    fps: float = 25.0           # output frame rate (nearest-timestamp resampling); 0 = the video's own rate
    upsample: int = 0           # detector upsampling passes (0 as the reference; 1 finds smaller faces)


def predictor_path() -> Path:
    """The 68-point model file of ``face-recognition-models`` (found without importing the package, whose
    ``__init__`` needs ``pkg_resources``)."""
    import importlib.util

    spec = importlib.util.find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise DataError("face-recognition-models is not installed; run `bash training/setup.sh` "
                        "(or pip install face-recognition-models)")
    f = Path(list(spec.submodule_search_locations)[0]) / "models" / "shape_predictor_68_face_landmarks.dat"
    if not f.is_file():
        raise DataError(f"{f} is missing; reinstall face-recognition-models")
    return f


def git_blob_sha1(path: Path) -> str:
    """The git blob id of a file (``git hash-object``), as stored in the shared npz ``blob`` key."""
    h = hashlib.sha1()
    h.update(f"blob {path.stat().st_size}\0".encode())
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _iou(a, b) -> float:
    ix = max(0, min(a.right(), b.right()) - max(a.left(), b.left()))
    iy = max(0, min(a.bottom(), b.bottom()) - max(a.top(), b.top()))
    inter = ix * iy
    union = a.area() + b.area() - inter
    return inter / union if union > 0 else 0.0


class _Models:
    """dlib detector and shape predictor, loaded once per process."""

    _cache: "tuple | None" = None

    @classmethod
    def get(cls):
        if cls._cache is None:
            try:
                import dlib
            except ImportError as e:
                raise DataError("dlib is not installed; run `bash training/setup.sh` (pip install dlib-bin)") from e
            cls._cache = (dlib, dlib.get_frontal_face_detector(), dlib.shape_predictor(str(predictor_path())))
        return cls._cache


def _frames(path: Path, fps: float):
    """Yield ``(frame_index, rgb (H, W, 3) uint8)`` resampled to ``fps`` by nearest timestamp (every decoded
    frame when fps == 0). Also returns the stream rate through the first yielded item ``(-1, rate)``."""
    import av

    with av.open(str(path)) as container:
        if not container.streams.video:
            raise DataError(f"{path}: no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        rate = float(stream.average_rate or stream.guessed_rate or stream.base_rate or 25)
        yield -1, rate
        if fps <= 0:
            for i, fr in enumerate(container.decode(stream)):
                yield i, fr.to_ndarray(format="rgb24")
            return
        prev = None          # (time, frame)
        t0 = None
        k = 0
        for i, fr in enumerate(container.decode(stream)):
            t = float(fr.time) if fr.time is not None else i / rate
            if t0 is None:
                t0 = t
            t -= t0
            while True:
                target = k / fps
                if t < target:          # this frame is before the target: keep it as the candidate
                    break
                if prev is not None and abs(prev[0] - target) <= abs(t - target):
                    yield k, prev[1].to_ndarray(format="rgb24")
                else:
                    yield k, fr.to_ndarray(format="rgb24")
                k += 1
            prev = (t, fr)
        if prev is not None and k / fps <= prev[0] + 0.5 / rate:   # the last frame still covers a target
            yield k, prev[1].to_ndarray(format="rgb24")


def _check_extract_config(cfg: ExtractConfig) -> int | None:
    """Validate ``cfg``; returns the face id (None for "largest")."""
    if cfg.detect_every < 1 or cfg.detect_width < 32 or cfg.upsample < 0:
        raise DataError(f"need --detect-every >= 1, --detect-width >= 32 and --upsample >= 0, got "
                        f"{cfg.detect_every}, {cfg.detect_width}, {cfg.upsample}")
    if not (math.isfinite(cfg.fps) and 0 <= cfg.fps <= 240):
        raise DataError(f"--fps must be 0 (keep the video's frames) or a rate up to 240, got {cfg.fps}")
    if cfg.face == "largest":
        return None
    try:
        face_id = int(cfg.face)
    except ValueError as e:
        raise DataError(f"--face must be 'largest' or a face number (0 = leftmost), got {cfg.face!r}") from e
    if face_id < 0:
        raise DataError(f"--face id must be >= 0, got {face_id}")
    return face_id


def extract_video(path: str | os.PathLike, cfg: ExtractConfig | None = None, progress: bool = False) -> dict:
    """68 landmarks per frame of one video, as the npz dict of the shared format.

    Every ``detect_every``-th output frame, dlib's HOG frontal face detector runs on a grayscale copy
    resized to ``detect_width`` px wide; the chosen face's box (mapped back by truncation to integer
    pixels) is carried to the following frames until the next detection; dlib's 68-point shape predictor
    runs on the full-resolution grayscale frame in that box. ``detected``: 1 detected, 2 carried, 0 the
    detection ran and found no (matching) face so the old box was carried, -1 no box yet (landmarks NaN).
    A decoding error part-way keeps the frames read so far (``error`` in the result says so); a video that
    cannot be opened raises :class:`DataError`.
    """
    from PIL import Image

    cfg = cfg or ExtractConfig()
    face_id = _check_extract_config(cfg)
    dlib, detector, predictor = _Models.get()
    path = Path(path)
    lms: list[np.ndarray] = []
    det: list[int] = []
    scores: list[float] = []
    size = (0, 0)
    rate = 0.0
    box = None
    error = ""
    it = _frames(path, cfg.fps)
    bar = None
    try:
        _, rate = next(it)
        if progress:
            from tqdm import tqdm

            bar = tqdm(desc=path.name[:30], unit="frame", leave=False)
        for n, rgb in it:
            h, w = rgb.shape[:2]
            size = (w, h)
            gray_img = Image.fromarray(rgb).convert("L")
            gray = np.asarray(gray_img)
            code, score = (2 if box is not None else -1), float("nan")
            if n % cfg.detect_every == 0:
                s = cfg.detect_width / w
                small = np.asarray(gray_img.resize((cfg.detect_width, max(1, int(round(h * s)))), Image.BILINEAR))
                rects, sc, _ = detector.run(small, cfg.upsample, 0)
                boxes = [dlib.rectangle(int(r.left() / s), int(r.top() / s), int(r.right() / s), int(r.bottom() / s))
                         for r in rects]
                pick = None
                if boxes:
                    if face_id is None:
                        pick = max(range(len(boxes)), key=lambda j: boxes[j].area())
                    elif box is None:
                        order = sorted(range(len(boxes)), key=lambda j: boxes[j].left())
                        pick = order[face_id] if face_id < len(order) else None
                    else:
                        j = max(range(len(boxes)), key=lambda j: _iou(boxes[j], box))
                        pick = j if _iou(boxes[j], box) > 0.2 else None
                if pick is not None:
                    box, code, score = boxes[pick], 1, float(sc[pick])
                elif box is not None:
                    code = 0
            if box is not None:
                shp = predictor(gray, box)
                lms.append(np.array([(shp.part(i).x, shp.part(i).y) for i in range(N_POINTS)], np.float32))
            else:
                lms.append(np.full((N_POINTS, 2), np.nan, np.float32))
            det.append(code)
            scores.append(score)
            if bar is not None:
                bar.update(1)
    except DataError:
        raise
    except Exception as e:  # av.error.*, OSError ...
        if not lms:
            raise DataError(f"{path}: cannot decode ({type(e).__name__}: {e}); convert it with ffmpeg to mp4") from e
        error = f"decoding stopped after {len(lms)} frames ({type(e).__name__}: {e})"
    finally:
        if bar is not None:
            bar.close()
    if not lms:
        raise DataError(f"{path}: no frames decoded; check the file plays (ffprobe) or convert it to mp4")
    return {
        "landmarks": np.stack(lms).astype(np.float32),
        "detected": np.array(det, np.int8),
        "det_score": np.array(scores, np.float32),
        "fps": np.float64(cfg.fps if cfg.fps > 0 else rate),
        "size": np.array(size, np.int64),
        "error": error,
    }


@dataclass
class ExtractReport:
    """What :func:`extract_folder` wrote, flagged and skipped."""

    written: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)          # video -> why it could not be read
    faceless: dict[str, int] = field(default_factory=dict)        # video -> frames without a face
    failed_detections: dict[str, int] = field(default_factory=dict)  # video -> detections that found nothing
    truncated: dict[str, str] = field(default_factory=dict)       # video -> decoding error part-way

    def summary(self) -> str:
        lines = [f"{len(self.written)} videos extracted, {len(self.failed)} unreadable, "
                 f"{len(self.faceless)} with frames without a face, {len(self.truncated)} truncated"]
        lines += [f"  unreadable: {k}: {v}" for k, v in self.failed.items()]
        lines += [f"  no face in {v} frames: {k}" for k, v in self.faceless.items()]
        lines += [f"  truncated: {k}: {v}" for k, v in self.truncated.items()]
        return "\n".join(lines)


def find_videos(video_dir: Path) -> list[Path]:
    """Video files below ``video_dir`` (or the file itself), sorted."""
    if video_dir.is_file():
        return [video_dir]
    if not video_dir.is_dir():
        raise DataError(f"{video_dir} does not exist; pass a folder of videos or one video file")
    return sorted(p for p in video_dir.rglob("*") if p.is_file() and p.suffix.lower() in VIDEO_EXTS)


def extract_folder(video_dir: str | os.PathLike, out_dir: str | os.PathLike, cfg: ExtractConfig | None = None,
                   videos: Sequence[str | os.PathLike] | None = None, repo: str = "", overwrite: bool = False,
                   progress: bool = True) -> ExtractReport:
    """Extract every video below ``video_dir`` (or only ``videos``, paths relative to it) into
    ``out_dir/<relative path>.npz``. Unreadable videos and faceless frames never abort: they are flagged in
    the returned report (also written to ``out_dir/extract_report.json``)."""
    cfg = cfg or ExtractConfig()
    vdir, odir = Path(video_dir), Path(out_dir)
    _check_extract_config(cfg)
    files = [vdir / v for v in videos] if videos is not None else find_videos(vdir)
    if not files:
        raise DataError(f"no videos ({', '.join(VIDEO_EXTS)}) found below {vdir}")
    base = vdir if vdir.is_dir() else vdir.parent
    rep = ExtractReport()
    from tqdm import tqdm

    for f in tqdm(files, desc="extract", unit="video", disable=not progress):
        rel = f.relative_to(base).as_posix() if f.is_relative_to(base) else f.name
        out = odir / (rel + ".npz")
        if out.is_file() and not overwrite:
            rep.written.append(rel)
            continue
        try:
            res = extract_video(f, cfg, progress=progress)
            blob = git_blob_sha1(f)
        except (DataError, OSError) as e:
            rep.failed[rel] = str(e)
            continue
        if res["error"]:
            rep.truncated[rel] = res["error"]
        nf = int((res["detected"] < 0).sum())
        if nf:
            rep.faceless[rel] = nf
        fd = int((res["detected"] == 0).sum())
        if fd:
            rep.failed_detections[rel] = fd
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(out, landmarks=res["landmarks"], detected=res["detected"], det_score=res["det_score"],
                 fps=res["fps"], size=res["size"], repo=np.str_(repo), path=np.str_(rel), blob=np.str_(blob))
        rep.written.append(rel)
    odir.mkdir(parents=True, exist_ok=True)
    (odir / "extract_report.json").write_text(json.dumps({"config": asdict(cfg), **asdict(rep)}, indent=1) + "\n")
    return rep
