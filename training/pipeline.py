"""One entry point for the training recipes: ``python -m training.pipeline NAME train|select|ship|eval|status``.

A recipe (``training/recipes/NAME.toml``, schema in ``training/recipes/README.md``) is data: the stages of the
chain that made a shipped file, each stage's settings (:class:`training.train_config.TrainConfig` fields), its
budget, which stage it starts from and how (that stage's selected generator, its last checkpoint or one of its
snapshots), the committed copy of that start (so a fresh clone can train the last stage without the first
ones), how its result is chosen, and how the result ships. The pipeline turns a stage into one
``python -m training.train`` call (resumable: every call continues the stage's run until its budget is spent).

- ``train``: trains every stage that nothing starts from (or ``--stage S``), first the stages it needs whose
  output is neither in ``runs/`` nor committed; ``--minutes M`` caps each stage's share of this call.
  Parallel runners share the work: a run is claimed by the runner that trains it.
- ``select``: chooses the shipped stage's checkpoint by the stage's rule (``best``, ``last`` or ``long``:
  ``training.select``) and writes ``RUN/selected.json``.
- ``ship``: ``training.ship`` of that checkpoint (then ``training.ship compose`` when the recipe adds parts);
  the card cites the recipe. A study recipe (``study = "ablations"``) hands select/ship/eval to its module.
- ``eval``: ``training.evaluate report`` of the shipped file (``--quick`` unless ``--full``).
- ``status``: every stage's run, its progress and where its start comes from.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

from training import train_config
from training.train import read_log

ROOT = Path(__file__).resolve().parent.parent
RECIPES = ROOT / "training" / "recipes"
SELECTS = ("best", "last", "long")
#: stage keys the pipeline sets itself (a recipe that names them is refused)
PIPELINE_KEYS = ("init_from", "out", "resume", "minutes", "export", "progress")


class PipelineError(ValueError):
    """A recipe or a stage that cannot run; the message names the fix."""


@dataclass(frozen=True)
class Stage:
    """One ``[[stage]]`` of a recipe (see ``training/recipes/README.md``)."""

    name: str
    about: str
    minutes: float
    config: dict
    start_from: str = ""          # the stage it starts from ("" = from scratch)
    take: str = ""                # weights | last | snapshot:N
    start_file: str = ""          # the committed copy of that start (a path, or git:COMMIT:PATH)
    select: str = "best"
    select_top: int = 6
    seeds: tuple[int, ...] = ()   # one run per seed (RUN-sSEED); () = one run with the config's seed


@dataclass(frozen=True)
class Recipe:
    name: str
    about: str
    path: Path
    runs: Path
    stages: tuple[Stage, ...]
    ship_name: str = ""
    ship_stage: str = ""
    compose: dict | None = None
    study: str = ""

    def stage(self, name: str) -> Stage:
        for s in self.stages:
            if s.name == name:
                return s
        raise PipelineError(f"recipe {self.name} has no stage {name!r}: use one of "
                            f"{', '.join(s.name for s in self.stages)}")

    def leaves(self) -> list[Stage]:
        """The stages nothing starts from: what ``train`` trains by default."""
        used = {s.start_from for s in self.stages}
        return [s for s in self.stages if s.name not in used]


# --------------------------------------------------------------------------------------------------
# recipes
# --------------------------------------------------------------------------------------------------
def recipe_names() -> list[str]:
    return sorted(p.stem for p in RECIPES.glob("*.toml"))


def load_recipe(name: str) -> Recipe:
    """``training/recipes/NAME.toml`` (or a path to a .toml file), checked: unknown keys, unknown settings,
    stages that start from a stage that is not before them and bad values are refused with the fix."""
    path = Path(name) if name.endswith(".toml") else RECIPES / f"{name}.toml"
    if not path.is_file():
        raise PipelineError(f"no recipe {name}: use one of {', '.join(recipe_names())} (training/recipes/NAME.toml)")
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise PipelineError(f"{path}: not valid TOML ({e})") from e
    _only(doc, {"name", "about", "runs", "ship", "defaults", "stage", "study"}, str(path))
    known = {f.name for f in fields(train_config.TrainConfig)}
    defaults = doc.get("defaults", {})
    _settings(defaults, known, f"{path} [defaults]")
    stages: list[Stage] = []
    for i, st in enumerate(doc.get("stage", [])):
        where = f"{path} stage {i + 1}"
        _only(st, {"name", "about", "minutes", "config", "from", "take", "start_file", "select", "select_top",
                   "seeds"}, where)
        name_ = st.get("name", "")
        if not re.fullmatch(r"[a-z0-9][a-z0-9-]*", name_ or "") or any(s.name == name_ for s in stages):
            raise PipelineError(f"{where}: needs a unique name of lower-case letters, digits and '-', got {name_!r}")
        cfg = {**defaults, **st.get("config", {})}
        _settings(st.get("config", {}), known, f"{where} ({name_}) config")
        src, take = st.get("from", ""), st.get("take", "")
        if src and src not in {s.name for s in stages}:
            raise PipelineError(f"{where} ({name_}): from = {src!r} must name a stage above it")
        if src and not (take in ("weights", "last") or re.fullmatch(r"snapshot:\d+", take)):
            raise PipelineError(f"{where} ({name_}): take must be weights, last or snapshot:N (what it takes from "
                                f"{src}), got {take!r}")
        if src and next(s for s in stages if s.name == src).seeds:
            raise PipelineError(f"{where} ({name_}): cannot start from {src}, a stage with several seeds")
        minutes = st.get("minutes")
        if not isinstance(minutes, (int, float)) or isinstance(minutes, bool) or not 0 < minutes <= 10_000:
            raise PipelineError(f"{where} ({name_}): minutes (the stage's wall-clock budget) must be in (0, 10000]")
        select = st.get("select", "best")
        if select not in SELECTS:
            raise PipelineError(f"{where} ({name_}): select must be one of {', '.join(SELECTS)}, got {select!r}")
        seeds = st.get("seeds", [])
        if not isinstance(seeds, list) or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
            raise PipelineError(f"{where} ({name_}): seeds must be a list of integers")
        stages.append(Stage(name=name_, about=st.get("about", ""), minutes=float(minutes), config=cfg,
                            start_from=src, take=take, start_file=st.get("start_file", ""), select=select,
                            select_top=int(st.get("select_top", 6)), seeds=tuple(seeds)))
    if not stages:
        raise PipelineError(f"{path}: a recipe needs at least one [[stage]]")
    ship = doc.get("ship", {})
    _only(ship, {"name", "stage", "compose"}, f"{path} [ship]")
    compose = ship.get("compose")
    if compose is not None:
        _only(compose, {"slow", "slow_gain", "mode_origin", "activity", "leak_scale_s"}, f"{path} [ship.compose]")
    recipe = Recipe(name=doc.get("name", path.stem), about=doc.get("about", ""), path=path,
                    runs=ROOT / doc.get("runs", f"runs/recipes/{path.stem}"), stages=tuple(stages),
                    ship_name=ship.get("name", ""), ship_stage=ship.get("stage", ""), compose=compose,
                    study=doc.get("study", ""))
    if recipe.ship_stage:
        recipe.stage(recipe.ship_stage)
    elif not recipe.study:
        raise PipelineError(f"{path}: [ship] needs name and stage (or the recipe is a study: study = \"ablations\")")
    return recipe


def _only(table: dict, keys: set, where: str) -> None:
    bad = sorted(set(table) - keys)
    if bad:
        raise PipelineError(f"{where}: unknown key(s) {', '.join(bad)}; the keys are {', '.join(sorted(keys))}")


def _settings(cfg: dict, known: set, where: str) -> None:
    bad = sorted(set(cfg) - known)
    if bad:
        raise PipelineError(f"{where}: {', '.join(bad)} is not a setting of training.train (TrainConfig fields: "
                            "python -m training.train --help, with - as _)")
    pipe = sorted(set(cfg) & set(PIPELINE_KEYS))
    if pipe:
        raise PipelineError(f"{where}: {', '.join(pipe)} is set by the pipeline (the stage's from/take/start_file, "
                            "its run folder and minutes), not in a recipe")


def settings(stage: Stage, seed: int | None = None, init_from: str | None = None,
             overrides: dict | None = None) -> dict:
    """Every TrainConfig field of one run of ``stage``: the defaults, the recipe's settings, the seed, the start
    (``init_from``; the recipe's committed ``start_file`` when None) and ``overrides``."""
    out = {f.name: f.default for f in fields(train_config.TrainConfig)}
    out.update(stage.config)
    if seed is not None:
        out["seed"] = seed
    if stage.start_from:
        out["init_from"] = init_from if init_from is not None else stage.start_file
    out.update(overrides or {})
    out["minutes"] = stage.minutes
    return out


def parse_overrides(pairs: list[str]) -> dict:
    """``KEY=VALUE`` pairs (``--set``) typed by the TrainConfig field they name."""
    types = {f.name: type(f.default) for f in fields(train_config.TrainConfig)}
    out = {}
    for p in pairs:
        key, eq, text = p.partition("=")
        key = key.strip().replace("-", "_")
        if not eq or key not in types:
            raise PipelineError(f"--set {p!r}: use KEY=VALUE with KEY a training.train setting (e.g. preset=tiny)")
        if key in PIPELINE_KEYS:
            raise PipelineError(f"--set {key}: the pipeline sets it (use --minutes for the budget)")
        t = types[key]
        try:
            out[key] = (text.lower() in ("1", "true", "yes")) if t is bool else t(text)
        except ValueError as e:
            raise PipelineError(f"--set {p!r}: {key} takes a {t.__name__}") from e
    return out


# --------------------------------------------------------------------------------------------------
# runs
# --------------------------------------------------------------------------------------------------
def runs_of(recipe: Recipe, stage: Stage, runs: Path | None = None) -> list[tuple[int | None, Path]]:
    """(seed, run folder) of every run of ``stage``."""
    root = runs or recipe.runs
    if stage.seeds:
        return [(s, root / f"{stage.name}-s{s}") for s in stage.seeds]
    return [(None, root / stage.name)]


def progress(run: Path) -> dict:
    """How far a run is: ``started`` (a last.pt), ``iter``, ``minutes`` (its total wall clock) and the last
    call's ``stop`` (budget, max_iters, interrupted; None while running or killed)."""
    recs = read_log(run)
    timed = [r for r in recs if "minutes" in r]
    end = next((r for r in reversed(recs) if r.get("type") == "end"), None)
    last = recs[-1] if recs else {}
    return {"started": (run / "last.pt").is_file(), "iter": (end or last).get("iter", 0),
            "minutes": float(timed[-1]["minutes"]) if timed else 0.0,
            "stop": end.get("stop") if end is not None and last is end else None}


def finished(stage: Stage, run: Path) -> bool:
    """The run has spent the stage's budget or reached its ``max_iters``."""
    p = progress(run)
    if not p["started"]:
        return False
    if p["stop"] == "max_iters":
        return True
    return p["stop"] == "budget" and p["minutes"] >= stage.minutes - 0.05


def snapshot_path(run: Path, take: str) -> Path:
    return run / "snapshots" / f"it{int(take.split(':')[1]):06d}.pt"


def output_of(recipe: Recipe, stage: Stage, take: str, runs: Path | None = None) -> Path | None:
    """What ``take`` means for ``stage``'s run when it is there (None otherwise): its ``last.pt`` or selected
    generator (``weights``, exported once to ``RUN/selected.safetensors``) once finished, or a snapshot."""
    (_, run), = runs_of(recipe, stage, runs)
    if take.startswith("snapshot:"):
        p = snapshot_path(run, take)
        return p if p.is_file() else None
    if not finished(stage, run):
        return None
    if take == "last":
        return run / "last.pt"
    out = run / "selected.safetensors"
    if not out.is_file():
        from training import export

        export.export_checkpoint(run / select(recipe, stage, runs)["checkpoint"], out, dtype="f32")
    return out


def committed_start(stage: Stage, run: Path, write: bool = True) -> Path | None:
    """The committed copy of ``stage``'s start: a file in the repository, or ``git:COMMIT:PATH`` written out of
    git into the run folder (None when neither is there, e.g. a shallow clone; ``write=False``: the reference
    itself, as a path relative to the repository, for a plan)."""
    ref = stage.start_file
    if not ref:
        return None
    if not ref.startswith("git:"):
        p = ROOT / ref
        return p if p.is_file() else None
    if not write:
        return ROOT / ref
    _, commit, path = ref.split(":", 2)
    out = run / f"start-{commit}-{Path(path).name}"
    if not out.is_file():
        r = subprocess.run(["git", "show", f"{commit}:{path}"], cwd=ROOT, capture_output=True, timeout=120)
        if r.returncode != 0:
            return None
        run.mkdir(parents=True, exist_ok=True)
        out.write_bytes(r.stdout)
    return out


def _run_data(run: Path) -> str:
    """The data setting a run trained on ("" = the default folders), from its ``config.json``."""
    try:
        return json.loads((run / "config.json").read_text())["train"].get("data", "")
    except (OSError, ValueError, KeyError):
        return ""


def _rel(p: Path) -> str:
    p = Path(p).resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)


# --------------------------------------------------------------------------------------------------
# train
# --------------------------------------------------------------------------------------------------
@dataclass
class TrainOptions:
    minutes: float | None = None
    from_scratch: bool = False
    overrides: dict | None = None
    threads: int = 1
    device: str = "auto"
    nproc: int = 1
    runs: Path | None = None
    dry_run: bool = False


class _Claim:
    """``RUNS/.claims/RUN/pid``: the runner that trains a run (a dead runner's claim is taken over)."""

    def __init__(self, run: Path):
        self.dir = run.parent / ".claims" / run.name
        self.held = False

    def __enter__(self) -> bool:
        self.dir.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.dir.mkdir()
        except FileExistsError:
            try:
                owner = int((self.dir / "pid").read_text())
                os.kill(owner, 0)
                if owner != os.getpid():
                    return False
            except (OSError, ValueError):
                pass                          # no owner left: take it over
        (self.dir / "pid").write_text(str(os.getpid()))
        self.held = True
        return True

    def __exit__(self, *exc):
        if self.held:
            (self.dir / "pid").unlink(missing_ok=True)
            try:
                self.dir.rmdir()
            except OSError:
                pass


def train(recipe: Recipe, opts: TrainOptions, stage_name: str | None = None) -> int:
    """Trains ``stage_name`` (default: every leaf stage, seed by seed) and what it needs; 0 when every target
    is finished, 3 when budget is left (rerun to continue), 2 on an error."""
    targets = [recipe.stage(stage_name)] if stage_name else recipe.leaves()
    order = sorted(((seed if seed is not None else -1, i, st, run) for i, st in enumerate(targets)
                    for seed, run in runs_of(recipe, st, opts.runs)), key=lambda t: (t[0], t[1]))
    left = 0
    for seed, _, st, run in order:
        if not _ensure(recipe, st, None if seed < 0 else seed, run, opts):
            left += 1
    if opts.dry_run:
        print(f"pipeline: dry run: {left} run(s) of {recipe.name} would train (the commands above); nothing ran")
        return 0
    if left:
        print(f"pipeline: {left} run(s) of {recipe.name} not finished; rerun the same command to continue "
              f"(python -m training.pipeline {recipe.name} status)")
        return 3
    print(f"pipeline: {recipe.name}: every run finished; next: python -m training.pipeline {recipe.name} "
          + ("eval" if recipe.study else "select, then ship"))
    return 0


def _ensure(recipe: Recipe, stage: Stage, seed: int | None, run: Path, opts: TrainOptions) -> bool:
    """Makes ``stage``'s run finished (training what it needs first); True when it is."""
    if finished(stage, run):
        print(f"pipeline: {stage.name}{'' if seed is None else f' seed {seed}'}: finished ({_rel(run)})")
        return True
    info_path = run / "stage.json"
    start = None
    if (run / "last.pt").is_file() and info_path.is_file():
        start = json.loads(info_path.read_text()).get("init_from") or None
    elif stage.start_from:
        src = recipe.stage(stage.start_from)
        start = output_of(recipe, src, stage.take, opts.runs)
        if start is None and not opts.from_scratch:
            start = committed_start(stage, run, write=not opts.dry_run)
        if start is None:
            (_, src_run), = runs_of(recipe, src, opts.runs)
            print(f"pipeline: {stage.name} needs {src.name} first ({_rel(src_run)})")
            if not _ensure(recipe, src, None, src_run, opts):
                return False                  # (a dry run: the plan of src is printed, this stage waits on it)
            start = output_of(recipe, src, stage.take, opts.runs)
            if start is None:
                raise PipelineError(f"{src.name} finished but has no {stage.take} for {stage.name}: its run "
                                    f"{_rel(src_run)} lacks it (a snapshot is written at every validation)")
        start = _rel(start)
    if opts.dry_run:                          # a plan: no claim, no folder
        return _train_stage(recipe, stage, seed, run, start, opts)
    with _Claim(run) as mine:
        if not mine:
            print(f"pipeline: {stage.name}: another runner trains {_rel(run)}; skipped")
            return False
        return _train_stage(recipe, stage, seed, run, start, opts)


def _train_stage(recipe: Recipe, stage: Stage, seed: int | None, run: Path, start: str | None,
                 opts: TrainOptions) -> bool:
    done = progress(run)
    remaining = stage.minutes - done["minutes"]
    minutes = max(0.05, min(remaining, opts.minutes) if opts.minutes else remaining)
    cfg = settings(stage, seed, start, opts.overrides)
    argv = train_config.command_args(cfg) + ["--minutes", f"{minutes:g}", "--out", _rel(run),
                                             "--threads", str(opts.threads), "--device", opts.device]
    tty = sys.stdout.isatty()
    if not tty:
        argv.append("--no-progress")
    if done["started"]:
        argv.append("--resume")
    launcher = ([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(opts.nproc)]
                if opts.nproc > 1 else [sys.executable])
    cmd = launcher + ["-m", "training.train", *argv]
    what = f"{stage.name}{'' if seed is None else f' seed {seed}'}"
    print(f"pipeline: {what}: {'resume' if done['started'] else 'start'} at {done['minutes']:.1f} of "
          f"{stage.minutes:g} min, this call {minutes:.2f} min" + (f", from {start}" if start else ""), flush=True)
    print("+ python " + " ".join(cmd[1:]), flush=True)
    if opts.dry_run:
        return False
    run.mkdir(parents=True, exist_ok=True)
    (run / "stage.json").write_text(json.dumps({
        "recipe": _rel(recipe.path), "stage": stage.name, "seed": seed, "init_from": start or "",
        "overrides": opts.overrides or {}, "command": "python " + " ".join(cmd[1:])}, indent=1) + "\n")
    _write_machine(run, opts)
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", str(opts.threads)),
           "OMP_WAIT_POLICY": "PASSIVE"}
    if tty:
        rc = subprocess.run(cmd, cwd=ROOT, env=env).returncode
    else:
        with open(run / "train.log", "a") as log:
            log.write(f"+ python {' '.join(cmd[1:])}\n")
            proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    text=True, bufsize=1)
            for line in proc.stdout:
                sys.stdout.write(line)
                log.write(line)
            rc = proc.wait()
    if rc != 0:
        raise PipelineError(f"training.train failed for {what} (exit {rc}); its output is above"
                            + ("" if tty else f" and in {_rel(run / 'train.log')}"))
    after = progress(run)
    if finished(stage, run):
        return True
    print(f"pipeline: {what}: {after['minutes']:.1f} of {stage.minutes:g} min trained (iteration {after['iter']}); "
          "rerun to continue")
    return False


def _write_machine(run: Path, opts: TrainOptions) -> None:
    """``RUN/machine.txt``: where the last call ran (device, cores, load, torch, commit)."""
    import torch

    lines = [f"date: {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}",
             f"device: {opts.device} (cuda available: {torch.cuda.is_available()}, GPUs: {torch.cuda.device_count()})",
             f"processes: {opts.nproc}", f"cpu cores: {os.cpu_count()}",
             f"load: {' '.join(Path('/proc/loadavg').read_text().split()[:3]) if Path('/proc/loadavg').is_file() else '?'}",
             f"torch: {torch.__version__}"]
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    lines.append(f"git: {r.stdout.strip() or 'unknown'}")
    (run / "machine.txt").write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------------------------------
# select, ship, eval, status
# --------------------------------------------------------------------------------------------------
def select(recipe: Recipe, stage: Stage, runs: Path | None = None, cli: str | None = None) -> dict:
    """Chooses ``stage``'s checkpoint by its rule and writes ``RUN/selected.json`` (``checkpoint`` relative to the
    run, ``selection`` for the card); kept while the run has not changed since."""
    (_, run), = runs_of(recipe, stage, runs)
    if not (run / "last.pt").is_file():
        raise PipelineError(f"no run of stage {stage.name} in {_rel(run)}: python -m training.pipeline {recipe.name} "
                            f"train{'' if stage.name == recipe.ship_stage else f' --stage {stage.name}'} first")
    path = run / "selected.json"
    if path.is_file() and path.stat().st_mtime >= (run / "last.pt").stat().st_mtime:
        return json.loads(path.read_text())
    snaps = sorted((run / "snapshots").glob("it*.pt"))
    if stage.select == "best":
        ck = "best.pt" if (run / "best.pt").is_file() else "last.pt"
        text = None
    elif stage.select == "last":
        ck = str(snaps[-1].relative_to(run)) if snaps else "last.pt"
        text = f"the run's last snapshot, the rule of {_rel(recipe.path)}"
    else:
        from training import select as select_mod

        out = ROOT / "reports" / "training" / f"select-{recipe.name}-{stage.name}"
        rc = select_mod.main([str(run), "--top", str(stage.select_top), "--out", str(out)]
                             + (["--cli", cli] if cli else []))
        if rc != 0:
            raise PipelineError(f"training.select failed for {_rel(run)} (exit {rc})")
        chosen = json.loads((out / "select.json").read_text())["chosen"]
        ck = str((ROOT / chosen).resolve().relative_to(run.resolve()))
        text = f"{_rel(out / 'select.md')}"
    doc = {"checkpoint": ck, "rule": stage.select, "selection": text, "finished": finished(stage, run)}
    path.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"pipeline: {stage.name}: selected {ck} ({stage.select})")
    return doc


def ship(recipe: Recipe, assets: Path | None, runs: Path | None = None) -> int:
    """Ships the recipe's stage (``training.ship``, then ``training.ship compose`` when the recipe adds parts)."""
    from training import ship as ship_mod

    if recipe.study:
        return _study(recipe, "ship", runs, assets)
    stage = recipe.stage(recipe.ship_stage)
    (_, run), = runs_of(recipe, stage, runs)
    sel = select(recipe, stage, runs)
    if not finished(stage, run):
        p = progress(run)
        print(f"pipeline: warning: {stage.name} trained {p['minutes']:.1f} of {stage.minutes:g} min (iteration "
              f"{p['iter']}); shipping it as it is", flush=True)
    dest = Path(assets) if assets else ROOT / "assets" / "models"
    cite = f"{_rel(recipe.path)}:{stage.name}"
    base_dest = run / "ship" if recipe.compose else dest
    argv = [str(run), recipe.ship_name, "--checkpoint", sel["checkpoint"], "--assets", str(base_dest),
            "--recipe", cite] + (["--selection", sel["selection"]] if sel.get("selection") else [])
    trained_on = _run_data(run)
    if trained_on:                                # the val references come from the run's own data
        argv += ["--data", trained_on]
    rc = ship_mod.main(argv)
    if rc or not recipe.compose:
        return rc
    c = recipe.compose
    argv = [str(base_dest / f"{recipe.ship_name}.safetensors"), recipe.ship_name, "--assets", str(dest),
            "--recipe", cite]
    for key in ("slow", "slow_gain", "mode_origin", "leak_scale_s"):
        if key in c:
            argv += ["--" + key.replace("_", "-"), str(c[key])]
    if "activity" in c:
        argv += ["--activity", *(str(v) for v in c["activity"])]
    return ship_mod.compose_main(argv)


def evaluate(recipe: Recipe, assets: Path | None, out: Path | None, full: bool, runs: Path | None = None) -> int:
    """``training.evaluate report`` of the shipped file (quick unless ``full``)."""
    if recipe.study:
        return _study(recipe, "report", runs, None)
    from training import evaluate as evaluate_mod

    weights = (Path(assets) if assets else ROOT / "assets" / "models") / f"{recipe.ship_name}.safetensors"
    if not weights.is_file():
        raise PipelineError(f"{_rel(weights)} not found: python -m training.pipeline {recipe.name} ship first")
    out = out or ROOT / "reports" / "recipes" / recipe.name
    return evaluate_mod.main(["report", "--models", f"{recipe.ship_name}={weights}", "--out", str(out)]
                             + ([] if full else ["--quick"]))


def _study(recipe: Recipe, cmd: str, runs: Path | None, assets: Path | None) -> int:
    if recipe.study != "ablations":
        raise PipelineError(f"{recipe.path}: unknown study {recipe.study!r} (known: ablations)")
    from training import ablations

    argv = [cmd, "--runs", str(runs or recipe.runs)] + (["--assets", str(assets)] if assets and cmd == "ship" else [])
    return ablations.main(argv)


def _run_has(recipe: Recipe, stage: Stage, take: str, runs: Path | None) -> bool:
    """Whether ``stage``'s run can give ``take`` (without exporting anything)."""
    (_, run), = runs_of(recipe, stage, runs)
    return snapshot_path(run, take).is_file() if take.startswith("snapshot:") else finished(stage, run)


def status(recipe: Recipe, runs: Path | None = None) -> int:
    print(f"{recipe.name} ({_rel(recipe.path)}): {recipe.about}\n")
    print(f"{'stage':<16} {'run':<40} {'progress':<28} start")
    for st in recipe.stages:
        for seed, run in runs_of(recipe, st, runs):
            p = progress(run)
            state = ("finished" if finished(st, run) else
                     f"{p['minutes']:.1f}/{st.minutes:g} min, it {p['iter']}" if p["started"] else "not started")
            if not st.start_from:
                start = "scratch"
            elif _run_has(recipe, recipe.stage(st.start_from), st.take, runs):
                start = f"{st.start_from} ({st.take}, its run)"
            else:
                start = f"{st.start_from} ({st.take}; committed: {st.start_file or 'none'})"
            label = st.name + ("" if seed is None else f" s{seed}")
            print(f"{label:<16} {_rel(run):<40} {state:<28} {start}")
    return 0


# --------------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m training.pipeline", description=__doc__.split("\n")[0],
                                 epilog=f"recipes: {', '.join(recipe_names())} (training/recipes/)")
    ap.add_argument("recipe", help="a recipe name (training/recipes/NAME.toml) or a .toml path")
    ap.add_argument("command", choices=("train", "select", "ship", "eval", "status"))
    ap.add_argument("--stage", default=None, help="train: only this stage (and what it needs)")
    ap.add_argument("--minutes", type=float, default=None,
                    help="train: at most this many minutes per stage in this call (default: the stage's remaining budget)")
    ap.add_argument("--from-scratch", action="store_true",
                    help="train: ignore the committed starts (start_file); train every stage a target needs")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="train: override a setting of every run (e.g. preset=tiny for a smoke run; recorded in "
                         "RUN/stage.json)")
    ap.add_argument("--threads", type=int, default=1, help="train: torch threads per run (default 1)")
    ap.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto", help="train: where the runs train")
    ap.add_argument("--nproc", type=int, default=1, help="train: processes per run (> 1: torchrun, one per GPU)")
    ap.add_argument("--runs", type=Path, default=None,
                    help="the folder of the recipe's run folders (default: the recipe's runs, e.g. runs/recipes/NAME)")
    ap.add_argument("--assets", type=Path, default=None, help="ship/eval: the weights folder (default assets/models)")
    ap.add_argument("--out", type=Path, default=None, help="eval: report folder (default reports/recipes/NAME)")
    ap.add_argument("--full", action="store_true", help="eval: the full report (default --quick, about a minute)")
    ap.add_argument("--cli", default=None, help="select (rule long): the headmotion binary")
    ap.add_argument("--dry-run", action="store_true", help="train: print the training commands, run none")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        recipe = load_recipe(args.recipe)
        runs = args.runs.resolve() if args.runs else None
        if args.command == "train":
            if not 1 <= args.threads <= 256 or not 1 <= args.nproc <= 64:
                raise PipelineError("--threads must be in 1..256 and --nproc in 1..64")
            if args.minutes is not None and not args.minutes > 0:
                raise PipelineError(f"--minutes must be positive, got {args.minutes}")
            opts = TrainOptions(minutes=args.minutes, from_scratch=args.from_scratch,
                                overrides=parse_overrides(args.set), threads=args.threads, device=args.device,
                                nproc=args.nproc, runs=runs, dry_run=args.dry_run)
            return train(recipe, opts, args.stage)
        if args.command == "select":
            if recipe.study:
                print(f"pipeline: {recipe.name} is a study: its arms are scored at their final checkpoints (eval)")
                return 0
            sel = select(recipe, recipe.stage(args.stage or recipe.ship_stage), runs, args.cli)
            print(json.dumps(sel))
            return 0
        if args.command == "ship":
            return ship(recipe, args.assets, runs)
        if args.command == "eval":
            return evaluate(recipe, args.assets, args.out, args.full, runs)
        return status(recipe, runs)
    except (PipelineError, train_config.TrainError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
