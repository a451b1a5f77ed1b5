"""Side-by-side benchmark of one generated frame: the headmotion crate vs PyTorch eager, ONNX Runtime
and candle, all on the SAME weights file, one thread, same batch (issue 9).

Run from the repository root (about 5-10 minutes; the first run also builds candle, which takes many
minutes on a small machine)::

    .venv/bin/python bench/compare.py --out reports/bench            # everything
    .venv/bin/python bench/compare.py --quick                        # smoke run (shipped sizes, 1 and 8)

What it does, in order:

1. exports seeded random-init generators with :func:`training.export.save` for both kinds at the paper
   sizes and the shipped size (``training.models.PRESETS["..."]["paper"]`` and ``["cpu"]``) into
   ``--cache`` (not committed), as f16 files by default like the shipped models (``--dtype f32`` for
   f32 files); every runtime reads these files: the crate keeps f16 weights in half precision in
   memory (widened exactly in registers), PyTorch, ONNX Runtime and candle widen them to f32 at load;
2. writes one start file per model (``start.frames (R,136)``, ``start.vel0 (R,136)``, the rows of the
   largest crowd, and ``torch.pos (S,2,136)``: PyTorch's first ``S`` free-running frames of pair 0) so
   that the Rust side can check it computes the same motion before it is timed; for the shipped v2
   files also ``CHECK_CHAIN`` steps of PyTorch's ``Stream.advance`` on 2 keyed rows (``step.*``,
   :func:`semantic_check`: the start state, every step's draws, the results), which candle repeats
   from the same state with the same draws (its own noise would not be the crate's or PyTorch's);
3. PyTorch eager (``Stream.advance`` under ``torch.inference_mode``, ``torch.set_num_threads(1)``;
   this and step 4 are ``bench/python_runtimes.py``);
4. ONNX Runtime: one generator step exported with ``torch.onnx.export`` (inputs: the token
   ``x (R,272)``, ``partner (R,)`` and the state, RNN ``h, c, pool (R,H)``, Transformer ``sk{l}, sv{l},
   ck{l}, cv{l} (R,NH,W,hd)`` full windows; outputs: the next token ``[P+V', V']`` and the new state),
   run on ``CPUExecutionProvider`` with ``intra_op_num_threads=1`` through IOBinding (two bound buffer
   sets swapped every step, so no copies in Python), and with 2 threads for one pair as a note; the
   ORT outputs are checked against PyTorch on the same inputs; the v2 files' step is the whole semantic
   step of ``bench/semantic_step.py`` (activity gain, slow offset, bound, decode; the step's draws as
   inputs) plus the slow layer's knot graph, run before the step on every ``slow_hold``-th frame, and
   the check chains ``CHECK_CHAIN`` steps against ``Stream.advance``;
5. the crate and candle in ``bench/candle`` (a separate Cargo workspace, so the root ``cargo test``
   never builds candle): ``headmotion::Generator::step`` and a candle port of the same graphs, with a
   counting allocator (allocations per step, state bytes per character), the Transformer frame cost
   at frames 100, 1,000, 10,000 and the crate's sgemm peak;
6. the crate's own bench ``cargo bench -p headmotion --bench step`` (``--json <out>/generator.json``),
   whose numbers are quoted next to ours;
7. writes ``<out>/compare.json`` and ``<out>/compare.md`` and prints the table with ratios and targets.

Conventions: a *character* is one pair = 2 rows (the crate's ``Crowd`` steps a character as a pair of
rows, partners ``2i, 2i+1``); "1 pair" is ``R = 2`` rows, 64 characters ``R = 128``, 256 characters
``R = 512``. Times are medians of per-step thread CPU time (robust to other processes on a shared
machine; wall time is recorded beside it) after warm-up; the Transformer is timed in its steady state
(full KV windows). Ratios are ``runtime time / crate time`` (above 1: the crate is faster).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

from training import export, models  # noqa: E402

import semantic_step  # noqa: E402  (bench/ is this script's folder, first on sys.path)
from python_runtimes import (  # noqa: E402
    CHECK_CHAIN, export_onnx, keyed_stream, start_inputs, time_ort, time_torch)

#: Our preset names -> ``training.models.PRESETS`` keys ("shipped" is the size the shipped models are
#: trained at, ``--preset cpu`` of ``training.train``).
PRESET_KEYS = {"paper": "paper", "shipped": "cpu", "v2": None}
#: ``v2``: the shipped weights files themselves (semantic state, latent noise, slow layer, activity envelope;
#: assets/models), timed in the crate, PyTorch, ONNX Runtime (``semantic_step.SemanticStep`` and
#: ``SlowKnot``) and candle (``net::Semantic`` in bench/candle).
V2_RUNTIMES = ("crate", "torch", "onnxruntime", "candle")
KIND_SHORT = {"suhmo-rnn": "rnn", "suhmo-transformer": "transformer"}
RUNTIMES = ("crate", "torch", "onnxruntime", "candle")
#: The crate's Transformer rows with a smaller KV cache (``Model::with_kv_storage``), beside ``crate``.
KV_VARIANTS = ("crate-f16kv", "crate-i8kv")
CHECK_STEPS = 8                 # free-running frames compared across runtimes before timing
RUST_MANIFEST = ROOT / "bench" / "candle" / "Cargo.toml"
RUST_TARGET = ROOT / "bench" / "candle" / "target"
RUST_BIN_NAME = "headmotion-bench-rust"


class BenchError(RuntimeError):
    """A benchmark step that cannot run; the message names the fix."""


@dataclass
class BenchConfig:
    """What to run. Defaults are the full benchmark of issue 9."""

    out: Path = ROOT / "reports" / "bench"
    cache: Path = ROOT / "target" / "headmotion-bench"
    kinds: tuple[str, ...] = models.KINDS
    presets: tuple[str, ...] = ("shipped", "paper")
    characters: tuple[int, ...] = (1, 64, 256)
    seconds: float = 1.0            # timing budget per case and runtime (after warm-up)
    min_steps: int = 5
    max_steps: int = 20000
    seed: int = 0
    runtimes: tuple[str, ...] = RUNTIMES
    crate_bench: bool = True        # also run `cargo bench -p headmotion`
    crate_bench_args: tuple[str, ...] = ()
    late_frames: tuple[int, ...] = (100, 1000, 10000)
    ort_two_threads: bool = True
    dtype: str = "f16"              # weights file dtype (the shipped models are f16)
    kernels: str = "auto"           # the crate's kernel path (HEADMOTION_KERNELS); the peers choose their own
    rounds: int = 1                 # every runtime timed once per round; a case reports its median round

    def __post_init__(self):
        bad = [k for k in self.kinds if k not in models.KINDS]
        if bad:
            raise BenchError(f"unknown kind {bad[0]!r}: use {', '.join(models.KINDS)}")
        bad = [p for p in self.presets if p not in PRESET_KEYS]
        if bad:
            raise BenchError(f"unknown preset {bad[0]!r}: use {', '.join(PRESET_KEYS)}")
        if self.kernels not in ("auto", "avx512", "avx2", "portable"):
            raise BenchError(f"unknown kernel path {self.kernels!r}: use auto, avx512, avx2 or portable")
        if self.dtype not in ("f16", "f32"):
            raise BenchError(f"unknown dtype {self.dtype!r}: use f16 or f32")
        bad = [r for r in self.runtimes if r not in RUNTIMES]
        if bad:
            raise BenchError(f"unknown runtime {bad[0]!r}: use {', '.join(RUNTIMES)}")
        if not 1 <= self.rounds <= 25:
            raise BenchError(f"--rounds must be in 1..25, got {self.rounds}")
        if not self.characters or any(c < 1 or c > 4096 for c in self.characters):
            raise BenchError(f"characters must be 1..4096 each, got {self.characters}")
        if not 0.01 <= self.seconds <= 60:
            raise BenchError(f"--seconds must be in 0.01..60, got {self.seconds}")


@dataclass
class ModelCase:
    """One exported model: kind, preset name, sizes, file paths."""

    kind: str
    preset: str
    sizes: dict
    weights: Path
    start: Path
    onnx: Path
    params: int = 0
    macs_per_row: int = 0
    window: int = 0                 # Transformer context W (0 for the RNN)

    @property
    def name(self) -> str:
        return f"{KIND_SHORT[self.kind]}-{self.preset}"


# --------------------------------------------------------------------------------------------------
# cost model
# --------------------------------------------------------------------------------------------------
def macs_per_row(kind: str, s: dict) -> int:
    """Multiply-adds per row per generated frame of the step graph (steady state, full window)."""
    if kind == "suhmo-rnn":
        h, m, x = s["hidden"], s["mlp"], models.STEP_IN
        return 4 * h * (x + h) + 4 * h * h + (h + x) * m + m * m + m * models.N_COORDS
    e, f, w, m = s["embed"], s["ff"], s["context"], s["head_hidden"]
    per_layer = 3 * e * e + e * e + 2 * w * e + 3 * e * e + 2 * w * e + 2 * e * f
    return models.STEP_IN * e + s["layers"] * per_layer + e * m + m * models.N_COORDS


# --------------------------------------------------------------------------------------------------
# 1-2. weights and start files
# --------------------------------------------------------------------------------------------------
def prepare_models(cfg: BenchConfig) -> list[ModelCase]:
    """Exports every (kind, preset) model with ``export.save`` and writes its start file."""
    cfg.cache.mkdir(parents=True, exist_ok=True)
    rows = 2 * max(cfg.characters)
    frames, vel0 = start_inputs(rows, cfg.seed)
    out = []
    for kind in cfg.kinds:
        for preset in cfg.presets:
            if preset == "v2":
                out.append(prepare_v2(kind, cfg, frames, vel0))
                continue
            gcfg = models.GenConfig.preset(kind, PRESET_KEYS[preset])
            stem = f"{KIND_SHORT[kind]}-{preset}"
            case = ModelCase(kind, preset, gcfg.sizes(), cfg.cache / f"{stem}.safetensors",
                             cfg.cache / f"{stem}.start.safetensors", cfg.cache / f"{stem}.onnx")
            torch.manual_seed(cfg.seed)
            export.save(models.build_generator(gcfg), case.weights, dtype=cfg.dtype,
                        train_info={"purpose": "bench/compare.py random init", "seed": cfg.seed})
            gen = export.load(case.weights)
            case.params = models.count_params(gen)
            case.macs_per_row = macs_per_row(kind, case.sizes)
            case.window = case.sizes.get("context", 0)
            write_start(gen, case, frames, vel0)
            out.append(case)
    return out


def write_start(gen, case: ModelCase, frames: np.ndarray, vel0: np.ndarray,
                extra: dict[str, np.ndarray] | None = None) -> None:
    """The start file of ``case``: the start rows and PyTorch's first ``CHECK_STEPS`` frames of pair 0,
    plus ``extra`` tensors (the v2 files: :func:`semantic_check`)."""
    from safetensors.numpy import save_file

    with torch.inference_mode():
        s, _ = gen.begin(torch.from_numpy(frames[:2, None]), torch.from_numpy(vel0[:2]))
        pos = torch.stack([s.advance() for _ in range(CHECK_STEPS)]).numpy()    # (S,2,136)
    save_file({"start.frames": frames, "start.vel0": vel0, "torch.pos": np.ascontiguousarray(pos),
               **{k: np.ascontiguousarray(v) for k, v in (extra or {}).items()}}, str(case.start))


def v2_macs(c) -> int:
    """Multiply-adds per row and frame of a shipped (semantic) generator, as the crate counts them."""
    d, tok = c.width, c.step_in
    if c.kind == "suhmo-rnn":
        h, m = c.hidden, c.mlp
        return 4 * h * (tok + 2 * h) + m * (h + tok) + m * m + d * m
    e = c.embed
    return tok * e + c.layers * (8 * e * e + 2 * e * c.ff + 4 * c.context * e) + e * c.head_hidden + c.head_hidden * d


def prepare_v2(kind: str, cfg: BenchConfig, frames: np.ndarray, vel0: np.ndarray) -> ModelCase:
    """The shipped weights file of ``kind`` as a case (no export; its start file as for the others, plus
    PyTorch's semantic steps for candle's check, :func:`semantic_check`)."""
    weights = ROOT / "assets" / "models" / f"{kind}.safetensors"
    if not weights.is_file():
        raise BenchError(f"{weights} not found: the v2 preset times the shipped weights files")
    stem = f"{KIND_SHORT[kind]}-v2"
    gen = export.load(weights)
    case = ModelCase(kind, "v2", {**gen.cfg.sizes(), "state": gen.cfg.state, "modes": gen.cfg.modes,
                                  "latent": gen.cfg.latent}, weights,
                     cfg.cache / f"{stem}.start.safetensors", cfg.cache / f"{stem}.onnx")
    case.params = models.count_params(gen)
    case.macs_per_row = v2_macs(gen.cfg)
    case.window = gen.cfg.context if kind == "suhmo-transformer" else 0
    write_start(gen, case, frames, vel0, semantic_check(case, cfg.seed))
    return case


def semantic_check(case: ModelCase, seed: int) -> dict[str, np.ndarray]:
    """``CHECK_CHAIN`` steps of PyTorch's ``Stream.advance`` on 2 keyed rows
    (:func:`semantic_step.semantic_reference`), for the start file: the inputs at the first step
    (``step.<name>`` of :func:`semantic_step.stream_values`: ``x``, ``partner``, the rows' constants,
    ``origin``, the slow layer's ``z0``, ``knots``, ``t`` (i64), the activity's ``level``, ``u`` (f64),
    the network state, Transformer windows full as timed), the draws of every step stacked (``step.z (K, 2,
    L)``, ``step.act_n (K, 2, 1)`` f64, ``step.slow_n (K, 2, S)``) and the results ``step.x_out (K, 2, 2D)``,
    ``step.pos (K, 2, 136)``."""
    gen, stream = keyed_stream(case, 2, seed)
    r = semantic_step.semantic_reference(gen, stream, CHECK_CHAIN)
    draws = {k: np.stack([d[k] for d in r["draws"]]) for k in r["draws"][0]}
    return {**{f"step.{k}": v for k, v in r["values"].items()}, **{f"step.{k}": v for k, v in draws.items()},
            "step.x_out": r["x_out"], "step.pos": r["pos"]}


# --------------------------------------------------------------------------------------------------
# 5. the crate and candle (bench/candle)
# --------------------------------------------------------------------------------------------------
def nice_prefix() -> list[str]:
    return ["nice", "-n", "10"] if sys.platform.startswith("linux") else []


def build_rust(with_candle: bool) -> Path:
    """``cargo build --release`` of bench/candle (candle takes many minutes the first time); without
    candle, ``--no-default-features`` into ``target/crate-only`` (seconds). Returns the binary."""
    target = RUST_TARGET if with_candle else RUST_TARGET / "crate-only"
    cmd = [*nice_prefix(), "cargo", "build", "--release", "--manifest-path", str(RUST_MANIFEST),
           "--target-dir", str(target), *([] if with_candle else ["--no-default-features"])]
    print(f"building bench/candle: {' '.join(cmd)}" + (" (the first candle build takes many minutes)"
                                                        if with_candle else ""), flush=True)
    r = subprocess.run(cmd, cwd=ROOT)
    binary = target / "release" / RUST_BIN_NAME
    if r.returncode != 0 or not binary.exists():
        raise BenchError(f"`{' '.join(cmd)}` failed (exit {r.returncode}); fix the build or rerun with "
                         "--runtimes crate,torch,onnxruntime (no candle)")
    return binary


def run_rust(binary: Path, case: ModelCase, cfg: BenchConfig, runtimes: list[str]) -> dict:
    """Runs the Rust side for one model; returns its JSON report."""
    cmd = [str(binary), "--weights", str(case.weights), "--start", str(case.start),
           "--chars", ",".join(map(str, cfg.characters)), "--seconds", str(cfg.seconds),
           "--min-steps", str(cfg.min_steps), "--runtimes", ",".join(runtimes),
           "--late-frames", ",".join(map(str, cfg.late_frames))]
    env = {**os.environ, "RAYON_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "HEADMOTION_KERNELS": cfg.kernels}
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise BenchError(f"{binary.name} failed on {case.name} (exit {r.returncode}): {r.stderr.strip()[-800:]}")
    try:
        return json.loads(r.stdout)
    except json.JSONDecodeError as e:
        raise BenchError(f"{binary.name} printed no JSON ({e}): {r.stdout[-300:]}") from e


def run_crate_bench(cfg: BenchConfig) -> dict | None:
    """``cargo bench -p headmotion --features bench --bench step -- --json <out>/generator.json``; its JSON, or None."""
    path = (cfg.out / "generator.json").resolve()      # absolute: cargo runs the bench in the crate's folder
    cmd = [*nice_prefix(), "cargo", "bench", "-p", "headmotion", "--features", "bench", "--bench", "step", "--",
           "--json", str(path),
           *cfg.crate_bench_args]
    print(f"running the crate's own bench: {' '.join(cmd)}", flush=True)
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True,
                       env={**os.environ, "HEADMOTION_KERNELS": cfg.kernels})
    if r.returncode != 0:
        print(f"warning: the crate bench failed (exit {r.returncode}): {r.stderr.strip()[-500:]}", file=sys.stderr)
        return None
    print(r.stdout)
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        print(f"warning: cannot read {path}: {e}", file=sys.stderr)
        return None


# --------------------------------------------------------------------------------------------------
# 6-7. report
# --------------------------------------------------------------------------------------------------
@dataclass
class Results:
    machine: dict
    config: dict
    models: list = field(default_factory=list)
    cases: list = field(default_factory=list)       # {model, kind, preset, characters, rows, runtime, us_cpu, ...}
    checks: list = field(default_factory=list)      # cross-runtime agreement
    crate: dict = field(default_factory=dict)       # per model: allocations, memory, sgemm, late frames
    crate_bench: dict | None = None
    targets: list = field(default_factory=list)
    rounds: list = field(default_factory=list)      # every round's cases (``--rounds``); ``cases`` holds their medians


def case_time(res: Results, model: str, chars: int, runtime: str) -> float | None:
    for c in res.cases:
        if c["model"] == model and c["characters"] == chars and c["runtime"] == runtime:
            return c["us_cpu"]
    return None


def evaluate_targets(res: Results, mcases: list[ModelCase], cfg: BenchConfig) -> None:
    """The issue's targets, each with the measured value and whether it is met."""
    t = res.targets
    for m in mcases:
        crate1 = case_time(res, m.name, 1, "crate")
        if crate1 is None:
            continue
        for runtime, goal, label in (("torch", 10.0, ">= 10x faster than PyTorch eager"),
                                     ("onnxruntime", 1.0, "faster than ONNX Runtime (aim 2x)"),
                                     ("candle", 2.0, ">= 2x faster than candle")):
            other = case_time(res, m.name, 1, runtime)
            if other is not None:
                ratio = other / crate1
                t.append({"model": m.name, "target": f"1 pair: {label}", "goal": goal, "measured": ratio,
                          "unit": "x", "met": ratio >= goal if runtime != "onnxruntime" else ratio > 1.0})
        big = max(cfg.characters)
        cb = case_time(res, m.name, big, "crate")
        peak = best_peak(res)
        if cb is not None and peak:
            gflops = 2.0 * m.macs_per_row * 2 * big / (cb * 1e-6) / 1e9
            t.append({"model": m.name, "target": f"{big} characters: >= 70% of sgemm peak", "goal": 0.7,
                      "measured": gflops / peak, "unit": "fraction", "met": gflops / peak >= 0.7,
                      "gflops": gflops, "peak_gflops": peak})
        if cb is not None and m.preset == "shipped":
            chars = big / (25.0 * cb * 1e-6)
            t.append({"model": m.name, "target": ">= 1,000 characters at 25 fps per core", "goal": 1000.0,
                      "measured": chars, "unit": "characters", "met": chars >= 1000.0})
        # issue 20: ahead of every peer at every crowd size, one thread each (the worst ratio over sizes)
        for runtime in ("torch", "onnxruntime", "candle"):
            rs = [(case_time(res, m.name, ch, runtime), case_time(res, m.name, ch, "crate"), ch)
                  for ch in cfg.characters]
            rs = [(o / c, ch) for o, c, ch in rs if o and c]
            if rs:
                worst, at = min(rs)
                t.append({"model": m.name, "target": f"every crowd size: faster than {runtime} (worst ratio, at "
                          f"{at} characters)", "goal": 1.0, "measured": worst, "unit": "x", "met": worst > 1.0})
        if m.kind == "suhmo-transformer" and m.preset in ("shipped", "v2"):
            for label, us in (("f32 KV cache", cb), *((f"{kv} KV cache", case_time(res, m.name, big, f"crate-{kv}kv"))
                                                     for kv in ("f16", "i8"))):
                if us:
                    chars = big / (25.0 * us * 1e-6)
                    t.append({"model": m.name, "target": f">= 2,000 characters at 25 fps per core ({label}, "
                              f"{big} characters)", "goal": 2000.0, "measured": chars, "unit": "characters",
                              "met": chars >= 2000.0})


def best_peak(res) -> float | None:
    """The sgemm peak every "% of peak" is measured against: the best of all the runs of the crate's
    documented peak kernel (``headmotion::kernels::linear::sgemm_peak_gflops``, itself the best of
    several timings) in this comparison, so no target is met against a peak lower than another run
    measured."""
    peaks = [c.get("sgemm_peak_gflops") for c in res.crate.values()] + [(res.crate_bench or {}).get("sgemm_peak_gflops")]
    peaks = [p for p in peaks if p]
    return max(peaks) if peaks else None


def fmt_us(us: float | None) -> str:
    if us is None:
        return "-"
    return f"{us / 1e3:.2f} ms" if us >= 10_000 else f"{us:.0f} us" if us >= 100 else f"{us:.1f} us"


def markdown(res: Results, mcases: list[ModelCase], cfg: BenchConfig) -> str:
    L = []
    mach = res.machine
    L.append("# Side-by-side generator benchmark (issue 9)\n")
    L.append(f"Command: `.venv/bin/python bench/compare.py {' '.join(res.config.get('argv', []))}`  ")
    L.append(f"Machine: {mach['cpu']}, {mach['cores']} cores (shared), load average at start "
             f"{mach['loadavg_start']}, one thread per runtime; torch {mach['torch']}, onnxruntime "
             f"{mach['onnxruntime']}, candle {mach.get('candle', '-')}.  ")
    info = next(iter(res.crate.values()), {}) if res.crate else {}
    if info.get("kernels"):
        fma = info.get("fma_peak_gflops")
        L.append(f"Crate kernel path: **{info['kernels']}** (`--kernels {cfg.kernels}`, CPU {info.get('cpu', mach['cpu'])}); "
                 f"its sgemm microkernel peak {info.get('sgemm_peak_gflops', 0):.1f} GFLOP/s"
                 + (f", {100 * info['sgemm_peak_gflops'] / fma:.0f}% of the core's register-only FMA loop "
                    f"({fma:.1f} GFLOP/s)" if fma else "")
                 + ". PyTorch, ONNX Runtime and candle run as they are (their own instruction-set choice).  ")
    L.append("Times: median thread CPU time of one generated frame for every row (a character = one pair = "
             "2 rows), steady state; ratio = runtime / crate (above 1: the crate is faster); spread = 90th over "
             "10th percentile of the per-step times, the largest of the runtimes in the row.\n")
    L.append(f"Weights files: {cfg.dtype}. " + ("The crate holds f16 weights in half precision in memory (widened "
             "exactly in registers, so its frames equal f32 storage of the same values); PyTorch, ONNX Runtime "
             "and candle widen them to f32 at load and compute in f32 as well.\n" if cfg.dtype == "f16" else "\n"))
    L.append("## Models (same safetensors file for every runtime)\n")
    L.append("| model | sizes | params | MACs/row/frame | weights MiB (f32) |")
    L.append("|---|---|---:|---:|---:|")
    for m in mcases:
        L.append(f"| {m.name} | {json.dumps(m.sizes)} | {m.params:,} | {m.macs_per_row:,} | "
                 f"{4 * m.params / 2**20:.1f} |")
    if any(m.preset == "v2" for m in mcases):
        L.append("`*-v2` rows: the shipped weights files (semantic state, latent noise, slow layer SPEC 9.8, "
                 "activity envelope SPEC 9.9), timed in the crate, PyTorch eager (`Stream.advance`: the whole "
                 "step, its noise drawn with `torch.randn`), ONNX Runtime (the same step exported, "
                 "`bench/semantic_step.py`: activity gain, slow offset, bound, decode; the slow layer's knot "
                 "advance a second graph run on every `slow_hold`-th frame; the step's draws given as inputs, "
                 "which the crate draws itself) and candle (the same step with candle ops, "
                 "`bench/candle/src/net.rs` `Semantic`, the knot advance inside it; fixed draws). ORT and candle "
                 f"are checked on {CHECK_CHAIN} chained steps of `Stream.advance` from its state with its draws "
                 "(a knot advance included).\n")
    L.append("\n## One frame, 1 thread\n")
    rts = [r for r in RUNTIMES if r in cfg.runtimes]
    for kv in reversed(KV_VARIANTS):
        if any(c["runtime"] == kv for c in res.cases):
            rts.insert(1, kv)
    others = [r for r in rts if r != "crate" and r not in KV_VARIANTS]
    cols = ["model", "characters", *rts, *(f"{r}/crate" for r in others), "crate us/char", "crate GFLOP/s",
            "crate bound", "crate % of limit", "spread p90/p10 (worst runtime)"]
    L.append("| " + " | ".join(cols) + " |")
    L.append("|---|" + "---:|" * (len(cols) - 1))
    for m in mcases:
        for ch in cfg.characters:
            times = {r: case_time(res, m.name, ch, r) for r in rts}
            c = times.get("crate")
            ratios = [f"{times[r] / c:.1f}x" if c and times[r] else "-" for r in others]
            gf = f"{2.0 * m.macs_per_row * 2 * ch / (c * 1e-6) / 1e9:.1f}" if c else "-"
            per = f"{c / ch:.1f}" if c else "-"
            cc = next((x for x in res.cases if x["model"] == m.name and x["characters"] == ch
                       and x["runtime"] == "crate"), {})
            fl = cc.get("fraction_of_limit")
            roof = (f"{cc['bound']} | {100 * fl:.0f}%" if "bound" in cc and fl is not None
                    else f"{cc['bound']} | -" if "bound" in cc else "- | -")
            sp = [x["us_cpu_p90"] / x["us_cpu_p10"] for x in res.cases if x["model"] == m.name
                  and x["characters"] == ch and x["runtime"] in rts and x.get("us_cpu_p10")]
            spread = f"{max(sp):.2f}" if sp else "-"
            L.append(f"| {m.name} | {ch} | " + " | ".join(fmt_us(times[r]) for r in rts) + " | "
                     + " | ".join(ratios) + f" | {per} | {gf} | {roof} | {spread} |")
    if cfg.rounds > 1:
        L += rounds_table(res, mcases, cfg, others)
    gb = [c.get("stream_read_gbps") for c in res.crate.values() if c.get("stream_read_gbps")]
    if gb:
        L.append(f"\nRoofline (crate rows): the bound is whichever limit needs longer for the step: its FLOPs at "
                 f"the sgemm peak ({best_peak(res) or 0:.1f} GFLOP/s) or its streamed per-row state "
                 f"(`Model::stream_bytes_per_row_step`: the Transformer's KV windows, the RNN's h, c and pool; "
                 f"the weights are shared by all rows and stay in cache) at the streaming read bandwidth "
                 f"({max(gb):.1f} GB/s, `headmotion::bench::stream_read_gbps`, best of 5 passes over 256 MiB); "
                 "% of limit = that time over the measured time; `cache`: bandwidth-bound by this count yet "
                 "faster than DRAM allows, so the state was in cache (small crowds) and no fraction applies. "
                 "`crate-f16kv`, `crate-i8kv`: the same weights with `Model::with_kv_storage(KvStorage::F16)` "
                 "(keys and values rounded to halves) and `KvStorage::I8` (bytes, a half scale per slot and head; "
                 "its effect on the motion: `reports/bench/kv_storage.md`).")
    two = [c for c in res.cases if c["runtime"] == "onnxruntime-2t"]
    if two:
        L.append("\nONNX Runtime with 2 intra-op threads (wall time, 1 pair; the crate is single-threaded): "
                 + ", ".join(f"{c['model']} {fmt_us(c['us_wall'])}" for c in two) + ".")
    if res.targets:
        L.append("\n## Targets\n")
        L.append("| model | target | measured | met |")
        L.append("|---|---|---:|:---:|")
        for t in res.targets:
            v = t["measured"]
            s = f"{v:.2f}x" if t["unit"] == "x" else f"{100 * v:.0f}%" if t["unit"] == "fraction" else f"{v:,.0f}"
            if t["unit"] == "fraction":
                s += f" ({t['gflops']:.1f} of {t['peak_gflops']:.1f} GFLOP/s)"
            L.append(f"| {t['model']} | {t['target']} | {s} | {'yes' if t['met'] else '**no**'} |")
    if res.crate:
        L.append("\n## The crate: allocations, memory, long streams\n")
        L.append("| model | allocations/step | state bytes/character | weights bytes (packed) | "
                 "Transformer 1 pair at frames " + ", ".join(f"{f:,}" for f in cfg.late_frames) + " |")
        L.append("|---|---:|---:|---:|---|")
        for name, c in res.crate.items():
            late = c.get("late_frames_us") or {}
            lt = ", ".join(f"{fmt_us(late[str(f)])}" for f in cfg.late_frames if str(f) in late) or "-"
            L.append(f"| {name} | {c.get('allocations_per_step', '-')} | {c.get('state_bytes_per_character', 0):,.0f} | "
                     f"{c.get('model_bytes', 0):,} | {lt} |")
        cand = {n: c.get("candle_allocations_per_step") for n, c in res.crate.items() if c.get("candle_allocations_per_step")}
        if cand:
            L.append("\ncandle allocations per step (1 pair): " + ", ".join(f"{n} {v:.0f}" for n, v in cand.items()) + ".")
    L += parts_table(res)
    if res.checks:
        L.append("\n## Same motion (checked before timing)\n")
        L.append("| model | runtime | max abs diff vs PyTorch |")
        L.append("|---|---|---:|")
        for c in res.checks:
            # ORT's and candle's checks get PyTorch's draws; the crate's free-running frames draw their own
            v2 = c["model"].endswith("-v2") and not c.get("same_inputs")
            na = "n/a: the noise (latent, activity, slow knots) is drawn independently (the parity fixtures replay it)"
            L.append(f"| {c['model']} | {c['runtime']} ({c['what']}) | "
                     + (f"{na} |" if v2 else f"{c['max_abs_diff']:.2e} |"))
    cb = res.crate_bench
    if cb:
        L.append("\n## The crate's own bench (`cargo bench -p headmotion`, random weights, Rust presets)\n")
        peak = best_peak(res) or cb.get("sgemm_peak_gflops", 0)
        L.append(f"sgemm peak {peak:.1f} GFLOP/s (1 thread; the best of every run of the peak kernel in this "
                 f"comparison, this bench process measured {cb.get('sgemm_peak_gflops', 0):.1f}), avx512 {cb.get('avx512')}.\n")
        L.append("| kind | preset | weights in memory | characters | step ms | GFLOP/s | % peak | characters at 25 fps |")
        L.append("|---|---|---|---:|---:|---:|---:|---:|")
        for c in cb.get("cases", []):
            L.append(f"| {c['kind']} | {c['preset']} | {c.get('weights', 'f32')} | {c['characters']} | {c['step_ms_median']:.3f} | "
                     f"{c['gflops']:.1f} | {100 * c['gflops'] / peak:.0f}% | {c['characters_per_core_at_25fps']:,.0f} |")
        for f in cb.get("transformer_flat", []):
            L.append(f"\nTransformer {f['preset']} (context {f['context']}), one pair: frame 100 "
                     f"{f['frame_100_ms']:.3f} ms, frame {f['late_frame']:,} {f['late_frame_ms']:.3f} ms.")
    return "\n".join(L) + "\n"


def rounds_table(res: Results, mcases: list[ModelCase], cfg: BenchConfig, others: list[str]) -> list[str]:
    """Every round's ratio runtime / crate (the rounds pair up by number), and the worst of them."""
    def round_us(model, ch, rt):
        return {c["round"]: c["us_cpu"] for c in res.rounds
                if c["model"] == model and c["characters"] == ch and c["runtime"] == rt}

    L = [f"\nThe times above are each case's median of {cfg.rounds} rounds (every runtime timed once per round, "
         "the rounds one after the other, every second round with the Python runtimes first). The ratio in every round:\n",
         "| model | characters | " + " | ".join(f"{r}/crate per round" for r in others)
         + " | worst ratio |", "|---|---:|" + "---|" * len(others) + "---:|"]
    for m in mcases:
        for ch in cfg.characters:
            crate = round_us(m.name, ch, "crate")
            cells, worst = [], math.inf
            for r in others:
                peer = round_us(m.name, ch, r)
                rs = [peer[k] / crate[k] for k in sorted(crate) if k in peer and crate[k]]
                worst = min([worst, *rs])
                cells.append(" / ".join(f"{x:.2f}" for x in rs) or "-")
            L.append(f"| {m.name} | {ch} | " + " | ".join(cells) + f" | {worst:.2f}x |")
    return L


def parts_table(res: Results) -> list[str]:
    """The crate's slow layer (SPEC 9.8) and activity envelope (SPEC 9.9), each timed alone beside the crate
    step they belong to (``bench/candle`` ``slow_alone_us``, ``activity_alone_us``), as markdown lines; none
    when no crate row has them."""
    rows = [c for c in res.cases if c["runtime"] == "crate"
            and (c.get("slow_us_per_character") is not None or c.get("activity_us_per_character") is not None)]
    if not rows:
        return []
    L = ["\n## The crate's slow layer and activity envelope alone\n",
         "Each timed alone for the crowd's rows (CPU time over blocks of 64 frames: the slow layer's offset every "
         "frame and its knot every `slow_hold` frames, the activity's AR(1) and gain every frame), per "
         "character-step, and as a share of the crate's step (median) beside it.\n",
         "| model | characters | crate step us/char | slow layer us/char | share | activity us/char | share |",
         "|---|---:|---:|---:|---:|---:|---:|"]
    for c in rows:
        step = c["us_cpu"] / c["characters"]
        cells = []
        for key in ("slow_us_per_character", "activity_us_per_character"):
            v = c.get(key)
            cells += [f"{v:.3f}", f"{100 * v / step:.1f}%"] if v is not None else ["-", "-"]
        L.append(f"| {c['model']} | {c['characters']} | {step:.2f} | " + " | ".join(cells) + " |")
    return L


def machine_info() -> dict:
    import onnxruntime

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    return {"cpu": cpu, "cores": os.cpu_count(), "loadavg_start": round(load, 2), "torch": torch.__version__,
            "onnxruntime": onnxruntime.__version__, "python": platform.python_version(), "threads": 1}


def time_model(res: Results, m: ModelCase, cfg: BenchConfig, binary, rust_rts: list[str], rnd: int) -> None:
    """One round of model ``m``: every runtime timed once at every crowd size, into ``res.rounds`` (round
    ``rnd``; every second round runs the Python runtimes first, so a drift of the machine's speed does not always
    favour the same runtime). The cross-runtime checks and the crate's own figures come from round 0."""
    base = {"model": m.name, "kind": m.kind, "preset": m.preset, "round": rnd}
    rrts = [r for r in rust_rts if m.preset != "v2" or r in V2_RUNTIMES]
    first = rnd == 0

    def rust():
        if not rrts:
            return
        print(f"[{m.name}] round {rnd + 1}/{cfg.rounds} rust: {', '.join(rrts)}", flush=True)
        rep = run_rust(binary, m, cfg, rrts)
        res.machine.setdefault("candle", rep.get("candle_version"))
        for c in rep["cases"]:
            res.rounds.append({**base, **c, "rows": 2 * c["characters"]})
        if first:
            for ch in rep.get("checks", []):
                res.checks.append({"model": m.name, **ch})
            res.crate[m.name] = rep.get("crate", {})
        else:                          # the ceilings are the best any round reached (a round can hit a slow spell)
            info = res.crate.setdefault(m.name, {})
            for key in CEILINGS:
                new = rep.get("crate", {}).get(key)
                if new is not None:
                    info[key] = max(info.get(key) or 0.0, new)

    def python():
        if "torch" in cfg.runtimes:
            for ch in tqdm(cfg.characters, desc=f"[{m.name}] round {rnd + 1} torch", leave=False):
                res.rounds.append({**base, "runtime": "torch", "characters": ch, "rows": 2 * ch,
                                   **time_torch(m, ch, cfg)})
        if "onnxruntime" in cfg.runtimes:
            export_onnx(m)
            for ch in tqdm(cfg.characters, desc=f"[{m.name}] round {rnd + 1} onnxruntime", leave=False):
                r = time_ort(m, ch, cfg, check=first and ch == min(cfg.characters))
                res.rounds.append({**base, "runtime": "onnxruntime", "characters": ch, "rows": 2 * ch, **r})
                if "max_abs_diff_vs_torch" in r:
                    what = (f"{CHECK_CHAIN} steps, same start and draws" if m.preset == "v2"
                            else "one step, same inputs")
                    res.checks.append({"model": m.name, "runtime": "onnxruntime", "what": what, "same_inputs": True,
                                       "max_abs_diff": r["max_abs_diff_vs_torch"]})
            if cfg.ort_two_threads and first:
                ch = min(cfg.characters)
                res.rounds.append({**base, "runtime": "onnxruntime-2t", "characters": ch, "rows": 2 * ch,
                                   **time_ort(m, ch, cfg, threads=2, check=False)})

    for part in ((rust, python) if rnd % 2 == 0 else (python, rust)):
        part()


#: the crate's measured ceilings (``bench/candle`` per call): the GEMM microkernel's peak, the register-only FMA loop
#: and the streaming read bandwidth; with ``--rounds`` each is the best of every round's measurement
CEILINGS = ("sgemm_peak_gflops", "fma_peak_gflops", "stream_read_gbps")


def median_rounds(rounds: list[dict]) -> list[dict]:
    """One case per (model, runtime, characters): the round with the median ``us_cpu`` (the lower middle one
    of an even count), with every round's ``us_cpu`` in ``rounds_us_cpu``."""
    groups: dict[tuple, list[dict]] = {}
    for c in rounds:
        groups.setdefault((c["model"], c["runtime"], c["characters"]), []).append(c)
    out = []
    for cs in groups.values():
        ranked = sorted(cs, key=lambda c: c["us_cpu"])
        mid = ranked[(len(ranked) - 1) // 2]
        out.append({**mid, "rounds_us_cpu": [c["us_cpu"] for c in cs]})
    return out


def run(cfg: BenchConfig, argv: list[str]) -> Results:
    torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    res = Results(machine=machine_info(), config={**{k: (str(v) if isinstance(v, Path) else v)
                                                       for k, v in asdict(cfg).items()}, "argv": argv})
    rust_rts = [r for r in ("crate", "candle") if r in cfg.runtimes]
    binary = build_rust("candle" in rust_rts) if rust_rts else None
    print("exporting weights and start files...", flush=True)
    mcases = prepare_models(cfg)
    res.models = [{"name": m.name, "kind": m.kind, "preset": m.preset, "sizes": m.sizes, "params": m.params,
                   "macs_per_row": m.macs_per_row, "weights": str(m.weights)} for m in mcases]
    for m in mcases:
        for rnd in range(cfg.rounds):
            time_model(res, m, cfg, binary, rust_rts, rnd)
        res.cases = median_rounds(res.rounds)
        print(summary_lines(res, m, cfg), flush=True)
        write_report(res, mcases[:mcases.index(m) + 1], cfg)          # partial results survive a stop
    if cfg.crate_bench:
        res.crate_bench = run_crate_bench(cfg)
    write_report(res, mcases, cfg)
    return res


def write_report(res: Results, mcases: list[ModelCase], cfg: BenchConfig) -> None:
    """(Re)evaluates the targets and writes ``compare.json`` and ``compare.md``."""
    res.targets = []
    evaluate_targets(res, mcases, cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    (cfg.out / "compare.json").write_text(json.dumps(asdict(res), indent=1, default=str) + "\n")
    (cfg.out / "compare.md").write_text(markdown(res, mcases, cfg))


def summary_lines(res: Results, m: ModelCase, cfg: BenchConfig) -> str:
    rts = [r for r in RUNTIMES if r in cfg.runtimes]
    lines = []
    for ch in cfg.characters:
        t = {r: case_time(res, m.name, ch, r) for r in rts}
        c = t.get("crate")
        parts = [f"{r} {fmt_us(v)}" + (f" ({v / c:.1f}x)" if c and v and r != "crate" else "") for r, v in t.items()]
        lines.append(f"  {m.name:<18} {ch:>4} chars: " + ", ".join(parts))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description="Side-by-side benchmark of one generated frame: the headmotion "
                                             "crate, PyTorch eager, ONNX Runtime and candle on the same weights.")
    ap.add_argument("--out", type=Path, default=BenchConfig.out,
                    help="folder for compare.json, compare.md and the crate bench's generator.json (default: %(default)s)")
    ap.add_argument("--cache", type=Path, default=BenchConfig.cache,
                    help="folder for the exported weights, start files and ONNX graphs (default: %(default)s)")
    ap.add_argument("--kinds", default="rnn,transformer", help="comma list of rnn, transformer (default: %(default)s)")
    ap.add_argument("--presets", default="shipped,paper", help="comma list of shipped, paper, v2 (the shipped "
                    "weights files) (default: %(default)s)")
    ap.add_argument("--chars", default="1,64,256", help="crowd sizes in characters (pairs) (default: %(default)s)")
    ap.add_argument("--seconds", type=float, default=1.0, help="timing budget per case and runtime, seconds (default: %(default)s)")
    ap.add_argument("--runtimes", default=",".join(RUNTIMES), help="comma list of runtimes (default: %(default)s)")
    ap.add_argument("--no-crate-bench", action="store_true", help="skip `cargo bench -p headmotion`")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: shipped sizes, 1 and 8 characters, 0.2 s per case, crate bench --quick")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random weights and start frames (default: %(default)s)")
    ap.add_argument("--kernels", default="auto", choices=("auto", "avx512", "avx2", "portable"),
                    help="the crate's kernel path (HEADMOTION_KERNELS; an AVX-512 machine can time avx2); the other "
                         "runtimes keep their own instruction-set choice (default: %(default)s)")
    ap.add_argument("--dtype", default="f16", choices=("f16", "f32"),
                    help="dtype of the weights files every runtime reads (default: %(default)s, as the shipped "
                         "models; the crate keeps f16 weights half in memory, the others widen them to f32)")
    ap.add_argument("--rounds", type=int, default=1,
                    help="time every runtime this many times, in alternating order, and report each case's median "
                         "round (a shared machine's speed drifts over minutes; default: %(default)s)")
    args = ap.parse_args(argv)
    kinds = {"rnn": "suhmo-rnn", "transformer": "suhmo-transformer", **{k: k for k in models.KINDS}}
    try:
        ks = tuple(kinds[k.strip()] for k in args.kinds.split(",") if k.strip())
    except KeyError as e:
        print(f"error: unknown kind {e}: use rnn, transformer", file=sys.stderr)
        return 2
    try:
        chars = tuple(int(c) for c in args.chars.split(",") if c.strip())
    except ValueError:
        print(f"error: --chars {args.chars!r} is not a comma list of integers (e.g. 1,64,256)", file=sys.stderr)
        return 2
    try:
        cfg = BenchConfig(out=args.out, cache=args.cache, kinds=ks,
                          presets=tuple(p.strip() for p in args.presets.split(",") if p.strip()),
                          characters=chars, seconds=args.seconds, seed=args.seed,
                          runtimes=tuple(r.strip() for r in args.runtimes.split(",") if r.strip()),
                          crate_bench=not args.no_crate_bench, dtype=args.dtype, kernels=args.kernels,
                          rounds=args.rounds)
        if args.quick:
            cfg = BenchConfig(**{**asdict(cfg), "presets": ("shipped",), "characters": (1, 8), "seconds": 0.2,
                                 "crate_bench_args": ("--quick",), "late_frames": (100, 1000)})
        res = run(cfg, argv)
    except BenchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print((cfg.out / "compare.md").read_text())
    print(f"wrote {cfg.out / 'compare.json'} and {cfg.out / 'compare.md'}")
    del res
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
