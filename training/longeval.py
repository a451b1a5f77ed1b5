"""Long-stream evaluation: free-running streams judged against real people at minutes 1, 10, 30 and 60.

``../shared/docs/METRICS.md`` (Long-horizon drift) gives the rules; this module measures them. Run it as
``python -m training.evaluate long`` (``training.evaluate`` owns the command line and the report).

Streams. Every generator runs free from each of R real_test reference frames (``data.eval_windows``,
normalised) with S seeds: crate models through the Rust ``headmotion`` CLI (``generate --face ref.npy
--characters S``, 90,000 frames cost seconds there), the Python-only comparison models and the reference
rows (static, procedural head bobs) through their Python generators. Only the frames analysed are kept.

At minute m the analysed segment is the ``SEGMENT`` frames (20 s) that end at frame ``1500 m`` after the
reference. Per segment (all streams pooled):

- ``ftd_8``, ``ftd_20``: window Frechet distances (``metrics.ftd_descriptors``) of the segment's windows vs
  real_test windows, at equal N (N = the generated window count, the same for every row and the floor);
- ``speed_ratio``, ``accel_ratio``, ``jerk_ratio``: mean |v|, |a|, |j| in IOD units, gen / real_test;
- ``pose_<band>``, ``shape_<band>``: Welch power (fs 25, nperseg 250 = 10 s, 50% overlap, linear detrend)
  in 0.1-0.5, 0.5-2, 2-6 and 6-12.5 Hz, gen / real_test. Pose = head centre x, y / IOD of the reference,
  log IOD, roll (mean of the 4 per-signal ratios); shape = the canonical (Procrustes-aligned, IOD-scaled)
  68 points, power summed over coordinates (the non-rigid motion). Real power (:func:`band_reference`):
  every real piece of >= 10 s of every split (the test split alone has 3 such people), each normalised
  from its first frame, each person weighted equally; these mean ratios are diagnostics, as is
  :func:`band_spread` (how much real people differ, person-disjoint halves);
- ``band_rule`` (METRICS.md, the band rule): per band and signal (pooled pose and non-rigid, x, y,
  log-scale, roll, the :data:`LEAD_MODES` leading frozen shape modes: 40 cells) the median over the streams
  of each stream's own power (:func:`stream_band_powers`), in units of the mean real person, with the real
  people's 25th and 75th percentiles (:class:`BandRule`; every person the mean of their pieces, weighing the
  same); ``band_rule_outside_train`` the same against the people outside train; ``*_summary`` counts the
  cells inside;
- ``pose_in_<q>`` for q in log-scale, roll, translation: share of the segment's frames whose change from
  the reference (``log IOD_t / IOD_0``, ``roll_t - roll_0``, ``|c_t - c_0| / IOD_0``) lies inside the real
  99% range of the same change (central 99% for the signed ones, [0, p99] for the translation). Real pieces
  are short, so the range is the real distribution at the longest lag with at least ``MIN_LAG_PIECES``
  pieces (capped at 20 s): every minute is compared with that lag;
- ``shape_fd_ratio``: FD of the change of the 16 frozen PCA shape features from the reference (a_t - a_0:
  the identity is removed, so 16 references compare fairly with many real people) of the segment's frames
  vs real_test frame pairs at the longest lag, over the real floor (real_val pairs vs real_test pairs, same N);
- ``residual_ratio``: Procrustes residual of the identity points (jaw, nose, eye corners) vs the reference,
  gen / real at the longest lag;
- ``out_of_frame``: share of frames with any point outside [0, 1]^2 (or not finite);
- ``bound_engaged``: share of character-frames on which a bound of the semantic state engaged, over the
  whole stream (the ``headmotion generate`` count); n/a for landmark models and Python rows.

Pass rules (:data:`RULES`), at every minute: out-of-frame < 1%; 95% of pose changes inside the real 99%
range (each of the 3); speed ratio in [0.7, 1.4]; every band cell inside the real people's interquartile
range (``band_rule``; the floor row: the median of its people against the other people); shape FD <= 1.5x the real floor
and (our reading of "shape residual against the real floor") residual <= 1.5x real; and once per row
FTD-20 at the last minute <= 1.25x minute 1. The floor row scores real_val against real_test the same way.
"""
from __future__ import annotations

import shutil
import re
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import signal as ssignal

from . import landmarks
from . import metrics as M

FPS = landmarks.FPS
FRAMES_PER_MINUTE = 60 * FPS
MINUTES = (1, 10, 30, 60)
QUICK_MINUTES = (1, 10)
SEGMENT = 500          # frames analysed at each minute (the 20 s ending at it)
NPERSEG = 250          # Welch segment: 10 s, resolution 0.1 Hz
BANDS = ((0.1, 0.5), (0.5, 2.0), (2.0, 6.0), (6.0, 12.5))
BAND_NAMES = tuple(f"{lo:g}_{hi:g}" for lo, hi in BANDS)
BAND_KEYS = tuple(f"{k}_{b}" for k in ("pose", "shape") for b in BAND_NAMES)  # the 8 mean ratios (diagnostics)
POSE_SIGNALS = ("x", "y", "logscale", "roll")
LEAD_MODES = 4         # the leading frozen Tier A shape modes judged one by one by the band rule
BAND_RULE_BANDS = BAND_NAMES
POSE_QUANTITIES = ("logscale", "roll", "trans")
MAX_LAG_S = 20.0
MIN_LAG_PIECES = 8     # the longest real lag must be reached by at least this many pieces
REAL_WINDOWS = 600     # real windows of 40 frames for FTD, speed and shape statistics
SHAPE_STRIDE = 5       # every 5th frame of a segment enters the shape FD
STRIP_MINUTES = (0, 1, 10, 30, 60)
SPEED_RANGE = (0.7, 1.4)
BAND_RANGE = (0.7, 1.4)
RULES = {
    "out_of_frame": "share of frames out of [0,1]^2 < 0.01",
    "pose_in_range": "share of pose changes inside the real 99% range >= 0.95 (log-scale, roll, translation)",
    "speed_ratio": "speed ratio in [0.7, 1.4]",
    "bands": "every band (pooled pose and non-rigid, and per signal: x, y, log-scale, roll, the leading modes; "
             "4 bands each): the median over the streams inside the real people's interquartile range",
    "shape_fd": "shape FD <= 1.5x the real floor",
    "residual": "Procrustes shape residual <= 1.5x real (at the longest real lag)",
    "ftd_20_growth": "FTD-20 at the last minute <= 1.25x minute 1",
}


class LongEvalError(ValueError):
    """Bad settings or inputs of the long-stream evaluation; the message names the fix."""


# ------------------------------------------------------------------------------------- statistics
def _welch(sig: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, T, c) -> freqs (nf,), PSD (N, nf, c) with the long-horizon Welch settings."""
    nper = min(NPERSEG, sig.shape[1])
    return ssignal.welch(sig, fs=FPS, nperseg=nper, noverlap=nper // 2, detrend="linear", axis=1)


def band_powers(freqs: np.ndarray, psd: np.ndarray) -> np.ndarray:
    """PSD (nf, ...) -> power per band of :data:`BANDS` (4, ...); the last band includes 12.5 Hz."""
    out = []
    for lo, hi in BANDS:
        sel = (freqs >= lo - 1e-9) & ((freqs < hi - 1e-9) if hi < FPS / 2 else (freqs <= hi + 1e-9))
        out.append(psd[sel].sum(0))
    return np.array(out)


def pose_signals(x: np.ndarray, iod0: np.ndarray) -> np.ndarray:
    """(N, T, 68, 2), IOD of each reference (N,) -> (N, T, 4): centre x, y / IOD_0, log IOD, roll (unwrapped)."""
    c, dist, roll, _ = M.rigid_canonical(x)
    return np.concatenate([c / iod0[:, None, None], np.log(dist)[..., None],
                           np.unwrap(roll, axis=1)[..., None]], -1)


def pose_change(x: np.ndarray, ref: np.ndarray) -> dict:
    """Change of every frame (..., T, 68, 2) from its reference (..., 68, 2): log-scale, roll (wrapped to
    (-pi, pi]) and translation / IOD of the reference, each flattened."""
    c, dist, roll, _ = M.rigid_canonical(x)
    c0, d0, r0, _ = M.rigid_canonical(ref)
    dr = np.angle(np.exp(1j * (roll - r0[..., None])))
    return {"logscale": np.log(dist / d0[..., None]).ravel(), "roll": dr.ravel(),
            "trans": (np.linalg.norm(c - c0[..., None, :], axis=-1) / d0[..., None]).ravel()}


@dataclass
class Stats:
    """What one set of frames contributes to the long-horizon metrics (a segment, or real data)."""

    ftd: dict                 # W -> (n_windows, d) descriptors
    speed: np.ndarray         # (3,) mean speed, acceleration, jerk (IOD units)
    pose_band: np.ndarray     # (4 bands, 4 signals) power
    shape_band: np.ndarray    # (4 bands,) power
    change: dict              # quantity -> values
    residual: float           # mean Procrustes residual vs the reference
    shape_a: np.ndarray       # (M, 16) change of the PCA shape features from the reference
    out_of_frame: float
    n_streams: int = 0
    finite: bool = True
    info: dict = field(default_factory=dict)
    stream_bands: np.ndarray | None = None   # (N, 4 bands, S) per-stream powers (generated segments)
    rules: dict = field(default_factory=dict)  # real: "all" / "outside_train" -> BandRule (the band rule)


def _motion(x: np.ndarray) -> np.ndarray:
    sp = M.speed_stats(x)
    return np.array([sp["speed"].mean(), sp["accel"].mean(), sp["jerk"].mean()])


def signal_names(n_modes: int) -> tuple:
    """The columns of :func:`stream_band_powers`: x, y, log-scale, roll, non-rigid, mode1..n_modes."""
    return POSE_SIGNALS + ("nonrigid",) + tuple(f"mode{i + 1}" for i in range(n_modes))


def group_names(n_modes: int) -> tuple:
    """What the band rule judges, per band: pooled pose, pooled non-rigid, then every signal alone."""
    return ("pose", "nonrigid") + POSE_SIGNALS + tuple(f"mode{i + 1}" for i in range(n_modes))


def stream_band_powers(x: np.ndarray, iod0: np.ndarray, frozen: "M.FrozenTierA | None" = None) -> np.ndarray:
    """Band powers of every sequence x (N, T, 68, 2) on its own: (N, 4 bands, S) with the columns of
    :func:`signal_names` (pose x, y / IOD of the reference, log IOD, roll; the non-rigid motion, power
    summed over the 136 canonical coordinates; the first :data:`LEAD_MODES` frozen Tier A shape modes, when
    ``frozen`` is given). Welch with the long-horizon settings (:func:`_welch`)."""
    c, dist, roll, y = M.rigid_canonical(x)
    pose = np.concatenate([c / iod0[:, None, None], np.log(dist)[..., None], np.unwrap(roll, axis=1)[..., None]], -1)
    f, pp = _welch(pose)
    _, ps = _welch(y.reshape(*y.shape[:2], -1))
    cols = [pp, ps.sum(-1, keepdims=True)]
    if frozen is not None:
        a = frozen.features_from(c, dist, roll, y)[..., 4:4 + LEAD_MODES]
        cols.append(_welch(a)[1])
    psd = np.concatenate(cols, -1)                        # (N, nf, S)
    return np.moveaxis(band_powers(f, np.moveaxis(psd, 1, 0)), 0, 1)


def _spectra(x: np.ndarray, iod0: np.ndarray, frozen=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean band powers of pose (4, 4) and non-rigid shape (4,) of sequences x (N, T, 68, 2), and the
    per-sequence powers of :func:`stream_band_powers` (N, 4, S)."""
    raw = stream_band_powers(x, iod0, frozen)
    return raw[:, :, :4].mean(0), raw[:, :, 4].mean(0), raw


def out_of_frame_share(x: np.ndarray) -> float:
    """Share of frames (..., 68, 2) with any point outside [0, 1]^2 or not finite."""
    with np.errstate(invalid="ignore"):
        bad = ~((x >= 0) & (x <= 1)).all((-1, -2))
    return float(bad.mean())


def segment_stats(seg: np.ndarray, refs: np.ndarray, frozen: M.FrozenTierA) -> Stats:
    """Statistics of one minute's segment: seg (N, T, 68, 2) frames of N streams, refs (N, 68, 2) their
    reference frames. Streams with non-finite frames count as out of frame and are left out of the rest."""
    seg = M.as_sequences(seg, min_frames=NPERSEG)
    refs = M.as_points(refs)
    oof = out_of_frame_share(seg)
    ok = np.isfinite(seg).all((1, 2, 3))
    if not ok.any():
        nan = np.full(4, np.nan)
        return Stats({8: np.zeros((0, 70)), 20: np.zeros((0, 80))}, np.full(3, np.nan), np.full((4, 4), np.nan),
                     nan, {q: np.array([np.nan]) for q in POSE_QUANTITIES}, float("nan"), np.zeros((0, M.PCA_K)),
                     oof, len(seg), False)
    x, r = seg[ok], refs[ok]
    f = frozen.features(x)
    pb, sb, raw = _spectra(x, M.iod(r), frozen)
    return Stats(stream_bands=raw, ftd={w: M.ftd_descriptors(f, w, frozen) for w in (8, 20)}, speed=_motion(x), pose_band=pb,
                 shape_band=sb, change=pose_change(x, r), residual=float(M.procrustes_residual(x, r[:, None]).mean()),
                 shape_a=(f[:, ::SHAPE_STRIDE, 4:] - frozen.features(r)[:, None, 4:]).reshape(-1, M.PCA_K), out_of_frame=oof, n_streams=len(seg),
                 finite=bool(ok.all()))


def piece_bands(p, frozen=None) -> tuple[np.ndarray, int]:
    """Band powers of one real piece (>= 10 s), normalised from its first frame: (4 bands, S) with the
    columns of :func:`signal_names` (modes only with ``frozen``), and its number of Welch segments (its
    weight among the pieces of its person)."""
    from . import data

    x = data.normalise(p.landmarks, data.fit_norm(p.landmarks[0])).astype(np.float64)[None]
    return stream_band_powers(x, M.iod(x[:, 0]), frozen)[0], 1 + (len(p) - NPERSEG) // (NPERSEG // 2)


@dataclass
class BandReference:
    """Band powers of real people: each person's pieces of >= 10 s pooled (weighted by Welch segments),
    then every person weighted equally. ``people``: person -> (pose (4, 4), shape (4,), seconds);
    ``raw``: person -> (4, S) every column of :func:`signal_names`; ``n_modes``: modes among them."""

    pose: np.ndarray
    shape: np.ndarray
    people: dict
    info: dict
    raw: dict = field(default_factory=dict)
    n_modes: int = 0


def band_reference(pieces, exclude_people=(), frozen=None, only_people=None) -> BandReference:
    """The real band-power reference from every piece of >= 10 s of ``pieces`` (normally all three splits:
    the test split alone has 5 such pieces of 3 people), leaving out ``exclude_people`` (and, with
    ``only_people``, everyone else). With ``frozen`` the leading shape modes are measured too."""
    acc: dict = {}
    used = 0
    for p in pieces:
        if len(p) < NPERSEG or p.person in exclude_people or (only_people is not None and p.person not in only_people):
            continue
        raw, n = piece_bands(p, frozen)
        a = acc.setdefault(p.person, [np.zeros_like(raw), 0, 0])
        a[0] += n * raw; a[1] += n; a[2] += len(p)
        used += 1
    if not acc:
        raise LongEvalError(f"no real piece reaches {NPERSEG} frames (10 s) for the band powers; "
                            "point --data/--test-data at longer clips")
    raw = {k: a[0] / a[1] for k, a in sorted(acc.items())}
    people = {k: (r[:, :4], r[:, 4], acc[k][2] / FPS) for k, r in raw.items()}
    pose = np.mean([v[0] for v in people.values()], 0)
    shape = np.mean([v[1] for v in people.values()], 0)
    return BandReference(pose, shape, people, {"band_people": len(people), "band_pieces": used,
                                               "band_seconds": round(sum(v[2] for v in people.values()), 1)},
                         raw, LEAD_MODES if frozen is not None else 0)


def group_values(raw: np.ndarray, mean_raw: np.ndarray) -> np.ndarray:
    """Powers (..., 4, S) -> the band rule's values (..., 4, G) of :func:`group_names`, each in units of
    the mean real person's power (``mean_raw`` (4, S)): pooled pose = the mean of the 4 pose signals' ratios
    (the pooled ratio of :func:`score`), pooled non-rigid, then x, y, log-scale, roll and the modes alone."""
    r = raw / np.maximum(mean_raw, 1e-300)
    return np.concatenate([r[..., :4].mean(-1, keepdims=True), r[..., 4:5], r[..., :4], r[..., 5:]], -1)


@dataclass
class BandRule:
    """The band rule of METRICS.md (Long-horizon drift): a value passes a band and signal when it lies inside
    the interquartile range of the real people's values (every person weighted equally, each the mean of
    their pieces). Values are in units of the mean real person's power (``mean_raw``)."""

    groups: tuple
    mean_raw: np.ndarray      # (4, S) the equal-weight mean over people
    q25: np.ndarray           # (4, G)
    q75: np.ndarray           # (4, G)
    people: tuple
    values: np.ndarray        # (P, 4, G) every person's values

    def judge(self, v: np.ndarray) -> dict:
        """values (4, G) -> {"GROUP_BAND": {"value", "q25", "q75", "pass"}}."""
        out = {}
        for i, b in enumerate(BAND_RULE_BANDS):
            for j, g in enumerate(self.groups):
                x = float(v[i, j])
                out[f"{g}_{b}"] = {"value": x, "q25": float(self.q25[i, j]), "q75": float(self.q75[i, j]),
                                   "pass": bool(np.isfinite(x) and self.q25[i, j] <= x <= self.q75[i, j])}
        return out

    def judge_streams(self, stream_bands: np.ndarray) -> dict:
        """Per-stream powers (N, 4, S) -> :meth:`judge` of their median over the streams."""
        return self.judge(np.median(group_values(stream_bands, self.mean_raw), axis=0))


def band_rule(ref: BandReference) -> BandRule:
    """The :class:`BandRule` of a reference: quartiles over its people of :func:`group_values`."""
    names = list(ref.raw)
    raws = np.array([ref.raw[n] for n in names])
    mean_raw = raws.mean(0)
    vals = group_values(raws, mean_raw)
    q25, q75 = np.percentile(vals, [25, 75], axis=0)
    return BandRule(group_names(ref.n_modes), mean_raw, q25, q75, tuple(names), vals)


def leave_one_out(ref: BandReference) -> dict:
    """Every person of ``ref`` against the band rule of the other people (METRICS.md: the
    leave-one-person-out range): person -> {"inside", "total"}; how far one real person is from passing."""
    out = {}
    for n in ref.raw:
        others = BandReference(ref.pose, ref.shape, {k: v for k, v in ref.people.items() if k != n}, {},
                               {k: v for k, v in ref.raw.items() if k != n}, ref.n_modes)
        if len(others.raw) < 2:
            continue
        rule = band_rule(others)
        cells = rule.judge(group_values(ref.raw[n], rule.mean_raw))
        out[n] = {"inside": int(sum(c["pass"] for c in cells.values())), "total": len(cells)}
    return out


def rule_summary(cells: dict) -> dict:
    """{"people", "cells", "inside", "total", "pass", "margin"}: margin = the smallest log distance of a value
    to the nearer quartile (positive inside; ``-inf`` for a zero or non-finite value)."""
    ms = []
    for c in cells.values():
        v, lo, hi = c["value"], c["q25"], c["q75"]
        if not (np.isfinite(v) and v > 0 and lo > 0):
            ms.append(-np.inf)
            continue
        ms.append(min(np.log(v / lo), np.log(hi / v)))
    inside = sum(c["pass"] for c in cells.values())
    return {"inside": int(inside), "total": len(cells), "pass": inside == len(cells),
            "margin": float(min(ms)) if ms else float("nan")}


def band_ratios(pose: np.ndarray, shape: np.ndarray, ref_pose: np.ndarray, ref_shape: np.ndarray) -> np.ndarray:
    """The 8 band ratios the rule judges (pose: mean of the 4 per-signal ratios; shape), as :func:`score`."""
    pr = (pose / np.maximum(ref_pose, 1e-300)).mean(-1)
    return np.concatenate([pr, shape / np.maximum(ref_shape, 1e-300)], -1)


def band_spread(ref: BandReference, n_splits: int = 2000, seed: int = 0) -> dict:
    """How far real people differ from each other in band power: random person-disjoint halves of the
    reference people, the band ratios of one half's mean over the other's. Returns the 5/50/95th
    percentile of each of the 8 ratios and the share of splits that pass the band rule."""
    names = list(ref.people)
    k = len(names)
    if k < 4:
        return {"people": k, "splits": 0, "pass_rate": float("nan"), "bands": {}}
    pose = np.array([ref.people[n][0] for n in names])
    shape = np.array([ref.people[n][1] for n in names])
    rng = np.random.default_rng(seed)
    rs = []
    for _ in range(n_splits):
        idx = rng.permutation(k)
        a, b = idx[:k // 2], idx[k // 2:]
        rs.append(band_ratios(pose[a].mean(0), shape[a].mean(0), pose[b].mean(0), shape[b].mean(0)))
    rs = np.array(rs)
    ok = ((rs >= BAND_RANGE[0]) & (rs <= BAND_RANGE[1])).all(1)
    return {"people": k, "half": k // 2, "splits": n_splits, "pass_rate": float(ok.mean()),
            "bands": {key: [float(v) for v in np.percentile(rs[:, i], [5, 50, 95])] for i, key in enumerate(BAND_KEYS)}}


def use_band_reference(s: "Stats", ref: BandReference, outside: BandReference | None = None) -> "Stats":
    """``s`` with its band powers replaced by the reference's (the other statistics stay) and its band
    rules set: ``all`` from ``ref``, ``outside_train`` from ``outside`` (the people outside train) when given."""
    s.pose_band, s.shape_band = ref.pose, ref.shape
    s.info = {**s.info, **ref.info}
    s.rules = {"all": band_rule(ref)}
    if outside is not None and len(outside.raw) >= 2:
        s.rules["outside_train"] = band_rule(outside)
        s.info = {**s.info, "band_people_outside_train": len(outside.raw)}
    return s


def _judge_people(mine: BandReference, rule: BandRule) -> dict:
    """The median over ``mine``'s people of their band values (against ``rule``'s mean person), judged."""
    raws = np.array([mine.raw[n] for n in mine.raw])[..., :rule.mean_raw.shape[-1]]
    return rule.judge(np.median(group_values(raws, rule.mean_raw), axis=0))


def floor_band_metrics(floor_pieces, band_pieces, frozen=None, outside_people=None) -> dict:
    """The floor row's band metrics: its people's band powers against a reference built from every other
    person of ``band_pieces`` (real vs real, no person on both sides): the 8 mean ratios (diagnostics) and
    the band rule (``band_rule``: the median over the floor people inside the other people's interquartile
    range), also against the other people outside train (``outside_people``); {} when it has no piece of
    >= 10 s."""
    fp = {p.person for p in floor_pieces if len(p) >= NPERSEG}
    if not fp:
        return {}
    mine = band_reference([p for p in floor_pieces if p.person in fp], frozen=frozen)
    others = band_reference(band_pieces, exclude_people=fp, frozen=frozen)
    r = band_ratios(mine.pose, mine.shape, others.pose, others.shape)
    out = {k: float(v) for k, v in zip(BAND_KEYS, r)}
    cells = _judge_people(mine, band_rule(others))
    out.update(band_rule=cells, band_rule_summary={**rule_summary(cells), "people": len(others.raw),
                                                   "floor_people": len(mine.raw)})
    if outside_people is not None:
        try:
            oth = band_reference(band_pieces, exclude_people=fp, frozen=frozen, only_people=set(outside_people))
        except LongEvalError:
            oth = None
        if oth is not None and len(oth.raw) >= 2:
            cells = _judge_people(mine, band_rule(oth))
            out.update(band_rule_outside_train=cells,
                       band_rule_outside_train_summary={**rule_summary(cells), "people": len(oth.raw),
                                                        "floor_people": len(mine.raw)})
    return out


def longest_lag(pieces) -> int:
    """The longest lag (frames, <= 20 s) that at least :data:`MIN_LAG_PIECES` pieces reach."""
    lens = sorted((len(p) for p in pieces), reverse=True)
    if len(lens) < MIN_LAG_PIECES:
        raise LongEvalError(f"need at least {MIN_LAG_PIECES} real pieces for the pose-change reference, got "
                            f"{len(lens)}; point --data/--test-data at more clips")
    return int(min(lens[MIN_LAG_PIECES - 1] - 1, MAX_LAG_S * FPS))


def real_stats(pieces, frozen: M.FrozenTierA, lag: int, seed: int = 0) -> Stats:
    """The same statistics for real pieces: FTD, speed and shape from ``REAL_WINDOWS`` windows of 40 frames
    (``data.eval_windows``), spectra from the pieces of >= 10 s (each normalised from its first frame),
    pose changes and residuals of every frame pair ``lag`` frames apart."""
    from . import data

    win, _ = data.eval_windows(pieces, 40, REAL_WINDOWS, seed)
    win = win.astype(np.float64)
    f = frozen.features(win)
    try:
        bref = band_reference(pieces, frozen=frozen)
    except LongEvalError:                      # no piece of >= 10 s: the caller gives a band reference
        bref = BandReference(np.full((4, 4), np.nan), np.full(4, np.nan), {}, {"band_people": 0, "band_pieces": 0,
                                                                               "band_seconds": 0.0})
    ch = {q: [] for q in POSE_QUANTITIES}
    res, da = [], []
    n_lag = 0
    for p in pieces:
        if len(p) <= lag:
            continue
        n_lag += 1
        lm = p.landmarks.astype(np.float64)
        a, b = lm[:-lag], lm[lag:]
        for q, v in pose_change(b[:, None], a).items():
            ch[q].append(v)
        res.append(M.procrustes_residual(b, a))
        da.append(frozen.features(b)[:, 4:] - frozen.features(a)[:, 4:])
    return Stats(rules={"all": band_rule(bref)} if bref.raw else {},
                 ftd={wd: M.ftd_descriptors(f, wd, frozen) for wd in (8, 20)}, speed=_motion(win),
                 pose_band=bref.pose, shape_band=bref.shape,
                 change={q: np.concatenate(v) for q, v in ch.items()}, residual=float(np.concatenate(res).mean()),
                 shape_a=np.concatenate(da), out_of_frame=out_of_frame_share(win), n_streams=len(win),
                 info={"pieces": len(pieces), **bref.info, "lag_frames": lag, "lag_pieces": n_lag, "lag_pairs": int(sum(len(v) for v in ch["roll"]))})


def change_ranges(real: Stats) -> dict:
    """Real 99% ranges of the pose changes: central 99% for log-scale and roll, [0, p99] for translation."""
    out = {q: tuple(float(v) for v in np.percentile(real.change[q], [0.5, 99.5])) for q in ("logscale", "roll")}
    out["trans"] = (0.0, float(np.percentile(real.change["trans"], 99)))
    return out


def score(s: Stats, real: Stats, floor_shape_fd: float, n_ftd: dict, n_shape: int, seed: int = 0) -> dict:
    """The metrics of one set of statistics against the real reference (names as in the module doc)."""
    rng = np.random.default_rng(seed)
    out = {"out_of_frame": s.out_of_frame, "finite": s.finite, "bound_engaged": None}
    if not np.isfinite(s.speed).all():
        for k in ("ftd_8", "ftd_20", "speed_ratio", "accel_ratio", "jerk_ratio", "shape_fd", "shape_fd_ratio",
                  "residual_ratio", *(f"pose_{b}" for b in BAND_NAMES), *(f"shape_{b}" for b in BAND_NAMES),
                  *(f"pose_in_{q}" for q in POSE_QUANTITIES), "pose_in_range"):
            out[k] = float("nan")
        return out
    for w in (8, 20):
        a, b = s.ftd[w], real.ftd[w]
        n = min(n_ftd[w], len(a), len(b))
        out[f"ftd_{w}"] = M.frechet_distance(a[rng.choice(len(a), n, replace=False)], b[rng.choice(len(b), n, replace=False)])
    rs = np.maximum(real.speed, 1e-30)
    out["speed_ratio"], out["accel_ratio"], out["jerk_ratio"] = (float(v) for v in s.speed / rs)
    pr = s.pose_band / np.maximum(real.pose_band, 1e-300)
    sr = s.shape_band / np.maximum(real.shape_band, 1e-300)
    for i, b in enumerate(BAND_NAMES):
        out[f"pose_{b}"] = float(pr[i].mean())
        out[f"shape_{b}"] = float(sr[i])
    rg = change_ranges(real)
    for q in POSE_QUANTITIES:
        v = s.change[q]
        out[f"pose_in_{q}"] = float(np.mean((v >= rg[q][0]) & (v <= rg[q][1])))
    out["pose_in_range"] = min(out[f"pose_in_{q}"] for q in POSE_QUANTITIES)
    out["logscale_p95"] = float(np.percentile(np.abs(s.change["logscale"]), 95))
    n = min(n_shape, len(s.shape_a), len(real.shape_a))
    out["shape_fd"] = M.frechet_distance(s.shape_a[rng.choice(len(s.shape_a), n, replace=False)],
                                         real.shape_a[rng.choice(len(real.shape_a), n, replace=False)])
    out["shape_fd_ratio"] = out["shape_fd"] / max(floor_shape_fd, 1e-30)
    out["residual_ratio"] = s.residual / max(real.residual, 1e-30)
    if s.stream_bands is not None:
        for name, rule in real.rules.items():
            key = "band_rule" if name == "all" else f"band_rule_{name}"
            cells = rule.judge_streams(s.stream_bands[..., :rule.mean_raw.shape[-1]])
            out[key] = cells
            out[f"{key}_summary"] = {**rule_summary(cells), "people": len(rule.people)}
    return out


def _inside(v: float, lo: float, hi: float) -> tuple[bool, float]:
    """(pass, margin): the margin is the distance to the nearer bound, negative outside."""
    if not np.isfinite(v):
        return False, float("nan")
    m = min(v - lo, hi - v)
    return bool(m >= 0), float(m)


def checks(m: dict) -> dict:
    """Pass and margin of every per-minute rule of :data:`RULES` for one minute's metrics."""
    out = {}
    oof = m["out_of_frame"]
    out["out_of_frame"] = (bool(oof < 0.01), 0.01 - oof)
    pin = m.get("pose_in_range", float("nan"))
    out["pose_in_range"] = (bool(np.isfinite(pin) and pin >= 0.95), pin - 0.95)
    out["speed_ratio"] = _inside(m.get("speed_ratio", float("nan")), *SPEED_RANGE)
    if "band_rule_summary" in m:     # METRICS.md: median over the streams inside the real people's IQR
        bs = m["band_rule_summary"]
        out["bands"] = (bool(bs["pass"]), bs["margin"])
    else:                            # no per-stream powers (a hand-made metrics dict): the mean ratio range
        bands = [_inside(m.get(k, float("nan")), *BAND_RANGE) for k in BAND_KEYS]
        out["bands"] = (all(p for p, _ in bands), min((mg for _, mg in bands), default=float("nan")))
    for k, key in (("shape_fd", "shape_fd_ratio"), ("residual", "residual_ratio")):
        v = m.get(key, float("nan"))
        out[k] = (bool(np.isfinite(v) and v <= 1.5), 1.5 - v)
    return {k: {"pass": p, "margin": float(mg)} for k, (p, mg) in out.items()}


def growth_check(per_minute: dict) -> dict:
    """FTD-20 at the last minute <= 1.25x minute 1 (per_minute: {minute: metrics})."""
    ms = sorted(per_minute)
    a, b = per_minute[ms[0]].get("ftd_20", np.nan), per_minute[ms[-1]].get("ftd_20", np.nan)
    if len(ms) < 2 or not (np.isfinite(a) and np.isfinite(b)):
        return {"pass": False, "margin": float("nan"), "ratio": float("nan")}
    r = b / max(a, 1e-30)
    return {"pass": bool(r <= 1.25), "margin": float(1.25 - r), "ratio": float(r)}


# ------------------------------------------------------------------------------------------ streams
@dataclass
class Source:
    """One row: produces the analysed segments of its streams.

    ``segments(refs (R, 68, 2), seeds S, minutes) -> ({minute: (R*S, SEGMENT, 68, 2)}, strip (len(STRIP
    minutes present), 68, 2) of stream 0)``; rows are ordered reference-major (r * S + s)."""

    name: str
    kind: str  # "model" | "baseline"
    segments: Callable
    minutes_cap: int | None = None  # longest horizon this row runs (Python-only models)
    meta: dict = field(default_factory=dict)


def _cut(stream: np.ndarray, minutes, with_ref: np.ndarray | None = None) -> tuple[dict, list]:
    """stream (K, F, 68, 2) of frames 1..F after the reference -> segments per minute and strip frames."""
    seg = {m: np.asarray(stream[:, m * FRAMES_PER_MINUTE - SEGMENT:m * FRAMES_PER_MINUTE], np.float64) for m in minutes}
    strip = [np.asarray(stream[0, m * FRAMES_PER_MINUTE - 1], np.float64) for m in STRIP_MINUTES if m in minutes]
    return seg, strip


def _stack(parts: list[dict], minutes) -> dict:
    return {m: np.concatenate([p[m] for p in parts]) for m in minutes}


def python_source(name: str, kind: str, generate: Callable, minutes_cap: int | None = None, meta=None,
                  batch_refs: bool = False) -> Source:
    """A row whose ``generate(refs (N, 136), n_frames, seed) -> (N, n_frames, 136)`` runs in Python.
    Per reference (all seeds at once, seed ``100 + r``) unless ``batch_refs``, to bound memory."""

    def segments(refs, seeds, minutes, progress=None):
        n = max(minutes) * FRAMES_PER_MINUTE
        flat = refs.reshape(len(refs), -1)
        parts, strip = [], None
        if batch_refs:
            out = np.asarray(generate(np.repeat(flat, seeds, 0), n, 100), np.float32).reshape(len(refs) * seeds, n, 68, 2)
            seg, strip = _cut(out, minutes)
            if progress:
                progress(len(refs))
            return seg, [refs[0].astype(np.float64)] + strip
        for r in range(len(refs)):
            out = np.asarray(generate(np.repeat(flat[r:r + 1], seeds, 0), n, 100 + r), np.float32).reshape(seeds, n, 68, 2)
            seg, st = _cut(out, minutes)
            parts.append(seg)
            strip = strip if strip is not None else st
            del out
            if progress:
                progress(1)
        return _stack(parts, minutes), [refs[0].astype(np.float64)] + strip

    return Source(name, kind, segments, minutes_cap, meta or {})


def find_cli() -> Path:
    """The release ``headmotion`` binary of this checkout (or on PATH)."""
    from .data import ROOT

    for p in (ROOT / "target" / "release" / "headmotion", ROOT / "target" / "debug" / "headmotion"):
        if p.is_file():
            return p
    w = shutil.which("headmotion")
    if w:
        return Path(w)
    raise LongEvalError("the headmotion CLI is not built: run `cargo build --release -p headmotion-cli` "
                        "(crate models are free-run through it)")


def cli_source(name: str, path: Path, cli: Path, meta=None) -> Source:
    """A crate model free-run through ``headmotion generate`` (one call per reference, S characters with
    seeds 100 + r*S ..; the next call runs while the previous output is analysed)."""

    def run_one(tmp: Path, r: int, ref: np.ndarray, seeds: int, n: int) -> Path:
        face, out = tmp / f"ref{r}.npy", tmp / f"out{r}.npy"
        np.save(face, ref.astype(np.float32))
        cmd = [str(cli), "generate", "--model", str(path), "--face", str(face), "--seed", str(100 + r * seeds),
               "--characters", str(seeds), "--frames", str(n), "--out", str(out)]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise LongEvalError(f"{name}: `{' '.join(cmd)}` failed ({p.returncode}): {p.stderr.strip()}")
        m = re.search(r"bound engaged on (\d+) of (\d+) character-frames", p.stdout + p.stderr)
        if m:                                                          # semantic models: the CLI counts it
            counts["engaged"] += int(m.group(1))
            counts["frames"] += int(m.group(2))
        return out

    counts = {"engaged": 0, "frames": 0}

    def segments(refs, seeds, minutes, progress=None):
        n = max(minutes) * FRAMES_PER_MINUTE
        if n * seeds > 1_000_000:
            raise LongEvalError(f"{n} frames x {seeds} seeds exceeds the CLI's 1,000,000 frames per call; "
                                "use fewer --seeds or --minutes")
        parts, strip = [], None
        with tempfile.TemporaryDirectory(prefix="longeval-") as td, ThreadPoolExecutor(1) as pool:
            tmp = Path(td)
            fut = pool.submit(run_one, tmp, 0, refs[0], seeds, n)
            for r in range(len(refs)):
                out = fut.result()
                if r + 1 < len(refs):
                    fut = pool.submit(run_one, tmp, r + 1, refs[r + 1], seeds, n)
                a = np.load(out, mmap_mode="r")
                a = a.reshape(seeds, n, 68, 2)
                seg, st = _cut(a, minutes)
                parts.append(seg)
                strip = strip if strip is not None else st
                del a
                out.unlink()
                if progress:
                    progress(1)
        return _stack(parts, minutes), [refs[0].astype(np.float64)] + strip

    src = Source(name, "model", segments, None, meta or {})
    src.meta["_bound_counts"] = counts
    return src


# ------------------------------------------------------------------------------------------- driver
@dataclass
class LongSettings:
    minutes: tuple = MINUTES
    references: int = 16
    seeds: int = 2
    python_minutes: int = 10  # horizon of the Python-only comparison models
    quick: bool = False
    seed: int = 0


def run(sources: list[Source], test_pieces, val_pieces, frozen: M.FrozenTierA, st: LongSettings,
        log=print, floor_name: str = "real (val vs test)", band_pieces=None, outside_people=None) -> dict:
    """Free-runs every source and scores it; returns the result dictionary (what long.json holds).
    ``test_pieces`` are the judged people and the references, ``val_pieces`` the floor row (checkpoint
    selection swaps them: judged on val, floor from test, ``floor_name`` saying so). ``band_pieces``
    (normally every real split) give the band-power reference (:func:`band_reference`); without them the
    judged pieces do. The floor row's band ratios compare its people with all the other band people.
    ``outside_people`` (the people outside train) give the second band rule reported beside all people."""
    from tqdm import tqdm

    from . import data

    t0 = time.time()
    lag = longest_lag(test_pieces)
    real = real_stats(test_pieces, frozen, lag, seed=st.seed + 11)
    floor = real_stats(val_pieces, frozen, min(lag, longest_lag(val_pieces)), seed=st.seed + 12)
    band_pieces = list(test_pieces) if band_pieces is None else list(band_pieces)
    bref = band_reference(band_pieces, frozen=frozen)
    oref = None
    if outside_people is not None:
        try:
            oref = band_reference(band_pieces, frozen=frozen, only_people=set(outside_people))
        except LongEvalError:
            oref = None
    use_band_reference(real, bref, oref)
    spread = band_spread(bref, seed=st.seed)
    refs = data.eval_windows(test_pieces, 1, st.references, seed=st.seed + 778)[0][:, 0].astype(np.float64)
    n_streams = st.references * st.seeds
    n_ftd = {w: n_streams * ((SEGMENT - w) // (w // 2) + 1) for w in (8, 20)}
    n_shape = n_streams * len(range(0, SEGMENT, SHAPE_STRIDE))
    fa = floor.shape_a
    rng = np.random.default_rng(st.seed)
    ns = min(n_shape, len(fa), len(real.shape_a))
    floor_fd = M.frechet_distance(fa[rng.choice(len(fa), ns, replace=False)],
                                  real.shape_a[rng.choice(len(real.shape_a), ns, replace=False)])
    fl = score(floor, real, floor_fd, n_ftd, n_shape, seed=st.seed)
    fl.update(floor_band_metrics(val_pieces, band_pieces, frozen, outside_people))
    res = {floor_name: {"kind": "real", "minutes": {str(m): fl for m in st.minutes},
                                  "checks": {str(m): checks(fl) for m in st.minutes}, "growth": None,
                                  "horizon_min": None, "seconds": 0.0, "strip": None}}
    log(f"long: real reference {real.info}; floor {floor.info}; shape-FD floor {floor_fd:.3f} at N {ns}; "
        f"{time.time() - t0:.0f} s")
    timing = {"real_s": round(time.time() - t0, 1)}
    for src in sources:
        ts = time.time()
        mins = tuple(m for m in st.minutes if src.minutes_cap is None or m <= src.minutes_cap)
        if not mins:
            log(f"long: {src.name}: skipped (its horizon {src.minutes_cap} min is below minute {min(st.minutes)})")
            continue
        bar = tqdm(total=st.references, desc=f"{src.name} ({max(mins)} min)", file=sys.stderr, mininterval=5)
        try:
            segs, strip = src.segments(refs, st.seeds, mins, progress=bar.update)
        except Exception as e:  # a broken row must not take the report down
            bar.close()
            log(f"warning: {src.name}: generation failed ({type(e).__name__}: {e}); scored as non-finite")
            segs = {m: np.full((n_streams, SEGMENT, 68, 2), np.nan) for m in mins}
            strip = None
        bar.close()
        tg = time.time() - ts
        per = {}
        for m in mins:
            s = segment_stats(segs[m], np.repeat(refs, st.seeds, 0), frozen)
            per[m] = score(s, real, floor_fd, n_ftd, n_shape, seed=st.seed + m)
            bc = src.meta.get("_bound_counts")
            if bc and bc["frames"]:                                     # share over the whole stream (the CLI's count)
                per[m]["bound_engaged"] = bc["engaged"] / bc["frames"]
        res[src.name] = {"kind": src.kind, "meta": {k: v for k, v in src.meta.items() if not k.startswith("_")}, "horizon_min": max(mins),
                         "minutes": {str(m): v for m, v in per.items()},
                         "checks": {str(m): checks(v) for m, v in per.items()},
                         "growth": growth_check(per) if len(per) > 1 else None,
                         "generate_s": round(tg, 1), "seconds": round(time.time() - ts, 1),
                         "strip": None if strip is None else np.stack(strip)}
        ok = all(c["pass"] for cm in res[src.name]["checks"].values() for c in cm.values())
        log(f"long: {src.name}: {max(mins)} min in {time.time() - ts:.0f} s (generation {tg:.0f} s); "
            f"passes every minute rule: {ok}")
        timing[src.name] = round(time.time() - ts, 1)
    timing["total_s"] = round(time.time() - t0, 1)
    return {"rows": res, "timing": timing, "real": real.info, "floor": floor.info, "shape_fd_floor": floor_fd,
            "band_reference": {"people": {k: {"seconds": v[2], "pose": v[0].mean(-1).tolist(), "shape": v[1].tolist()}
                                          for k, v in bref.people.items()}, **bref.info},
            "band_spread": spread,
            "band_rules": {k: rule_json(r) for k, r in real.rules.items()},
            "band_leave_one_out": leave_one_out(bref),
            "ranges": change_ranges(real), "n_ftd": n_ftd, "n_shape": n_shape,
            "settings": {"minutes": list(st.minutes), "references": st.references, "seeds": st.seeds,
                         "python_minutes": st.python_minutes, "quick": st.quick, "segment_frames": SEGMENT,
                         "nperseg": NPERSEG, "bands_hz": [list(b) for b in BANDS]}}


def rule_json(rule: BandRule) -> dict:
    """What long.json keeps of a band rule: its people, groups and quartiles (x the mean person)."""
    return {"people": list(rule.people), "groups": list(rule.groups), "bands": list(BAND_RULE_BANDS),
            "q25": rule.q25.tolist(), "q75": rule.q75.tolist(), "mean_raw": rule.mean_raw.tolist(),
            "columns": list(signal_names(rule.mean_raw.shape[-1] - 5))}


def passes(row: dict) -> bool:
    """Every rule at every minute (and the FTD-20 growth rule when there are two minutes)."""
    ok = all(c["pass"] for cm in row["checks"].values() for c in cm.values())
    return ok and (row.get("growth") is None or row["growth"]["pass"])
