"""Golden fixtures for the Rust parity tests (SPEC.md section 8), written into ``tests/fixtures/``.

``python -m training.fixtures [--out tests/fixtures] [--check]``

For every entry of :data:`FIXTURES`: ``<name>.safetensors`` (a tiny, seeded, randomly initialised
generator exported by ``training.export.save``; the final layer is scaled so that the faces move
visibly and stay finite over 120 frames) and ``<name>.fixture.safetensors``: one
:class:`training.models.ReferenceAnimator` run (K = 1: the reference face and its augmented partner as
the two rows, the random draws as inputs), the labelled activations of steps 0 and 1, and the 120
free-running frames of both rows. Some entries add ``<name>-k3.fixture.safetensors``: K = 3 teacher
forcing (``output.recon`` too). The run uses the weights as READ BACK from the written file (so f16
fixtures are computed from the f16-rounded weights, in f32).

Determinism: fixed seeds, ``torch.manual_seed``, one torch thread, f32, our own deterministic
safetensors writer, and a committed reference face (``reference_face.json``, made once from the shared
data when present: the mean of the first clean frame of 16 clips, each normalised with SPEC.md section 2).
``--check`` regenerates into a temporary folder and compares byte-for-byte; files that differ only by
float rounding (|diff| <= 1e-5, as on another CPU) pass with a note. ``README.md`` is generated too.
"""
from __future__ import annotations

import argparse
import filecmp
import json
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from training import data, devices, export, generators, model_config, prng, reference, slow_layer
from training import state

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "tests" / "fixtures"
FORMAT = "headmotion-fixture"
VERSION = "1"
N_FRAMES = 120
TRACE_STEPS = 2
REFERENCE = "reference_face.json"


@dataclass
class FixtureSpec:
    """One fixture: a tiny generator (``overrides`` on the ``tiny`` preset) and its run."""

    name: str
    kind: str
    seed: int
    overrides: dict = field(default_factory=dict)
    dtype: str = "f32"
    ablation: str = "none"
    k3: bool = False
    head_scale: float = 0.004     # multiplies the final layer's weight and bias
    semantic: bool = False        # the semantic state (SPEC 9) with the committed face model
    slow: float = 0.0             # a seeded slow layer (SPEC 9.8) with this gain; 0 = none


FIXTURES = [
    FixtureSpec("rnn-gan", "suhmo-rnn", 11, k3=True),
    FixtureSpec("rnn-delta", "suhmo-rnn", 12, {"variant": "delta"}, head_scale=0.2),
    FixtureSpec("rnn-nomix", "suhmo-rnn", 13, {"pair_mixing": False}, ablation="no-pair-g"),
    FixtureSpec("rnn-f16", "suhmo-rnn", 14, dtype="f16"),
    FixtureSpec("transformer-gan", "suhmo-transformer", 21, {"context": 130}, head_scale=0.003),
    FixtureSpec("transformer-window", "suhmo-transformer", 22, {"context": 8}, k3=True, head_scale=0.003),
    FixtureSpec("transformer-delta", "suhmo-transformer", 23, {"variant": "delta", "context": 8}, head_scale=0.2),
    FixtureSpec("rnn-semantic", "suhmo-rnn", 31, k3=True, head_scale=0.003, semantic=True),
    FixtureSpec("rnn-semantic-delta", "suhmo-rnn", 32, {"variant": "delta"}, head_scale=0.04, semantic=True),
    FixtureSpec("rnn-semantic-f16", "suhmo-rnn", 33, dtype="f16", head_scale=0.003, semantic=True),
    FixtureSpec("rnn-semantic-leak", "suhmo-rnn", 34, {"leak": 0.9}, head_scale=0.01, semantic=True),
    FixtureSpec("rnn-semantic-latent", "suhmo-rnn", 35, {"latent": 3, "latent_hold": 7}, k3=True, head_scale=0.01,
                semantic=True),
    FixtureSpec("transformer-semantic-latent", "suhmo-transformer", 43, {"context": 8, "latent": 3, "latent_hold": 7},
                head_scale=0.01, semantic=True),
    FixtureSpec("transformer-semantic", "suhmo-transformer", 41, {"context": 8}, k3=True, head_scale=0.003,
                semantic=True),
    FixtureSpec("transformer-semantic-delta", "suhmo-transformer", 42, {"variant": "delta", "context": 8},
                head_scale=0.04, semantic=True),
    # the shipped Transformer's head sizes (E 64 in 4 heads of 16: the blocked AVX-512 / AVX2 kernels)
    # with a context of 20 (two key blocks, the second partly used; the ring wraps within 120 frames)
    FixtureSpec("transformer-e64", "suhmo-transformer", 24, {"embed": 64, "heads": 4, "ff": 32, "context": 20},
                head_scale=0.003),
    FixtureSpec("transformer-semantic-e64", "suhmo-transformer", 44,
                {"embed": 64, "heads": 4, "ff": 32, "context": 20, "latent": 8, "latent_hold": 20},
                k3=True, head_scale=0.01, semantic=True),
    # the slow layer (SPEC 9.8): a seeded stable VAR(2) over the pose and 8 modes, a knot every 3 frames
    FixtureSpec("rnn-semantic-slow", "suhmo-rnn", 36, {"latent": 3, "latent_hold": 7}, k3=True, head_scale=0.01,
                semantic=True, slow=1.5),
    FixtureSpec("transformer-semantic-slow", "suhmo-transformer", 46, {"context": 8}, head_scale=0.01,
                semantic=True, slow=1.5),
    # the mode origin (SPEC 9.5): tokens measured from half the row's start coefficients;
    # the weights carry it (config key `mode_origin`) and the run uses the model's own (no setting); the
    # log-scale coordinate has its own leak (config key `leak_scale`, SPEC 9.5)
    FixtureSpec("rnn-semantic-origin", "suhmo-rnn", 37, {"leak": 0.9, "leak_scale": 0.8, "mode_origin": 0.5},
                head_scale=0.01, semantic=True),
    # the activity envelope (SPEC 9.9): a per-row gain on the head output (a fast tau, so the 120 frames see
    # it vary), on a leaky RNN with a latent and a slow layer (the gain acts before both)
    FixtureSpec("rnn-semantic-activity", "suhmo-rnn", 38,
                {"leak": 0.95, "latent": 3, "latent_hold": 7, "activity_between": 0.5, "activity_within": 0.7,
                 "activity_tau": 0.3}, head_scale=0.01, semantic=True, slow=1.5),
]
FACE_MODEL = ROOT / "assets" / "state" / "face_model.safetensors"
"""The committed face model (``python -m training.state fit``) the semantic fixtures use."""
NOISE = reference.NoiseSettings()


class FixtureError(RuntimeError):
    """Fixtures cannot be written or are not current; the message names the fix."""


# --------------------------------------------------------------------------------------------------
# reference face
# --------------------------------------------------------------------------------------------------
def mean_face_from_data(data_dir: Path, n_clips: int = 16) -> tuple[np.ndarray, list[str]]:
    """Mean of the first fully detected frame of the first ``n_clips`` clips (clips.tsv order), each
    normalised on itself (K = 1). ``(136,)`` float64 and the clip names used."""
    rows = (data_dir / "clips.tsv").read_text().splitlines()[1:]
    faces, used = [], []
    for row in rows:
        clip = row.split("\t")[0]
        try:
            c = data.load_clip(data_dir / "landmarks" / f"{clip}.npz", clip)
        except data.DataError:
            continue
        ok = np.flatnonzero((c.detected == 1) & np.isfinite(c.landmarks).all(axis=(1, 2)))
        if not len(ok):
            continue
        frame = c.landmarks[ok[0]]
        faces.append(data.normalise(frame, data.fit_norm(frame)).astype(np.float64).reshape(-1))
        used.append(clip)
        if len(used) == n_clips:
            break
    if not faces:
        raise FixtureError(f"no usable clip in {data_dir}: commit a tests/fixtures/{REFERENCE} instead")
    return np.mean(faces, axis=0), used


def reference_face(out: Path, data_dir: Path | None = None) -> np.ndarray:
    """The committed reference face ``(136,)`` f32; created once from the shared data when missing."""
    path = out / REFERENCE
    if not path.is_file():
        src = DEFAULT_OUT / REFERENCE
        if src.is_file() and src.resolve() != path.resolve():
            path.write_bytes(src.read_bytes())
        else:
            data_dir = Path(data_dir or data.DEFAULT_DATA_DIR)
            if not (data_dir / "clips.tsv").is_file():
                raise FixtureError(f"{path} is missing and no shared data at {data_dir} to make it: restore "
                                   f"it from git (git checkout tests/fixtures/{REFERENCE})")
            face, used = mean_face_from_data(data_dir)
            doc = {"about": "mean face (normalised, SPEC.md section 2, face_size 0.45) of the first clean frame "
                            "of these clips; the reference face of the parity fixtures",
                   "clips": used, "face": [round(float(v), 6) for v in face]}
            path.write_text(json.dumps(doc, indent=1) + "\n")
    try:
        face = np.asarray(json.loads(path.read_text())["face"], dtype=np.float32)
    except (ValueError, KeyError, TypeError) as e:
        raise FixtureError(f"{path} is not a reference face file ({e}): restore it from git") from e
    if face.shape != (136,):
        raise FixtureError(f"{path} holds {face.shape} values, expected 136: restore it from git")
    return face


# --------------------------------------------------------------------------------------------------
# generation
# --------------------------------------------------------------------------------------------------
def fixture_slow_layer(seed: int, gain: float, dims: int = 12, hold: int = 3):
    """A seeded stable slow layer (SPEC 9.8) for fixtures: VAR(2) ``A_1 = 0.9 I + noise``, ``A_2 = -0.1 I``,
    innovations of a few thousandths (the pose and mode scale), one knot every ``hold`` frames."""
    rng = np.random.default_rng(seed + 500)
    a = np.stack([0.9 * np.eye(dims) + 0.03 * rng.standard_normal((dims, dims)), -0.1 * np.eye(dims)])
    q = np.diag(rng.uniform(1e-5, 1e-4, dims))
    var = slow_layer.VarModel(a, q, tuple(f"s{i}" for i in range(dims)), rate=25 // hold)
    layer = slow_layer.SlowLayer.from_var(var, gain)
    layer.hold = hold
    return layer


def _build(spec: FixtureSpec, path: Path) -> generators.Generator:
    """Seeded tiny generator, spectral norm folded, final layer scaled, written and read back."""
    torch.manual_seed(spec.seed)
    overrides = dict(spec.overrides)
    fm = None
    if spec.semantic:
        fm = state.FaceModel.load(FACE_MODEL)
        overrides.update(state="semantic", modes=fm.modes)
    cfg = model_config.GenConfig.preset(spec.kind, "tiny", **overrides)
    trained = generators.build_generator(cfg)                          # as training builds it (SN on)
    if fm is not None:
        trained.set_face_model(fm)
    gen = generators.build_generator(cfg, spectral_norm=False)
    gen.load_state_dict(trained.export_tensors())
    last = gen.out.fc3 if spec.kind == "suhmo-rnn" else gen.head.fc2
    with torch.no_grad():
        last.weight.mul_(spec.head_scale)
        last.bias.mul_(spec.head_scale)
    if spec.slow:
        gen.set_slow_layer(fixture_slow_layer(spec.seed, spec.slow))
    info = {"purpose": "parity fixture (random init, not trained)", "preset": "tiny", "seed": spec.seed,
            "head_scale": spec.head_scale}
    export.save(gen, path, dtype=spec.dtype, ablation=spec.ablation, train_info=info)
    return export.load(path)


def _write_fixture(path: Path, weights: str, inputs: dict, trace: dict, recon: torch.Tensor | None,
                   frames: torch.Tensor, observed: int, extra: dict, semantic: dict | None = None) -> dict:
    tensors = {"input.frames": inputs["frames"], "input.vel0": inputs["vel0"], **trace,
               "output.frames": frames, **(semantic or {})}
    if recon is not None and recon.shape[1] > 0:
        tensors["output.recon"] = recon
    tensors = {k: v.detach().to(torch.float32).cpu().contiguous() for k, v in tensors.items()}
    for k, v in tensors.items():
        if not torch.isfinite(v).all():
            raise FixtureError(f"fixture {path.name}: {k} is not finite; lower head_scale in FIXTURES")
    meta = {"format": FORMAT, "version": VERSION, "weights": weights, "observed": str(observed),
            "stages": json.dumps(list(trace)), **extra}
    export.write_safetensors(path, tensors, meta)
    return {k: tuple(v.shape) for k, v in tensors.items()}


def _bound_probe(gen: generators.Generator) -> dict:
    """``bound.probe_in (N, D)``: values inside, at, just outside and far outside every knee; ``probe_out``
    what :func:`training.state.bound` makes of them."""
    f = gen.face
    lo, hi, w = f.lo, f.hi, f.margin
    rows = [lo + (hi - lo) * q for q in (0.0, 0.3, 0.5, 1.0)]
    rows += [hi + w * q for q in (0.01, 0.5, 2.0, 50.0)] + [lo - w * q for q in (0.01, 0.5, 2.0, 50.0)]
    probe = torch.stack(rows)
    out, _ = state.bound(probe, lo, hi, w)
    return {"bound.probe_in": probe, "bound.probe_out": out}


def _semantic_outputs(gen: generators.Generator, stream, states: list, ref: torch.Tensor) -> dict:
    if not gen.cfg.semantic:
        return {}
    return {"input.ref": ref, "output.states": torch.stack(states, 1),
            "output.engaged": stream.engaged.float(), **_bound_probe(gen)}


def _latent_meta(gen: generators.Generator, spec: FixtureSpec) -> dict:
    """Latent models (SPEC 9.7): the rows' keys ``latent_key(seed, 0 / 1)`` (decimal strings) and amplitude."""
    if not gen.cfg.latent:
        return {}
    keys = [str(int(prng.latent_key(spec.seed, r))) for r in range(2)]
    return {"latent_keys": json.dumps(keys), "latent_scale": str(NOISE.latent)}


def _slow_meta(spec: FixtureSpec) -> dict:
    """Slow-layer models (SPEC 9.8): the amplitude ``a`` of the run; keys follow the latent keys."""
    if not spec.slow:
        return {}
    keys = [str(int(prng.latent_key(spec.seed, r))) for r in range(2)]
    return {"slow_scale": str(NOISE.slow), "latent_keys": json.dumps(keys)}


def _activity_meta(gen: generators.Generator, spec: FixtureSpec) -> dict:
    """Activity-envelope models (SPEC 9.9): the amplitude ``a`` of the run; keys follow the latent keys."""
    if not gen.cfg.has_activity:
        return {}
    keys = [str(int(prng.latent_key(spec.seed, r))) for r in range(2)]
    return {"activity_scale": str(NOISE.activity), "latent_keys": json.dumps(keys)}


def _noise_meta(gen: generators.Generator, spec: FixtureSpec) -> dict:
    """The settings of a K = 1 run, without the amplitudes of parts the model lacks (slow layer, activity)."""
    drop = {k for k, has in (("slow", spec.slow), ("activity", gen.cfg.has_activity)) if not has}
    return {k: v for k, v in asdict(NOISE).items() if k not in drop}


def _origin_meta(gen: generators.Generator) -> dict:
    """Mode-origin models (SPEC 9.5): the ``m`` of the run, the model's own (its config key ``mode_origin``;
    the run passes no setting, so a replay with the default gets it)."""
    return {"mode_origin": str(gen.cfg.mode_origin)} if gen.cfg.mode_origin else {}


def _k1(gen: generators.Generator, spec: FixtureSpec, ref: np.ndarray, path: Path, weights: str) -> dict:
    trace: dict = {}
    anim = reference.ReferenceAnimator(gen, ref, NOISE, seed=spec.seed, trace=trace, trace_steps=TRACE_STEPS)
    frames, states = [], []
    for _ in range(N_FRAMES):
        anim.step()
        frames.append(torch.from_numpy(anim.last_pair))
        states.append(anim.stream.shown.clone())
    d = anim.draws
    draws = {"flip": d["flip"], "rescale": float(d["rescale"]), "offset": [float(v) for v in d["offset"]],
             "vel": [[float(v) for v in row] for row in d["vel"]]}
    extra = {"seed": str(spec.seed), "noise": json.dumps(_noise_meta(gen, spec)), "draws": json.dumps(draws),
             "about": "ReferenceAnimator run: row 0 the reference face, row 1 its augmented partner",
             **_latent_meta(gen, spec), **_slow_meta(spec), **_origin_meta(gen), **_activity_meta(gen, spec)}
    return _write_fixture(path, weights, {"frames": anim.frames, "vel0": anim.vel0}, trace, None,
                          torch.stack(frames, 1), 1, extra, _semantic_outputs(gen, anim.stream, states, anim.ref))


def _k3(gen: generators.Generator, spec: FixtureSpec, ref: np.ndarray, path: Path, weights: str) -> dict:
    pair, vel0, _ = reference.make_pair(ref, NOISE, np.random.default_rng(spec.seed))
    rng = np.random.default_rng(spec.seed + 1000)
    obs = [pair]
    for _ in range(2):                                             # two more observed frames: a drift + jitter
        obs.append(obs[-1] + vel0 + rng.normal(0.0, 0.002, pair.shape))
    dev = gen.io_shift.device
    frames_obs = torch.from_numpy(np.stack(obs, 1).astype(np.float32)).to(dev)    # (2,3,136)
    v0 = torch.from_numpy(vel0).to(dev)
    trace: dict = {}
    ref_t = frames_obs[0:1, 0].repeat(2, 1)                        # (2,136): the reference face for both rows
    keys = np.array([prng.latent_key(spec.seed, r) for r in range(2)], np.uint64)
    with torch.no_grad():
        stream, recon = gen.begin(frames_obs, v0, trace, TRACE_STEPS, ref=ref_t, latent_keys=keys)
        frames, states = [], []
        for _ in range(N_FRAMES):
            frames.append(stream.advance())
            states.append(stream.shown.clone())
        frames = torch.stack(frames, 1)
    extra = {"seed": str(spec.seed), "about": "K = 3 teacher forcing on a drifting, jittered copy of the pair",
             **_latent_meta(gen, spec), **_slow_meta(spec), **_activity_meta(gen, spec)}
    return _write_fixture(path, weights, {"frames": frames_obs, "vel0": v0}, trace, recon, frames, 3, extra,
                          _semantic_outputs(gen, stream, states, ref_t))


def _noise_pair(ref: np.ndarray, path: Path) -> dict:
    """``noise-pair.fixture.safetensors``: Python's partner augmentation (SPEC 6) for given draws, so the
    Rust augmentation can be compared with it draw for draw (the RNGs differ by design)."""
    cases = [(s, reference.NoiseSettings(flip_prob=fp, rescale_min=rm, translate=tr, init_vel=iv))
             for s, (fp, rm, tr, iv) in enumerate([(0.5, 0.8, 1.0, 0.01), (1.0, 0.5, 1.0, 0.05),
                                                   (0.0, 1.0, 0.0, 0.0), (1.0, 0.01, 0.3, 1.0),
                                                   (0.5, 0.9, 0.7, 0.02), (1.0, 0.8, 1.0, 0.01)])]
    out = {k: [] for k in ("draws.flip", "draws.rescale", "draws.u", "draws.offset", "draws.vel", "settings",
                           "partner", "vel0")}
    for seed, st in cases:
        rng = np.random.default_rng(100 + seed)
        frames, vel0, d = reference.make_pair(ref, st, rng)
        rng = np.random.default_rng(100 + seed)                    # replay to recover the translation uniforms
        rng.random(); rng.uniform(st.rescale_min, 1.0)
        u = rng.random(2)
        out["draws.flip"].append(float(d["flip"]))
        out["draws.rescale"].append(d["rescale"])
        out["draws.u"].append(u)
        out["draws.offset"].append(d["offset"])
        out["draws.vel"].append(d["vel"])
        out["settings"].append([st.flip_prob, st.rescale_min, st.translate, st.init_vel])
        out["partner"].append(frames[1])
        out["vel0"].append(vel0)
    tensors = {"ref": torch.from_numpy(ref.astype(np.float32)),
               **{k: torch.from_numpy(np.asarray(v, dtype=np.float32)) for k, v in out.items()}}
    meta = {"format": FORMAT, "version": VERSION, "about": "training.models.make_pair: for case i, settings[i] "
            "(flip_prob, rescale_min, translate, init_vel) and the draws flip (1/0), rescale factor, translation "
            "uniforms u in [0,1)^2 (offset = -translate*room_lo + u*translate*(room_lo+room_hi)), the offset "
            "and vel (row, xy) give partner (136) and vel0 (2,136)"}
    export.write_safetensors(path, tensors, meta)
    return {k: tuple(v.shape) for k, v in tensors.items()}


def _face_norm(ref: np.ndarray, path: Path) -> dict:
    """``face-norm.fixture.safetensors``: SPEC 2 normalisation of faces in pixel coordinates."""
    rng = np.random.default_rng(7)
    pix = []
    for scale, cx, cy, rot in [(400.0, 320.0, 240.0, 0.0), (37.5, 12.0, -5.0, 0.3), (1.0, 0.0, 0.0, -0.2),
                               (2000.0, 1e4, 5e3, 0.05)]:
        p = ref.reshape(68, 2).astype(np.float64) - 0.5
        c, s_ = np.cos(rot), np.sin(rot)
        p = p @ np.array([[c, s_], [-s_, c]]) * scale + [cx, cy] + rng.normal(0, 0.002 * scale, p.shape)
        pix.append(p)
    pix = np.stack(pix)
    norm, mapping = [], []
    for p in pix:
        prm = data.fit_norm(p)
        norm.append(data.normalise(p, prm).reshape(-1))
        mapping.append([prm.cx, prm.cy, prm.scale])
    tensors = {"pixels": torch.from_numpy(pix.astype(np.float32)),
               "normalised": torch.from_numpy(np.asarray(norm, np.float32)),
               "mapping": torch.from_numpy(np.asarray(mapping, np.float32))}
    meta = {"format": FORMAT, "version": VERSION, "about": "training.data.fit_norm / normalise (SPEC 2, "
            "face_size 0.45): pixels (N,68,2) -> normalised (N,136), mapping (cx, cy, scale)"}
    export.write_safetensors(path, tensors, meta)
    return {k: tuple(v.shape) for k, v in tensors.items()}


def write_all(out: Path, data_dir: Path | None = None, quiet: bool = False, device="cpu") -> list[str]:
    """Write every fixture (and README.md) into ``out``; returns the file names written. ``device``: where
    the read-back generators run (the committed fixtures are CPU runs; another device differs by rounding)."""
    out.mkdir(parents=True, exist_ok=True)
    ref = reference_face(out, data_dir)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    written, table = [REFERENCE], []
    try:
        for spec in FIXTURES:
            weights = f"{spec.name}.safetensors"
            gen = _build(spec, out / weights).to(device)
            written.append(weights)
            cases = [(f"{spec.name}.fixture.safetensors", _k1)]
            if spec.k3:
                cases.append((f"{spec.name}-k3.fixture.safetensors", _k3))
            for fname, fn in cases:
                shapes = fn(gen, spec, ref, out / fname, weights)
                written.append(fname)
                table.append((spec, fname, shapes))
                if not quiet:
                    print(f"wrote {fname}", file=sys.stderr)
        for fname, fn in (("noise-pair.fixture.safetensors", _noise_pair),
                          ("face-norm.fixture.safetensors", _face_norm)):
            fn(ref, out / fname)
            written.append(fname)
    finally:
        torch.set_num_threads(threads)
    (out / "README.md").write_text(_readme(table, out))
    written.append("README.md")
    return written


def _readme(table, out: Path) -> str:
    lines = [
        "# Parity fixtures (generated: do not edit)",
        "",
        "Written by `python -m training.fixtures` (check: `--check`); formats in `docs/SPEC.md` sections 7-8.",
        "Each `<name>.safetensors` is a tiny randomly initialised generator (`headmotion-weights` v1); each",
        "`*.fixture.safetensors` (`headmotion-fixture` v1) holds its inputs, the activations of steps 0 and 1",
        "and the 120 free-running frames. The K = 1 fixtures are `training.models.ReferenceAnimator` runs:",
        "row 0 is the reference face (`reference_face.json`), row 1 its augmented partner; the draws are in",
        "the `draws` metadata and already applied in `input.frames` / `input.vel0`.",
        "",
        "Stage conventions: `step{t}.x` is the step input `[P_t, V_t]`; `head` the raw head output",
        "(velocity or delta), `velocity` = `V_{t+1}`, `pos` = `P_{t+1}`. RNN: `step0.h0/c0/pool0` from the",
        "init MLP, `pool` the pool fed to step t, `h`/`c` the new LSTM state, `out_ln*` are LayerNorm",
        "outputs before the LeakyReLU. Transformer: `block{l}.*` values of the new token; `ff1` and",
        "`head_ln` before the LeakyReLU. The `-k3` files (K = 3 teacher forcing) add `output.recon`",
        "(2, 2, 136), the one-step predictions of observed frames 1 and 2; their steps 0 and 1 are teacher forced.",
        "",
        "Semantic fixtures (`*-semantic*`, `headmotion-weights` v2, docs/SPEC.md section 9, the committed",
        "`assets/state/face_model.safetensors`): `input.ref` (both rows' reference face), `encode.*` (reference",
        "pose, state and state velocity at the start, identity), per traced step `state` (after the bound),",
        "`state_vel`, `engaged` (1/0 per row), `pos` (decoded); `x`/`head`/`velocity` are in state",
        "coordinates; `output.states` (2, 120, D), `output.engaged` (steps with the bound engaged, per row),",
        "`bound.probe_in/out` (the bound on values inside, near and far outside the knees).",
        "Latent fixtures (`*-latent*`, SPEC 9.7): `step{t}.latent` is the latent appended to the step input;",
        "the rows' keys are the `latent_keys` metadata (`latent_key(seed, row)`), their amplitude `latent_scale`.",
        "Slow-layer fixtures (`*-slow*`, SPEC 9.8: `slow.*` tensors, config `slow_hold` / `slow_gain`): per traced",
        "step `slow` (the offset o_{t+1}) and `shown` (the bounded sum the frame shows; `state` is the token's own",
        "state), `output.states` are the shown states; the amplitude is the `slow_scale` metadata, the keys the",
        "`latent_keys` metadata.",
        "Mode-origin fixtures (`*-origin*`, SPEC 9.5, issue 27 item 5): the weights carry m as their config key",
        "`mode_origin` and the run passes no setting (the model's own), recorded as the `mode_origin` metadata;",
        "per traced step `state` is the token (measured from the origin `[0, m a_0]`) and `shown` the bounded",
        "state the frame shows, `encode.state0` and `output.states` are absolute.",
        "Activity fixtures (`*-activity*`, SPEC 9.9: config `activity_between` / `activity_within` / `activity_tau`):",
        "per traced step `activity` (2, 1), the gain e_{t+1} of each row, and `head` with the gain applied; the",
        "amplitude is the `activity_scale` metadata, the keys the `latent_keys` metadata.",
        "`noise-pair.fixture.safetensors`: Python's partner augmentation for given draws;",
        "`face-norm.fixture.safetensors`: SPEC 2 normalisation of faces in pixels (see their `about`).",
        "",
        "| fixture | weights | kind | config | dtype | K |",
        "|---|---|---|---|---|---|",
    ]
    for spec, fname, shapes in table:
        ov = dict(spec.overrides, **({"state": "semantic", "modes": state.DEFAULT_MODES} if spec.semantic else {}))
        cfg = model_config.GenConfig.preset(spec.kind, "tiny", **ov)
        k = shapes["input.frames"][1]
        lines.append(f"| `{fname}` | `{spec.name}.safetensors` | {spec.kind} {cfg.variant} | "
                     f"`{json.dumps(cfg.to_meta())}` | {spec.dtype} | {k} |")
    seen = set()
    for spec, fname, shapes in table:
        if spec.kind in seen:
            continue
        seen.add(spec.kind)
        lines += ["", f"## Tensors of `{fname}` ({spec.kind})", "", "| tensor | shape |", "|---|---|"]
        lines += [f"| `{k}` | {list(v)} |" for k, v in shapes.items()]
    return "\n".join(lines) + "\n"


def _close(a: Path, b: Path, tol: float = 1e-5) -> str | None:
    """None when the two safetensors files hold the same names, shapes, metadata and values within tol."""
    from safetensors import safe_open

    try:
        with safe_open(str(a), framework="pt") as fa, safe_open(str(b), framework="pt") as fb:
            if (fa.metadata() or {}) != (fb.metadata() or {}):
                return "metadata differs"
            if set(fa.keys()) != set(fb.keys()):
                return "tensor names differ"
            for k in fa.keys():
                ta, tb = fa.get_tensor(k).float(), fb.get_tensor(k).float()
                if ta.shape != tb.shape:
                    return f"{k} shape differs"
                diff = float((ta - tb).abs().max()) if ta.numel() else 0.0
                if not diff <= tol:
                    return f"{k} differs by {diff:.3g}"
    except Exception as e:
        return f"cannot compare ({e})"
    return None


def check(out: Path, data_dir: Path | None = None, device="cpu") -> list[str]:
    """Regenerate into a temp folder and compare with ``out``; returns problems (empty: current)."""
    problems, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if (out / REFERENCE).is_file():
            (tmp / REFERENCE).write_bytes((out / REFERENCE).read_bytes())
        names = write_all(tmp, data_dir, quiet=True, device=device)
        for name in names:
            have, want = out / name, tmp / name
            if not have.is_file():
                problems.append(f"{name} is missing")
            elif not filecmp.cmp(have, want, shallow=False):
                why = _close(have, want) if name.endswith(".safetensors") else "content differs"
                if why is None:
                    notes.append(f"{name} differs only by float rounding")
                else:
                    problems.append(f"{name}: {why}")
    for n in notes:
        print(f"note: {n} (fine on another CPU; regenerate to get exact bytes)", file=sys.stderr)
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Write (or check) the Rust parity fixtures, deterministically.")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="fixture folder (default tests/fixtures)")
    ap.add_argument("--check", action="store_true",
                    help="regenerate into a temp folder and compare with --out instead of writing")
    ap.add_argument("--data", type=Path, default=None,
                    help="shared data folder, only used to make reference_face.json when it is missing")
    ap.add_argument("--device", choices=("auto", "cpu", "cuda"), default="cpu",
                    help="where the generators run (default cpu: the Rust parity reference; a GPU run differs "
                         "by float rounding, which --check tolerates up to 1e-5)")
    args = ap.parse_args(argv)
    try:
        device = devices.resolve(args.device)
        if args.check:
            problems = check(args.out, args.data, device)
            if problems:
                print("fixtures are NOT current:\n  " + "\n  ".join(problems) +
                      "\nregenerate with `python -m training.fixtures` and commit tests/fixtures/", file=sys.stderr)
                return 1
            print(f"fixtures in {args.out} are current")
            return 0
        names = write_all(args.out, args.data, device=device)
    except (FixtureError, export.ExportError, model_config.ModelConfigError, devices.DeviceError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    total = sum((args.out / n).stat().st_size for n in names)
    print(f"wrote {len(names)} files to {args.out} ({total / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
