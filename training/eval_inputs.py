"""What an evaluation compares (``training.evaluate``, ``training.ladder``): the real splits
(:class:`RealData`, :func:`draw_windows`), the frozen Tier A transforms and procedural amplitudes
(:func:`load_frozen`, :func:`freeze`), the rows to score (:class:`Row`: a weights file through
:func:`model_row`, the reference rows through :func:`baseline_rows`), and the protocol's constants
(:data:`SCORE` frames scored, :data:`METRIC_INFO` the kind and meaning of every metric).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import metrics as M
from . import procedural as P

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "assets" / "eval"
FROZEN_PATH = ASSETS / "frozen_tier_a.npz"
AMP_PATH = ASSETS / "procedural_amplitudes.json"
SUMS_PATH = ASSETS / "SHA256SUMS"
SCORE = 40  # scored frames: the last 40 of every sequence, as in the paper
BASELINES = ("static",) + P.VARIANTS
REAL_FLOOR = "real (val vs test)"
METRIC_INFO = {**M.METRIC_INFO, "fmd_e": ("distance", "FD of the frozen Tier B motion-encoder embeddings")}


class EvaluateError(ValueError):
    """Bad arguments or inputs of the evaluation; the message names the fix."""


# ------------------------------------------------------------------------------------------ data
def draw_windows(pieces, length: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Evaluation windows and the person of each: ``(windows (n, length, 68, 2) f64, persons (n,) str)``,
    drawn by ``training.data.eval_windows`` (the project's one scheme); a missing length is an EvaluateError."""
    from . import data

    try:
        win, _, who = data.eval_windows(pieces, length, n, seed, persons=True)
    except data.DataError as e:
        raise EvaluateError(f"{e} (use shorter --frames or more data)") from e
    return win.astype(np.float64), who


@dataclass
class RealData:
    """The three real splits as cleaned pieces."""

    train: list
    val: list
    test: list
    source: str

    def every(self) -> list:
        """Every piece of the three splits (the long-stream band reference pools them)."""
        return [*self.train, *self.val, *self.test]

    def outside_train(self) -> set:
        """The people outside real_train (the band rule is also reported against them alone)."""
        train = {p.person for p in self.train}
        return {p.person for p in (*self.val, *self.test) if p.person not in train}


def load_real(data_dir: str | None, test_data: str | None) -> RealData:
    """real_train and real_val from ``data_dir`` (default ../shared/data); real_test from its test split, or
    every clip of ``test_data`` when that is another folder of landmark npz."""
    from . import data

    d = data_dir or None                           # None: the default folders (data.data_folders)
    train = data.load_pieces(d, split="train")
    val = data.load_pieces(d, split="val")
    folders = {f.resolve() for f in data.data_folders(d)}
    if test_data is None or Path(test_data).resolve() in folders:
        test, src = data.load_pieces(d, split="test"), f"{data.describe_data(d)} (test split)"
    else:
        test, src = data.load_pieces(test_data, split=None), f"{test_data} (every clip)"
    for name, ps in (("train", train), ("val", val), ("test", test)):
        if not ps:
            raise EvaluateError(f"no usable real_{name} pieces (data {d}, test data {test_data}); check the folder")
    return RealData(train, val, test, src)


def freeze(real: RealData, seed: int = 0, log=print) -> tuple[M.FrozenTierA, dict]:
    """Fits and writes the frozen Tier A transforms and the procedural amplitudes on real_train."""
    from . import encoder as E

    wins, _ = draw_windows(real.train, 81, 3000, seed)
    fz = M.fit_frozen(wins, seed=seed, source="real_train, 3000 windows of 81 frames, seed 0")
    sha = fz.save(FROZEN_PATH)
    w41, _ = draw_windows(real.train, 41, 3000, seed + 1)
    amp = P.fit_amplitudes(w41, match_frames=40)
    AMP_PATH.write_text(json.dumps(amp, indent=1) + "\n")
    E.write_sums()
    log(f"freeze: wrote {FROZEN_PATH} (sha256 {sha}) and {AMP_PATH}")
    return fz, amp


def load_frozen(real_factory: Callable[[], RealData] | None = None, log=print) -> tuple[M.FrozenTierA, dict]:
    """The committed frozen transforms and amplitudes (fitted on real_train when missing)."""
    if not FROZEN_PATH.is_file() or not AMP_PATH.is_file():
        if real_factory is None:
            raise EvaluateError(f"{FROZEN_PATH} missing: run `python -m training.evaluate freeze`")
        log("frozen Tier A transforms missing: fitting them on real_train")
        return freeze(real_factory(), log=log)
    return M.FrozenTierA.load(FROZEN_PATH), json.loads(AMP_PATH.read_text())


# ------------------------------------------------------------------------------------ generators
@dataclass
class Row:
    """One row of the report: a generator of ``(N, n_frames, 136)`` frames from references ``(N, 136)``."""

    name: str
    kind: str  # "model" | "baseline"
    generate: Callable[[np.ndarray, int, int], np.ndarray] | None
    meta: dict = field(default_factory=dict)


def read_weights_meta(path: Path) -> dict:
    """The ``__metadata__`` of a weights file (SPEC.md section 7), or an error naming the problem."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), "np") as fh:
            return dict(fh.metadata() or {})
    except (SafetensorError, OSError, ValueError) as e:
        raise EvaluateError(f"cannot read model weights {path}: {e} (pass a headmotion-weights .safetensors)") from e


SPEC_OPTIONS = {"slow": float, "latent": float, "prefill": int, "mode_origin": float, "bound_origin": float,
                "activity": float, "activity_between": float, "activity_within": float, "activity_tau": float}
"""``NAME=PATH@slow=0,prefill=16``: per-row inference options of a crate model (the slow layer's and the
latent's amplitude, ``training.models.NoiseSettings``; ``prefill``: observe the pair that many times before
frame 1, an experiment on the Transformer's start; ``mode_origin`` / ``bound_origin``: where the generator's
modes and the bound's mode centre start, ``training.models.check_origins``; ``activity``: the activity
envelope's amplitude, and ``activity_between / activity_within / activity_tau``: its config keys set on the
loaded model, SPEC 9.9, an experiment before they go into a file). Python rows only (``--python`` for
``evaluate long``)."""


def split_options(spec: str) -> tuple[str, dict]:
    """``SPEC@k=v,k=v`` -> ``(SPEC, {k: v})`` with the keys of :data:`SPEC_OPTIONS`."""
    if "@" not in spec:
        return spec, {}
    base, _, opts = spec.rpartition("@")
    out = {}
    for kv in filter(None, opts.split(",")):
        k, eq, v = kv.partition("=")
        if not eq or k not in SPEC_OPTIONS:
            raise EvaluateError(f"model option {kv!r} in {spec!r}: use NAME=PATH@key=value with keys "
                                f"{', '.join(SPEC_OPTIONS)}")
        try:
            out[k] = SPEC_OPTIONS[k](v)
        except ValueError as e:
            raise EvaluateError(f"model option {kv!r} in {spec!r}: {v!r} is not a {SPEC_OPTIONS[k].__name__}") from e
    return base, out


def model_spec(spec: str) -> tuple[str, Path, dict]:
    """``PATH`` or ``NAME=PATH`` of a headmotion-weights file -> ``(name or "", path, metadata)``; a missing
    file or another format is an :class:`EvaluateError` naming the fix (options after ``@`` are dropped:
    :func:`split_options`)."""
    spec, _ = split_options(spec)
    name, _, path = spec.rpartition("=") if "=" in spec else ("", "", spec)
    path = Path(path)
    if not path.is_file():
        raise EvaluateError(f"model file {path} not found (pass PATH or NAME=PATH of a .safetensors)")
    meta = read_weights_meta(path)
    if meta.get("format") != "headmotion-weights":
        raise EvaluateError(f"{path} is not a headmotion-weights file (format={meta.get('format')!r}); "
                            "export it with training.export")
    return name, path, meta


def model_row(spec: str, device="cpu") -> Row:
    """``path`` or ``name=path`` -> a Row that runs ``training.models.generate`` on ``export.load(path)``
    (the generator on ``device``; inputs and draws stay on the host, outputs come back to it)."""
    name, path, meta = model_spec(spec)
    if meta.get("kind") in ("actor", "hitdvae"):  # the paper's comparison VAEs: training.vae, prior samples
        from . import vae_models as vae

        try:
            vmodel = vae.load(path).to(device)
        except vae.VaeError as e:
            raise EvaluateError(str(e)) from e
        return Row(name or path.stem, "model", lambda refs, n, seed: vae.generate(vmodel, refs, int(n), seed),
                   {"path": str(path), "sha256": M.sha256_file(path),
                    **{k: meta.get(k, "") for k in ("kind", "variant", "ablation", "config")}})
    try:
        from . import export, model_config, reference
    except ImportError as e:
        raise EvaluateError(f"training.export / training.reference are not importable ({e}); "
                            "the model rows need them") from e
    gen = export.load(str(path)).to(device)
    _, opts = split_options(spec)
    prefill = opts.pop("prefill", 1)
    origins = {k: opts.pop(k) for k in ("mode_origin", "bound_origin") if k in opts}
    act = {k: opts.pop(k) for k in ("activity_between", "activity_within", "activity_tau") if k in opts}
    if act:
        from dataclasses import replace

        try:
            gen.cfg = replace(gen.cfg, **act)
        except model_config.ModelConfigError as e:
            raise EvaluateError(f"{spec}: {e}") from e
    try:
        settings = reference.NoiseSettings(**opts)
    except model_config.ModelConfigError as e:
        raise EvaluateError(f"{spec}: {e}") from e

    def run(refs, n, seed):
        import torch

        torch.manual_seed(seed)
        return reference.generate(gen, np.asarray(refs, np.float32), int(n), settings, seed, prefill=prefill, **origins)

    return Row(name or path.stem, "model", run, {"path": str(path), "sha256": M.sha256_file(path),
                                               **({"options": split_options(spec)[1]} if "@" in spec else {}),
                                               **{k: meta.get(k, "") for k in ("kind", "variant", "ablation", "config")}})


def baseline_rows(names: list[str], amp: dict) -> list[Row]:
    out = []
    for n in names:
        if n == "static":
            out.append(Row("static", "baseline", P.StaticBaseline().generate, {"about": "frame 0 repeated"}))
        elif n in P.VARIANTS:
            out.append(Row(n, "baseline", P.make_variant(n, amp).generate, {"about": "Perlin/fBm head bob"}))
        else:
            raise EvaluateError(f"unknown baseline {n!r}; choose from {', '.join(BASELINES)}")
    return out


def safe_generate(row: Row, refs: np.ndarray, n: int, seed: int, log=print) -> np.ndarray:
    """Runs a generator; a crash or a wrong shape becomes NaN frames (reported as non-finite), not an abort."""
    try:
        out = np.asarray(row.generate(refs.reshape(len(refs), -1), n, seed), np.float64)
        if out.shape != (len(refs), n, 136):
            raise EvaluateError(f"generator returned shape {out.shape}, expected {(len(refs), n, 136)}")
        return out.reshape(len(refs), n, 68, 2)
    except Exception as e:  # a broken model must not take the report down with it
        log(f"warning: {row.name}: generation failed ({type(e).__name__}: {e}); scored as non-finite")
        return np.full((len(refs), n, 68, 2), np.nan)
