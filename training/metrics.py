"""Tier A landmark-space metrics of ``../shared/docs/METRICS.md`` (pure numpy/scipy functions).

Every function takes landmark sequences in model space (SPEC.md section 2: [0,1] image coordinates, x right,
y down, 25 fps) shaped ``(N, T, 68, 2)`` (or ``(N, T, 136)``, interleaved ``x0, y0, x1, y1, ...``) and
returns plain floats or arrays. Nothing here touches the disk except :meth:`FrozenTierA.save`/``load``.

Frame features (frozen, fitted on real_train by :func:`fit_frozen`):
    IOD_t  = |mean(p[42:48]) - mean(p[36:42])|          inter-ocular distance
    c_t    = mean(p[27:48])                               head centre (nose + eyes)
    roll_t = atan2 of the right-eye -> left-eye vector    (0 for an upright face)
    Y_t    = R(-roll_t) (X_t - c_t) / IOD_t                canonical shape, (68, 2)
    a_t    = PCA_16(vec(Y_t)),  r_t = [c_x, c_y, log IOD_t, roll_t]
    f_t    = ([r_t, a_t] - mean) / std                     (20,)

Metric families (each documented at its function): Frechet distances (FLD-frame, t-FLD, FTD-W, FVMD-LM), spectra, structure function and kurtosis, diversity and APD, static-ness,
jitter, identity (long-horizon drift: ``training.longeval``). ``*_ratio`` metrics are ``generated / real`` (ideal 1), distances are
lower-is-better and always reported next to the real-vs-real floor.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import fft as sfft
from scipy import signal as ssignal

from training import landmarks

FPS = float(landmarks.FPS)
N_POINTS = 68
PCA_K = 16
FTD_WINDOWS = (8, 20, 40)
FTD_CHANNELS = 10
SF_TAUS = (1, 2, 4, 8, 16)
SPECTRUM_BANDS = ((0.5, 2.0), (2.0, 6.0), (6.0, 12.5))

RIGHT_EYE = np.arange(36, 42)
LEFT_EYE = np.arange(42, 48)
CENTRE_POINTS = np.arange(27, 48)
# Face regions of FVMD-LM (5 regions x 8 direction bins x {velocity, acceleration} = 80 dims).
FVMD_REGIONS = {
    "jaw": np.arange(0, 17),
    "brows": np.arange(17, 27),
    "nose": np.arange(27, 36),
    "eyes": np.arange(36, 48),
    "mouth": np.arange(48, 68),
}
# Points that carry identity and move little with expression: jaw, nose, eye corners.
IDENTITY_POINTS = np.concatenate([np.arange(0, 17), np.arange(27, 36), np.array([36, 39, 42, 45])])


class MetricsError(ValueError):
    """Bad input to a metric (wrong shape, too few samples); the message names the fix."""


# --------------------------------------------------------------------------------------------- shapes
def as_points(x: np.ndarray) -> np.ndarray:
    """(..., 136) or (..., 68, 2) -> float64 (..., 68, 2)."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape[-2:] == (N_POINTS, 2):
        return a
    if a.shape[-1] == 2 * N_POINTS:
        return a.reshape(*a.shape[:-1], N_POINTS, 2)
    raise MetricsError(f"expected landmarks shaped (..., 68, 2) or (..., 136), got {a.shape}")


def as_sequences(x: np.ndarray, min_frames: int = 2) -> np.ndarray:
    """(N, T, 68|136[, 2]) -> float64 (N, T, 68, 2), with T >= min_frames."""
    a = as_points(x)
    if a.ndim != 4:
        raise MetricsError(f"expected sequences shaped (N, T, 68, 2), got {a.shape}")
    if a.shape[0] < 1 or a.shape[1] < min_frames:
        raise MetricsError(f"need at least 1 sequence of {min_frames} frames, got {a.shape[:2]}")
    return a


def all_finite(*arrays: np.ndarray) -> bool:
    """True when every array holds only finite numbers (a diverged generator gives inf/NaN)."""
    return all(bool(np.isfinite(np.asarray(a)).all()) for a in arrays)


# ------------------------------------------------------------------------------------ frame geometry
def eye_centres(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 68, 2) -> right and left eye centres, each (..., 2)."""
    return x[..., RIGHT_EYE, :].mean(-2), x[..., LEFT_EYE, :].mean(-2)


def iod(x: np.ndarray) -> np.ndarray:
    """Inter-ocular distance, (..., 68, 2) -> (...)."""
    r, l = eye_centres(as_points(x))
    return np.linalg.norm(l - r, axis=-1)


def rigid_canonical(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rigid part and canonical shape of every frame.

    (..., 68, 2) -> centre (..., 2), IOD (...), roll (...) in radians, canonical Y (..., 68, 2) with
    ``Y = R(-roll)(X - c) / IOD``. A degenerate face (IOD 0) gets IOD 1e-12 instead of a division by zero.
    """
    x = as_points(x)
    r, l = eye_centres(x)
    d = l - r
    dist = np.maximum(np.linalg.norm(d, axis=-1), 1e-12)
    roll = np.arctan2(d[..., 1], d[..., 0])
    c = x[..., CENTRE_POINTS, :].mean(-2)
    cos, sin = np.cos(roll)[..., None], np.sin(roll)[..., None]
    q = x - c[..., None, :]
    # R(-roll) = [[cos, sin], [-sin, cos]]
    y = np.stack([cos * q[..., 0] + sin * q[..., 1], -sin * q[..., 0] + cos * q[..., 1]], -1)
    return c, dist, roll, y / dist[..., None, None]


# ----------------------------------------------------------------------------------- frozen features
@dataclass
class FrozenTierA:
    """Transforms fitted on real_train once and frozen: PCA of canonical shapes, z-score, FTD stds."""

    pca_mean: np.ndarray  # (136,)
    pca_components: np.ndarray  # (16, 136), rows orthonormal
    feat_mean: np.ndarray  # (20,)
    feat_std: np.ndarray  # (20,)
    ftd_std: dict = field(default_factory=dict)  # W -> (FTD_CHANNELS * k_W,)
    source: str = ""

    def features(self, x: np.ndarray) -> np.ndarray:
        """Landmarks (..., 68, 2) -> z-scored frame features f (..., 20) = [r (4), a (16)]."""
        return self.features_from(*rigid_canonical(x))

    def features_from(self, c, dist, roll, y) -> np.ndarray:
        """:meth:`features` from the outputs of :func:`rigid_canonical`."""
        a = (y.reshape(*y.shape[:-2], 2 * N_POINTS) - self.pca_mean) @ self.pca_components.T
        r = np.concatenate([c, np.log(dist)[..., None], roll[..., None]], -1)
        return (np.concatenate([r, a], -1) - self.feat_mean) / self.feat_std

    def save(self, path: str | Path) -> str:
        """Writes an npz and returns its sha256."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        extra = {f"ftd_std_{w}": v for w, v in self.ftd_std.items()}
        with open(path, "wb") as fh:
            np.savez(fh, pca_mean=self.pca_mean, pca_components=self.pca_components, feat_mean=self.feat_mean,
                     feat_std=self.feat_std, source=np.array(self.source), **extra)
        return sha256_file(path)

    @classmethod
    def load(cls, path: str | Path) -> "FrozenTierA":
        """Reads what :meth:`save` wrote; a missing or malformed file raises MetricsError naming the fix."""
        path = Path(path)
        if not path.is_file():
            raise MetricsError(f"frozen Tier A transforms not found at {path} "
                               "(run `python -m training.evaluate freeze` to fit them on real_train)")
        try:
            z = np.load(path, allow_pickle=False)
            ftd = {int(k.split("_")[-1]): z[k] for k in z.files if k.startswith("ftd_std_")}
            out = cls(z["pca_mean"], z["pca_components"], z["feat_mean"], z["feat_std"], ftd, str(z["source"]))
        except (KeyError, ValueError, OSError) as e:
            raise MetricsError(f"malformed frozen Tier A file {path}: {e} (delete it and rerun "
                               "`python -m training.evaluate freeze`)") from e
        if out.pca_components.shape != (PCA_K, 2 * N_POINTS) or out.feat_std.shape != (4 + PCA_K,):
            raise MetricsError(f"frozen Tier A file {path} has wrong shapes (rerun `python -m training.evaluate freeze`)")
        return out


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def fit_frozen(train: np.ndarray, max_frames: int = 60000, seed: int = 0, source: str = "") -> FrozenTierA:
    """Fits the frozen transforms on real_train sequences (N, T, 68, 2) (T >= 40 for every FTD scale)."""
    x = as_sequences(train)
    if not all_finite(x):
        raise MetricsError("real_train windows contain NaN/inf (clean the data before fitting)")
    frames = x.reshape(-1, N_POINTS, 2)
    rng = np.random.default_rng(seed)
    if len(frames) > max_frames:
        frames = frames[rng.choice(len(frames), max_frames, replace=False)]
    if len(frames) < 10 * (4 + PCA_K):
        raise MetricsError(f"need at least {10 * (4 + PCA_K)} real_train frames to fit, got {len(frames)}")
    c, dist, roll, y = rigid_canonical(frames)
    flat = y.reshape(len(frames), -1)
    mean = flat.mean(0)
    _, _, vt = np.linalg.svd(flat - mean, full_matrices=False)
    comps = vt[:PCA_K]
    a = (flat - mean) @ comps.T
    raw = np.concatenate([c, np.log(dist)[:, None], roll[:, None], a], -1)
    fz = FrozenTierA(mean, comps, raw.mean(0), np.maximum(raw.std(0), 1e-9), {}, source)
    f = fz.features(x)
    for w in FTD_WINDOWS:
        if x.shape[1] >= w:
            fz.ftd_std[w] = np.maximum(_ftd_raw(f, w).std(0), 1e-9)
    return fz


@dataclass
class Prepared:
    """Per-frame geometry of one set of sequences, computed once and shared by every metric."""

    x: np.ndarray  # (N, T, 68, 2)
    c: np.ndarray  # (N, T, 2)
    dist: np.ndarray  # (N, T) IOD
    roll: np.ndarray  # (N, T)
    y: np.ndarray  # (N, T, 68, 2) canonical shapes
    f: np.ndarray  # (N, T, 20) frozen features

    @property
    def sig(self) -> np.ndarray:
        """(N, T, 4) rigid signals: head centre x, y, log IOD, roll."""
        return np.concatenate([self.c, np.log(self.dist)[..., None], self.roll[..., None]], -1)


def prepare(x: np.ndarray, frozen: "FrozenTierA", min_frames: int = 8) -> Prepared:
    """Sequences (N, T, 68, 2) -> their :class:`Prepared` geometry and features."""
    x = as_sequences(x, min_frames=min_frames)
    c, dist, roll, y = rigid_canonical(x)
    return Prepared(x, c, dist, roll, y, frozen.features_from(c, dist, roll, y))


# ------------------------------------------------------------------------------------ Frechet distance
def frechet_from_stats(mu1, s1, mu2, s2, eps: float = 1e-10) -> float:
    """Stable symmetric Frechet distance between Gaussians, float64.

    ``S1h = sqrt(S1 + eps I)`` by eigh; ``M = S1h S2 S1h``;
    ``FD = |mu1 - mu2|^2 + tr S1 + tr S2 - 2 sum sqrt(eigvalsh(M))`` (negative eigenvalues clipped to 0,
    the result clipped at 0). Returns NaN when any input is not finite.
    """
    mu1, mu2 = np.atleast_1d(np.asarray(mu1, np.float64)), np.atleast_1d(np.asarray(mu2, np.float64))
    s1, s2 = np.atleast_2d(np.asarray(s1, np.float64)), np.atleast_2d(np.asarray(s2, np.float64))
    if not all_finite(mu1, mu2, s1, s2):
        return float("nan")
    w, v = np.linalg.eigh(s1 + eps * np.eye(len(mu1)))
    s1h = (v * np.sqrt(np.clip(w, 0, None))) @ v.T
    m = s1h @ s2 @ s1h
    ev = np.linalg.eigvalsh((m + m.T) / 2)
    d = mu1 - mu2
    fd = float(d @ d + np.trace(s1) + np.trace(s2) - 2 * np.sum(np.sqrt(np.clip(ev, 0, None))))
    return max(fd, 0.0)


def frechet_distance(a: np.ndarray, b: np.ndarray, eps: float = 1e-10) -> float:
    """FD between two sample sets (n1, d) and (n2, d) (``np.cov`` with N-1; ``eps``: see
    :func:`frechet_from_stats`; the training validation passes 1e-9). Biased by O(d/N): compare only at
    equal N with N >= 10-20 d. NaN when a set is not finite or has fewer than 2 samples."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise MetricsError(f"frechet_distance needs two (n, d) arrays with equal d, got {a.shape} and {b.shape}")
    if len(a) < 2 or len(b) < 2 or not all_finite(a, b):
        return float("nan")
    return frechet_from_stats(a.mean(0), np.cov(a, rowvar=False), b.mean(0), np.cov(b, rowvar=False), eps)


def equal_subsample(a: np.ndarray, b: np.ndarray, cap: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random rows of a and b, the same count for both: min(len a, len b, cap)."""
    n = min(len(a), len(b), cap)
    ia = rng.choice(len(a), n, replace=False) if len(a) > n else np.arange(len(a))
    ib = rng.choice(len(b), n, replace=False) if len(b) > n else np.arange(len(b))
    return a[ia], b[ib]


# ------------------------------------------------------------------------------ sequence descriptors
def tfld_descriptors(f: np.ndarray) -> np.ndarray:
    """t-FLD descriptor: (N, T, d) -> (N, 2d) = weighted mean and weighted std over time,
    weights ``linspace(0.2, 0.8, T)`` normalised to sum 1."""
    w = np.linspace(0.2, 0.8, f.shape[1])
    w = (w / w.sum())[None, :, None]
    mu = (w * f).sum(1)
    sd = np.sqrt(np.clip((w * (f - mu[:, None]) ** 2).sum(1), 0, None))
    return np.concatenate([mu, sd], -1)


def _ftd_raw(f: np.ndarray, w: int) -> np.ndarray:
    """(N, T, 20) features -> (N * n_windows, 10 * k) DCT descriptors of windows of length w, stride w/2,
    first 10 channels minus the window mean, orthonormal DCT-II along time, coefficients 1..min(8, w-1)."""
    n, t, _ = f.shape
    stride = max(w // 2, 1)
    starts = np.arange(0, t - w + 1, stride)
    win = np.stack([f[:, s:s + w, :FTD_CHANNELS] for s in starts], 1)  # (N, nW, w, 10)
    win = win - win.mean(2, keepdims=True)
    k = min(8, w - 1)
    coef = sfft.dct(win, type=2, norm="ortho", axis=2)[:, :, 1:k + 1]  # (N, nW, k, 10)
    return coef.reshape(n * len(starts), k * FTD_CHANNELS)


def ftd_descriptors(f: np.ndarray, w: int, frozen: FrozenTierA) -> np.ndarray:
    """FTD-w window descriptors divided by their real_train std: (N * n_windows, 10 * k)."""
    if w not in frozen.ftd_std:
        raise MetricsError(f"frozen transforms have no FTD-{w} stds (refit with windows of >= {w} frames)")
    return _ftd_raw(f, w) / frozen.ftd_std[w]


def fvmd_descriptors(x: np.ndarray) -> np.ndarray:
    """FVMD-LM descriptor per sequence, (N, T, 68, 2) -> (N, 80).

    Velocity and acceleration of every point in units of 1% of the sequence's median IOD; each vector
    ``d`` votes into one of 8 direction bins with weight ``ceil(log2(min(|d|, 255) + 1)) / 8``; votes are
    summed per face region (jaw, brows, nose, eyes, mouth) per 4-frame cube and averaged over cubes.
    Layout: [velocity | acceleration], each region-major (region * 8 + bin). Needs T >= 6. Magnitudes
    below 1e-6 (float rounding) count as 0, which the formula maps to weight 0.
    """
    x = as_sequences(x, min_frames=6)
    n = len(x)
    unit = 0.01 * np.maximum(np.median(iod(x), axis=1), 1e-12)[:, None, None, None]
    region_of = np.zeros(N_POINTS, np.int64)
    for i, idx in enumerate(FVMD_REGIONS.values()):
        region_of[idx] = i
    v = np.diff(x, axis=1) / unit
    a = np.diff(v, axis=1)
    parts = []
    for d in (v, a):
        nc = d.shape[1] // 4
        d = d[:, :nc * 4]
        mag = np.linalg.norm(d, axis=-1)
        mag = np.where(mag < 1e-6, 0.0, mag)  # rounding noise of a constant motion is no motion
        wgt = np.ceil(np.log2(np.minimum(mag, 255.0) + 1.0)) / 8.0
        ang = np.arctan2(d[..., 1], d[..., 0])
        b = np.floor((ang + np.pi) / (2 * np.pi / 8)).astype(np.int64) % 8
        cube = (np.arange(nc * 4) // 4)[None, :, None]
        idx = ((np.arange(n)[:, None, None] * nc + cube) * 40 + region_of[None, None, :] * 8 + b)
        hist = np.bincount(idx.ravel(), weights=np.nan_to_num(wgt).ravel(), minlength=n * nc * 40)
        parts.append(hist.reshape(n, nc, 40).mean(1))
    return np.concatenate(parts, -1)


# -------------------------------------------------------------------------------- spectra and motion
def rigid_signals(x: np.ndarray) -> np.ndarray:
    """(N, T, 68, 2) -> (N, T, 4) = head centre x, y, log IOD, roll."""
    c, dist, roll, _ = rigid_canonical(x)
    return np.concatenate([c, np.log(dist)[..., None], roll[..., None]], -1)


def mean_psd(sig: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD (fs 25, nperseg min(32, T), linear detrend) along axis 1, averaged over sequences.
    (N, T, c) -> frequencies (nf,), PSD (nf, c)."""
    t = sig.shape[1]
    freqs, p = ssignal.welch(sig, fs=FPS, nperseg=min(32, t), detrend="linear", axis=1)
    return freqs, p.mean(0)


def spectrum_metrics(gen_sig: np.ndarray, real_sig: np.ndarray) -> tuple[dict, tuple]:
    """Log-spectral distance (dB, f >= 0.5 Hz, mean over the 4 rigid signals) and band-power ratios
    (power of gen / power of real in 0.5-2, 2-6, 6-12.5 Hz, mean over the 4 signals).

    A power floor of 1e-8 x the real signal's mean PSD keeps a static sequence finite (about -80 dB).
    Returns (metrics, (freqs, gen PSD, real PSD))."""
    f, pg = mean_psd(gen_sig)
    _, pr = mean_psd(real_sig)
    keep = f >= 0.5
    floor = 1e-8 * np.maximum(pr[keep].mean(0), 1e-300)
    lsd = np.sqrt(np.mean((10 * np.log10((pg[keep] + floor) / (pr[keep] + floor))) ** 2, axis=0))
    out = {"spectrum_lsd_db": float(np.mean(lsd))}
    for lo, hi in SPECTRUM_BANDS:
        sel = (f >= lo) & (f <= hi) if hi >= FPS / 2 else (f >= lo) & (f < hi)
        ratio = pg[sel].sum(0) / np.maximum(pr[sel].sum(0), 1e-300)
        out[f"band_{lo:g}_{hi:g}_ratio"] = float(np.mean(ratio))
    return out, (f, pg, pr)


def structure_function(c: np.ndarray, taus=SF_TAUS) -> np.ndarray:
    """S2(tau) = E |c_{t+tau} - c_t|^2 of head-centre tracks (N, T, 2); NaN where T <= tau."""
    out = []
    for tau in taus:
        if c.shape[1] <= tau:
            out.append(np.nan)
        else:
            out.append(float(np.mean(np.sum((c[:, tau:] - c[:, :-tau]) ** 2, -1))))
    return np.array(out)


def sf_slope(s2: np.ndarray, taus=SF_TAUS) -> float:
    """Log-log slope of S2(tau) (2 for smooth ballistic motion, 0 for white noise). NaN if S2 has zeros."""
    ok = np.isfinite(s2) & (s2 > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(np.asarray(taus, float)[ok]), np.log(s2[ok]), 1)[0])


def excess_kurtosis(v: np.ndarray) -> float:
    """Excess kurtosis of pooled values (0 for a Gaussian); NaN for a constant input."""
    v = np.asarray(v, np.float64).ravel()
    v = v[np.isfinite(v)]
    if len(v) < 4:
        return float("nan")
    m = v - v.mean()
    var = np.mean(m ** 2)
    if var <= 1e-30:
        return float("nan")
    return float(np.mean(m ** 4) / var ** 2 - 3.0)


def seq_iod(x: np.ndarray) -> np.ndarray:
    """Median IOD of each sequence, (N, T, 68, 2) -> (N,)."""
    return np.maximum(np.median(iod(x), axis=1), 1e-12)


def speed_stats(x: np.ndarray, dist: np.ndarray | None = None) -> dict:
    """Per-sequence motion statistics in IOD units: mean speed, early/late speed, acceleration, jerk,
    RMS displacement from the first frame. (N, T, 68, 2) -> dict of (N,) arrays. ``dist``: per-frame IODs
    (N, T) when already computed."""
    s = (seq_iod(x) if dist is None else np.maximum(np.median(dist, axis=1), 1e-12))[:, None, None]
    v = np.linalg.norm(np.diff(x, axis=1), axis=-1) / s  # (N, T-1, 68)
    half = v.shape[1] // 2
    a = np.diff(x, 2, axis=1)
    j = np.diff(x, 3, axis=1)
    return {
        "speed": v.mean((1, 2)),
        "speed_early": v[:, :half].mean((1, 2)) if half else v.mean((1, 2)),
        "speed_late": v[:, half:].mean((1, 2)),
        "accel": np.linalg.norm(a, axis=-1).mean((1, 2)) / s[:, 0, 0] if a.shape[1] else np.zeros(len(x)),
        "jerk": np.linalg.norm(j, axis=-1).mean((1, 2)) / s[:, 0, 0] if j.shape[1] else np.zeros(len(x)),
        "rms_disp": np.sqrt(np.mean(np.sum((x - x[:, :1]) ** 2, -1), (1, 2))) / s[:, 0, 0],
    }


def hf_nonrigid_share(x: np.ndarray, cut_hz: float = 6.0, y: np.ndarray | None = None) -> float:
    """Share of non-rigid (canonical shape) power above ``cut_hz`` (Welch, f > 0). NaN for no motion.
    ``y``: the canonical shapes of x when already computed."""
    if y is None:
        _, _, _, y = rigid_canonical(x)
    y = y.reshape(y.shape[0], y.shape[1], -1)
    f, p = mean_psd(y)
    p = p.sum(-1)
    tot = p[f > 0].sum()
    if tot <= 1e-20:  # float rounding of a motionless shape (real non-rigid power is ~1e-4)
        return float("nan")
    return float(p[f > cut_hz].sum() / tot)


def _complex_centered(x: np.ndarray) -> np.ndarray:
    """(..., P, 2) -> centred complex points (..., P)."""
    z = x[..., 0] + 1j * x[..., 1]
    return z - z.mean(-1, keepdims=True)


def procrustes_residual(frames: np.ndarray, refs: np.ndarray) -> np.ndarray:
    """Similarity-Procrustes residual of identity points (jaw, nose, eye corners) of each frame vs its
    reference, in IOD units of the frame: RMS distance after the best scale + rotation + translation
    mapping the reference onto the frame. frames (..., 68, 2), refs broadcastable -> (...)."""
    a = _complex_centered(frames[..., IDENTITY_POINTS, :])
    b = _complex_centered(refs[..., IDENTITY_POINTS, :])
    ab = np.sum(np.conj(b) * a, -1)
    res = np.sum(np.abs(a) ** 2, -1) - np.abs(ab) ** 2 / np.maximum(np.sum(np.abs(b) ** 2, -1), 1e-30)
    return np.sqrt(np.clip(res, 0, None) / len(IDENTITY_POINTS)) / np.maximum(iod(frames), 1e-12)


def retrieval_top1(frames: np.ndarray, refs: np.ndarray, labels: np.ndarray | None = None) -> float:
    """Nearest-reference retrieval: share of frames (N, 68, 2) whose Procrustes-nearest reference among
    refs (N, 68, 2) is their own. With ``labels`` (N,) (for example the person of each reference), a hit is
    a nearest reference with the frame's own label (windows of one clip have near-identical references,
    so index identity would be a coin toss among them)."""
    a = _complex_centered(frames[:, IDENTITY_POINTS, :])  # (N, P)
    b = _complex_centered(refs[:, IDENTITY_POINTS, :])
    ab = np.conj(b) @ a.T  # (M refs, N frames)
    res = (np.sum(np.abs(a) ** 2, -1)[None, :] - np.abs(ab) ** 2 / np.maximum(np.sum(np.abs(b) ** 2, -1), 1e-30)[:, None])
    res = np.where(np.isfinite(res), res, np.inf)
    labels = np.arange(len(frames)) if labels is None else np.asarray(labels)
    return float(np.mean(labels[np.argmin(res, axis=0)] == labels))


def mean_pair_distance(desc: np.ndarray, n_pairs: int, rng: np.random.Generator) -> float:
    """Mean Euclidean distance of n_pairs random pairs (i != j) of descriptor rows."""
    n = len(desc)
    if n < 2:
        return float("nan")
    i = rng.integers(0, n, n_pairs)
    j = (i + rng.integers(1, n, n_pairs)) % n
    return float(np.mean(np.linalg.norm(desc[i] - desc[j], axis=-1)))


def apd(gens: np.ndarray) -> float:
    """Average pairwise distance of S generations from each of M references, in IOD units.

    gens (S, M, T, 68, 2): for every reference and pair of generations, the mean point distance over
    frames and points, divided by the median IOD of that reference's generations; averaged.
    A deterministic generator scores exactly 0."""
    g = as_points(gens)
    if g.ndim != 5 or g.shape[0] < 2:
        raise MetricsError(f"apd needs (S >= 2, M, T, 68, 2) generations, got {g.shape}")
    s = g.shape[0]
    scale = np.maximum(np.median(iod(g), axis=(0, 2)), 1e-12)  # (M,)
    tot, cnt = np.zeros(g.shape[1]), 0
    for i in range(s):
        for j in range(i + 1, s):
            tot += np.linalg.norm(g[i] - g[j], axis=-1).mean((1, 2))
            cnt += 1
    return float(np.mean(tot / cnt / scale))


# ---------------------------------------------------------------------------------- the main suite
@dataclass
class RealStats:
    """What a real reference set contributes to every comparison, computed once per replicate."""

    x: np.ndarray  # (N, T, 68, 2) scored frames
    refs: np.ndarray  # (N, 68, 2) reference frames (frame 0 of each window)
    f: np.ndarray
    tfld: np.ndarray
    ftd: dict
    fvmd: np.ndarray
    sig: np.ndarray
    s2: np.ndarray
    kurt: float
    speed: dict
    hf: float
    rms_p5: float
    diversity: float
    late_early: float
    identity: float
    labels: np.ndarray | None = None


def real_stats(x, refs: np.ndarray, frozen: FrozenTierA, seed: int = 0,
               labels: np.ndarray | None = None) -> RealStats:
    """Precomputes the real side of :func:`tier_a` (scored frames x (N, T, 68, 2) or their
    :class:`Prepared`, references (N, 68, 2))."""
    pr = x if isinstance(x, Prepared) else prepare(x, frozen)
    x, refs, f = pr.x, as_points(refs), pr.f
    tf = tfld_descriptors(f)
    sp = speed_stats(x, pr.dist)
    sig = pr.sig
    return RealStats(
        x=x, refs=refs, f=f, tfld=tf,
        ftd={w: ftd_descriptors(f, w, frozen) for w in FTD_WINDOWS if x.shape[1] >= w},
        fvmd=fvmd_descriptors(x), sig=sig, s2=structure_function(sig[..., :2]),
        kurt=excess_kurtosis(np.diff(sig[..., 3], axis=1)), speed=sp, hf=hf_nonrigid_share(x, y=pr.y),
        rms_p5=float(np.percentile(sp["rms_disp"], 5)),
        diversity=mean_pair_distance(tf, 300, np.random.default_rng(seed)),
        late_early=float(sp["speed_late"].mean() / max(sp["speed_early"].mean(), 1e-30)),
        identity=float(procrustes_residual(x, refs[:, None]).mean()), labels=labels,
    )


# Metric name -> (kind, one-line meaning). kind: "distance" lower is better, compare with the floor row;
# "ratio" gen / real, ideal 1; "value" ideal = the real_test value printed beside the table.
METRIC_INFO = {
    "fld_frame": ("distance", "FD of frame features f_t (FID analogue, blind to time)"),
    "t_fld": ("distance", "FD of per-sequence weighted mean/std of f_t (t-FID analogue)"),
    "ftd_8": ("distance", "FD of DCT descriptors of 8-frame windows"),
    "ftd_20": ("distance", "FD of DCT descriptors of 20-frame windows"),
    "ftd_40": ("distance", "FD of DCT descriptors of 40-frame windows (FVD analogue)"),
    "fvmd_lm": ("distance", "FD of landmark motion-direction histograms (FVMD analogue)"),
    "spectrum_lsd_db": ("distance", "log-spectral distance of rigid-signal PSDs, dB, f >= 0.5 Hz"),
    "band_0.5_2_ratio": ("ratio", "rigid power 0.5-2 Hz, gen / real"),
    "band_2_6_ratio": ("ratio", "rigid power 2-6 Hz, gen / real"),
    "band_6_12.5_ratio": ("ratio", "rigid power 6-12.5 Hz, gen / real"),
    "sf_ratio_1": ("ratio", "structure function S2(1) of the head centre, gen / real"),
    "sf_ratio_4": ("ratio", "S2(4), gen / real"),
    "sf_ratio_16": ("ratio", "S2(16), gen / real"),
    "sf_slope": ("value", "log-log slope of S2(tau), tau 1..16"),
    "roll_kurtosis": ("value", "excess kurtosis of 1-frame roll increments (real is bursty)"),
    "diversity_ratio": ("ratio", "mean distance of 300 random pairs of t-FLD descriptors, gen / real"),
    "speed_ratio": ("ratio", "mean |dx| / IOD, gen / real"),
    "frac_static": ("value", "share of sequences moving less than real's 5th percentile (real ~0.05)"),
    "late_early_ratio": ("ratio", "(late-half / early-half speed) gen over the same for real"),
    "accel_ratio": ("ratio", "mean |acceleration| / IOD, gen / real"),
    "jerk_ratio": ("ratio", "mean |jerk| / IOD, gen / real"),
    "hf_share": ("value", "share of non-rigid power above 6 Hz"),
    "identity_residual": ("value", "Procrustes residual of jaw/nose/eye corners vs the reference, IOD"),
    "retrieval_top1": ("value", "last frame's Procrustes-nearest reference is of its own person"),
}


def tier_a(gen: np.ndarray, gen_refs: np.ndarray, real: RealStats, frozen: FrozenTierA, seed: int = 0,
           max_frames: int = 10000, labels: np.ndarray | None = None) -> dict:
    """Every per-set Tier A metric of a generated set against one real set.

    gen (N, T, 68, 2) or its :class:`Prepared`: the scored frames (for example the last 40 generated
    frames); gen_refs (N, 68, 2):
    the reference frame each sequence started from; labels (N,): the person of each reference (for the
    retrieval metric). Compare at equal N and T with the real set.
    Returns {metric name: float} with the names of :data:`METRIC_INFO`; a set with NaN/inf frames gets
    NaN for every metric but ``nonfinite_share``.
    """
    pr = gen if isinstance(gen, Prepared) else None
    g = pr.x if pr is not None else as_sequences(gen, min_frames=8)
    gen_refs = as_points(gen_refs)
    if g.shape[1:] != real.x.shape[1:]:
        raise MetricsError(f"generated frames {g.shape[1:]} and real frames {real.x.shape[1:]} differ: compare at equal T")
    bad = ~np.isfinite(g).all((1, 2, 3))
    out = {"nonfinite_share": float(bad.mean())}
    if bad.any():
        out.update({k: float("nan") for k in METRIC_INFO})
        return out
    rng = np.random.default_rng(seed)
    pr = pr or prepare(g, frozen)
    f = pr.f
    fa, fb = equal_subsample(f.reshape(-1, f.shape[-1]), real.f.reshape(-1, f.shape[-1]), max_frames, rng)
    out["fld_frame"] = frechet_distance(fa, fb)
    tf = tfld_descriptors(f)
    out["t_fld"] = frechet_distance(*equal_subsample(tf, real.tfld, max_frames, rng))
    for w in FTD_WINDOWS:
        out[f"ftd_{w}"] = (frechet_distance(*equal_subsample(ftd_descriptors(f, w, frozen), real.ftd[w], max_frames, rng))
                           if w in real.ftd else float("nan"))
    out["fvmd_lm"] = frechet_distance(*equal_subsample(fvmd_descriptors(g), real.fvmd, max_frames, rng))
    sig = pr.sig
    spec, _ = spectrum_metrics(sig, real.sig)
    out.update(spec)
    s2 = structure_function(sig[..., :2])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = s2 / real.s2
    for tau in (1, 4, 16):
        out[f"sf_ratio_{tau}"] = float(ratio[SF_TAUS.index(tau)])
    out["sf_slope"] = sf_slope(s2)
    out["roll_kurtosis"] = excess_kurtosis(np.diff(sig[..., 3], axis=1))
    out["diversity_ratio"] = mean_pair_distance(tf, 300, rng) / max(real.diversity, 1e-30)
    sp = speed_stats(g, pr.dist)
    out["speed_ratio"] = float(sp["speed"].mean() / max(real.speed["speed"].mean(), 1e-30))
    out["frac_static"] = float(np.mean(sp["rms_disp"] < real.rms_p5))
    le = sp["speed_late"].mean() / sp["speed_early"].mean() if sp["speed_early"].mean() > 1e-30 else float("nan")
    out["late_early_ratio"] = float(le / real.late_early)
    out["accel_ratio"] = float(sp["accel"].mean() / max(real.speed["accel"].mean(), 1e-30))
    out["jerk_ratio"] = float(sp["jerk"].mean() / max(real.speed["jerk"].mean(), 1e-30))
    out["hf_share"] = hf_nonrigid_share(g, y=pr.y)
    out["identity_residual"] = float(procrustes_residual(g, gen_refs[:, None]).mean())
    out["retrieval_top1"] = retrieval_top1(g[:, -1], gen_refs, labels)
    return out


def real_reference_values(real: RealStats) -> dict:
    """The real set's own values of the "value" metrics (what a generator should match)."""
    return {
        "sf_slope": sf_slope(real.s2),
        "roll_kurtosis": real.kurt,
        "frac_static": 0.05,
        "hf_share": real.hf,
        "identity_residual": real.identity,
        "retrieval_top1": retrieval_top1(real.x[:, -1], real.refs, real.labels),
    }


# ------------------------------------------------------------------------------- confidence intervals
def mean_ci(values) -> dict:
    """Mean and 95% half-width (1.96 std / sqrt(R), std with R-1) over replicates, NaNs left out."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    n = len(v)
    if n == 0:
        return {"mean": float("nan"), "ci95": float("nan"), "n": 0}
    ci = 1.96 * v.std(ddof=1) / np.sqrt(n) if n > 1 else float("nan")
    return {"mean": float(v.mean()), "ci95": float(ci), "n": int(n)}
