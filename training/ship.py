"""Ship trained generators into ``assets/models/``: weights (f16 where the parity loss is negligible) and
a model card per model.

``python -m training.ship RUN_DIR NAME [--assets assets/models] [--f16-tolerance 0.01]``
``python -m training.ship compose BASE.safetensors NAME [--slow FILE] [--mode-origin M] [--activity B W TAU]``

- reads ``RUN_DIR/best.pt`` (the checkpoint chosen on the validation split by ``training.train``) and
  ``RUN_DIR/log.jsonl``;
- exports it as f32 and as f16 (``training.export``), rolls both out from the same 64 validation
  references for 200 frames (``reference.generate``, same seed) and measures the f16 deviation in units of
  the reference's inter-ocular distance (IOD). When the **maximum** deviation over the whole 200-frame
  roll-out (every reference, frame and point) is below ``--f16-tolerance`` IOD the f16 file ships,
  otherwise the f32 one (:func:`f16_ok`; autoregressive roll-outs amplify rounding, so the tolerance is
  checked on the roll-out, not on single layers, and on its worst point, not a mean of early frames);
- writes ``NAME.safetensors`` and ``NAME.md`` (data and split, preset and sizes, iterations, CPU training
  time, validation metrics over training, the f16 check, licence note).

``compose`` (the two-rate SUHMo): ships a shipped generator unchanged (its tensors bit for bit)
with the parts that are not trained with it: the slow layer (``training.slow fit``, SPEC 9.8), the mode
origin (SPEC 9.5) and the activity envelope (SPEC 9.9) as config keys. Its card is the base card (the
generator's training is still true) with the sizes line updated and a section on the added parts and
the exact command.
"""
from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

import numpy as np
import torch

from training import data, export, metrics, model_config, reference
from training.train import read_log


def f16_deviation(f32_path: Path, f16_path: Path, refs: np.ndarray, frames: int = 200, seed: int = 0) -> dict:
    """Mean and max |f16 - f32| point deviation in IOD units over the first 40 and all ``frames`` frames."""
    a = reference.generate(export.load(f32_path), refs, frames, reference.NoiseSettings(), seed).reshape(len(refs), frames, 68, 2)
    b = reference.generate(export.load(f16_path), refs, frames, reference.NoiseSettings(), seed).reshape(len(refs), frames, 68, 2)
    iod = metrics.iod(refs.reshape(-1, 68, 2))[:, None, None]
    d = np.linalg.norm(a - b, axis=-1) / iod
    return {"mean_iod_40": float(d[:, :40].mean()), "max_iod_40": float(d[:, :40].max()),
            f"mean_iod_{frames}": float(d.mean()), f"max_iod_{frames}": float(d.max())}


#: the roll-out length of the f16 check
F16_FRAMES = 200


def f16_ok(dev: dict, tolerance: float) -> bool:
    """The shipping rule: f16 when the worst point over the whole roll-out deviates less than ``tolerance``
    IOD from f32 (``dev`` as returned by :func:`f16_deviation`)."""
    return dev[f"max_iod_{F16_FRAMES}"] < tolerance


def f16_rule_text(tolerance: float) -> str:
    return (f"f16 ships when the maximum deviation over all {F16_FRAMES} frames, 64 references and 68 points "
            f"is below {tolerance:g} IOD")


#: the crate's compiled-in copies of the bundled models (crates/headmotion/src/bundled.rs), kept equal to
#: the shipped files: shipping a bundled model refreshes its copy
BUNDLED_DIR = data.ROOT / "crates" / "headmotion" / "bundled" / "models"

def command_line(tc: dict, out: str) -> str:
    """The ``python -m training.train`` command that reproduces a run (``train_config.command_args``)."""
    from training import train_config

    return " ".join(["python -m training.train", *train_config.command_args(tc, out)])


def _git_last_commit(path: str) -> str | None:
    """The short hash of the last commit that touched ``path`` (relative to the repository), or None."""
    import subprocess
    try:
        r = subprocess.run(["git", "log", "-1", "--format=%h", "--", path], cwd=data.ROOT, capture_output=True,
                           text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() or None


def lineage(run: Path, tc: dict) -> list[str]:
    """Lines naming the runs a run continued from (``--init-from``), oldest last, with their commands."""
    out, seen = [], set()
    while tc.get("init_from") and tc["init_from"] not in seen:
        seen.add(tc["init_from"])
        if tc["init_from"].endswith(".safetensors"):                # a shipped weights file (Ds fresh)
            commit = _git_last_commit(tc["init_from"])
            where = (f"the version committed in {commit} (`git show {commit}:{tc['init_from']} > start.safetensors`, "
                     f"its card beside it in that commit)" if commit else
                     f"the version of that path in git history (`git log -- {tc['init_from']}`)")
            out.append(f"- started from the weights file `{tc['init_from']}` as it was when the run began, "
                       f"{where}; generator only, the discriminators fresh")
            break
        parent = Path(tc["init_from"]).parent
        cfg_path = (data.ROOT / parent / "config.json") if not parent.is_absolute() else parent / "config.json"
        if not cfg_path.is_file():
            out.append(f"- continued from `{tc['init_from']}` (its run folder is not here)")
            break
        cfg = json.loads(cfg_path.read_text())
        ptc = cfg.get("train", {})
        plog = read_log(cfg_path.parent)
        pend = next((r for r in reversed(plog) if r.get("type") == "val"), {})
        ck = Path(tc["init_from"]).name
        out.append(f"- continued from `{tc['init_from']}` ({ck}; that run validated up to iteration "
                   f"{pend.get('iter', '?')}), made by `{command_line(ptc, str(parent))}`")
        tc = ptc
    return out


def card(name: str, meta: dict, ck: dict, log: list[dict], f16: dict, shipped_dtype: str,
         tolerance: float = 0.01, run: Path | None = None, checkpoint: str = "best.pt",
         plot: str | None = None, selection: str | None = None, recipe: str | None = None) -> str:
    info = ck.get("train_info", {})
    tc = ck.get("train_config", {})
    vals = [r for r in log if r.get("type") == "val"]
    end = next((r for r in reversed(log) if r.get("type") == "end"), {})
    cpu = [r.get("cpu_per_iter") for r in log if r.get("type") == "train" and r.get("cpu_per_iter")]
    lines = [f"# {name}", "",
             f"- kind: `{meta['kind']}`, variant: `{meta['variant']}`, ablation: `{meta['ablation']}`",
             f"- sizes (`config`): `{meta['config']}`; preset `{info.get('preset', tc.get('preset'))}`",
             f"- weights: `{name}.safetensors`, {shipped_dtype}, format `{meta['format']}` v{meta['version']}",
             *([recipe_line(recipe)] if recipe else []),
             f"- data: `{tc.get('data') or info.get('data') or '../shared/data (default)'}`, train split of "
             f"`training/splits.json` (by person); "
             + ("checkpoint as stated below" if selection else "checkpoint chosen on the val split"),
             f"- seed {info.get('seed', tc.get('seed'))}, batch {tc.get('batch_pairs')} pairs, horizon "
             f"{tc.get('horizon')}, observed 1..{tc.get('observed_max')}, lr G {tc.get('lr_g')} / D {tc.get('lr_d')}",
             (f"- state: semantic (docs/SPEC.md section 9): head pose + {tc.get('modes')} expression modes, identity "
              f"fixed by construction; face model {info.get('face_model', 'fitted on the train split')}; bounds at "
              f"the measured real ranges (reports/state)" if tc.get("state") == "semantic" else
              "- state: landmarks (136 free coordinates, the paper)"),
             *([f"- slow layer (docs/SPEC.md 9.8, our addition to the paper): `{tc['slow']}` "
                f"(gain {tc.get('slow_gain') if (tc.get('slow_gain') or -1) >= 0 else 'of the file'}), added to the state "
                "before the bound in training and inference; the discriminators judged the sum; `--slow 0` (CLI) or "
                "the viewer's slow slider at 0 turns it off"] if tc.get("slow") else []),
             f"- recipe: standardised G inputs/outputs and D features {'on' if tc.get('standardise', False) else 'off'}, "
             + (f"motion-basis head k = {tc.get('basis', 0) or 'off (136 coordinates)'}, "
                if tc.get("state", "landmarks") == "landmarks" else "per-coordinate state standardisation, ")
             + f"D steps per G step "
             f"{tc.get('d_steps', 1)}, head gain {tc.get('head_gain') or 'auto'} (all folded into the exported weights)",
             f"- iterations: {end.get('iter', info.get('iterations'))} (best at {end.get('best_iter', info.get('best_iter'))}), "
             f"wall-clock {end.get('minutes', info.get('minutes', 0)):.1f} min on a shared 2-core machine"
             + (f", median CPU time per iteration {np.median(cpu):.2f} s" if cpu else ""),
             f"- reproduce: `{command_line(tc, str(run) if run else f'runs/{name}')} --minutes MINUTES` "
             f"(resumable: rerun with `--resume`; this run's budget was {tc.get('minutes')} min per call) then "
             f"`python -m training.ship {run or f'runs/{name}'} {name}"
             + (f" --checkpoint {checkpoint}" if checkpoint != "best.pt" else "") + "`",
             f"- shipped checkpoint: `{checkpoint}` (iteration {ck.get('iter', '?')}, the EMA generator"
             + (f"; {selection}" if selection else "; the best validation score") + ")",
             *(lineage(run, tc) if run else []),
             f"- f16 check (200-frame roll-outs from 64 val references, f16 vs f32, IOD units): "
             + ", ".join(f"{k} {v:.2e}" for k, v in f16.items())
             + f"; rule: {f16_rule_text(tolerance)} -> {shipped_dtype} shipped",
             "", "## Validation during training", "",
             "| iter | score | fd | speed_ratio |", "|---|---|---|---|"]
    for r in vals:
        lines.append(f"| {r['iter']} | {r['score']:.4g} | {r['fd']:.4g} | {r['speed_ratio']:.3f} |")
    if vals:
        lines.append(f"\nReal-vs-real floor of the fd score: {vals[0].get('fd_floor', float('nan')):.3g}.")
    if plot:
        lines += ["", f"![validation during training]({plot})"]
    lines += ["", "## Licence", "",
              "Trained on third-party research footage (see `../shared/data/README.md`): research and "
              "non-commercial use only.", ""]
    return "\n".join(lines)


def compose(base: Path, out: Path, slow: str | None = None, slow_gain: float | None = None,
            mode_origin: float | None = None, activity: tuple[float, float, float] | None = None,
            leak_scale_s: float | None = None) -> dict:
    """Write ``out``: the generator of weights file ``base`` unchanged, plus the slow layer of file ``slow``
    (gain ``slow_gain`` or the file's), the config key ``mode_origin`` and the activity keys ``(between,
    within, tau)``, and the log-scale coordinate's own mean reversion (config key ``leak_scale``, from the
    time constant ``leak_scale_s`` in seconds, SPEC 9.5). Returns the new file's metadata. Errors name the fix (:class:`ShipError`)."""
    from dataclasses import replace

    from training import slow_layer

    if not base.is_file():
        raise ShipError(f"compose: base weights {base} not found (pass a shipped .safetensors)")
    try:
        gen, meta = export.load_with_meta(base)
    except Exception as e:          # noqa: BLE001 - the loader's own message says what is wrong
        raise ShipError(f"compose: cannot load {base}: {e}") from e
    if not gen.cfg.semantic:
        raise ShipError(f"compose: {base} is a landmark-state model; the two-rate parts need a semantic model")
    updates = {}
    if mode_origin is not None:
        updates["mode_origin"] = float(mode_origin)
    if activity is not None:
        updates.update(activity_between=float(activity[0]), activity_within=float(activity[1]),
                       activity_tau=float(activity[2]))
    if leak_scale_s is not None:
        if not 0.04 <= leak_scale_s <= 600:
            raise ShipError(f"compose: --leak-scale-s must be a time constant in [0.04, 600] s, got {leak_scale_s:g}")
        updates["leak_scale"] = math.exp(-1.0 / (leak_scale_s * data.FPS))
    try:
        gen.cfg = replace(gen.cfg, **updates)
        if slow:
            layer = slow_layer.SlowLayer.load(slow, slow_gain)
            layer.validate(gen.cfg.width)
            gen.set_slow_layer(layer)
    except (model_config.ModelConfigError, slow_layer.SlowError) as e:
        raise ShipError(f"compose: {e}") from e
    try:
        train = json.loads(meta.get("train", "{}"))
    except json.JSONDecodeError:
        train = {}
    train["composed"] = {"base": str(base), "base_sha256": metrics.sha256_file(base), **updates,
                         **({"slow_layer": slow, "slow_gain": gen.slow_layer.gain} if slow else {})}
    tensors, _ = export._read(base)
    f16 = any(t.dtype == torch.float16 for k, t in tensors.items() if not k.startswith(("face.", "bound.", "slow.")))
    new = export.save(gen, out, dtype="f16" if f16 else "f32", variant=meta.get("variant"),
                      ablation=meta.get("ablation", "none"), train_info=train)
    back, _ = export._read(out)
    changed = [k for k, t in tensors.items() if not k.startswith("slow.") and not torch.equal(t, back[k])]
    if changed:
        raise ShipError(f"compose: the generator's tensors changed on the way ({', '.join(changed[:3])}); "
                        "this is a bug, please report it")
    return new


def composed_card(base_card: str, name: str, meta: dict, command: str, parts: list[str]) -> str:
    """The card of a composed file: ``base_card`` (the generator's own card) with its title, weights and
    sizes lines updated and a section on the added parts."""
    lines = base_card.splitlines()
    if "## Two-rate parts (added at ship time, issue 27)" in lines:          # a composed base: its parts go
        i = lines.index("## Two-rate parts (added at ship time, issue 27)")
        j = next((k for k in range(i, len(lines)) if lines[k].startswith("## Validation during training")), len(lines))
        lines = lines[:i] + ["## Validation during training"] + lines[j + 1:]
    out = []
    for line in lines:
        if line.startswith("# "):
            line = f"# {name}"
        elif line.startswith("- sizes (`config`): "):
            rest = line.split("; preset", 1)
            line = f"- sizes (`config`): `{meta['config']}`" + (f"; preset{rest[1]}" if len(rest) == 2 else "")
        elif line.startswith("- weights: "):
            line = line.replace(line.split("`")[1], f"{name}.safetensors", 1)
        out.append(line)
        if line.startswith("## Validation during training"):
            out[-1:] = ["## Two-rate parts (added at ship time, issue 27)", "",
                        "The generator's tensors are those of the base file, bit for bit (checked when composing); the "
                        "parts below are not trained with it: they add to its stream in the order of docs/SPEC.md.", "",
                        *parts, f"- made by `{command}`", "", "## Validation during training (the generator's run)"]
    return "\n".join(out) + ("\n" if not out[-1] == "" else "")


def recipe_line(recipe: str) -> str:
    """The card line that cites the recipe (``RECIPE`` = ``training/recipes/NAME.toml:STAGE``)."""
    path, _, stage = recipe.partition(":")
    name = Path(path).stem
    return (f"- recipe file: `{path}`" + (f", stage `{stage}`" if stage else "")
            + f" (every stage of the chain that made this file; `python -m training.pipeline {name} "
              "train|select|ship|eval`)")


class ShipError(ValueError):
    """A shipping input that cannot work; the message names the fix."""


def compose_main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.ship compose",
                                 description="ship a generator unchanged with the two-rate parts")
    ap.add_argument("base", type=Path, help="the generator's weights file (its card NAME.md beside it)")
    ap.add_argument("name", help="shipped name (writes NAME.safetensors and NAME.md into --assets)")
    ap.add_argument("--assets", type=Path, default=data.ROOT / "assets" / "models")
    ap.add_argument("--slow", default=None, help="slow layer file (python -m training.slow fit), SPEC 9.8")
    ap.add_argument("--slow-gain", type=float, default=None, help="its amplitude (default: the file's)")
    ap.add_argument("--mode-origin", type=float, default=None, help="config key mode_origin in [0, 1], SPEC 9.5")
    ap.add_argument("--activity", type=float, nargs=3, metavar=("BETWEEN", "WITHIN", "TAU"), default=None,
                    help="activity envelope config keys (log-sds and time constant in s), SPEC 9.9")
    ap.add_argument("--leak-scale-s", type=float, default=None,
                    help="the log-scale coordinate's own mean-reversion time constant in s (config key leak_scale, SPEC 9.5)")
    ap.add_argument("--note", action="append", default=[], help="a line for the card (why these parts; repeatable)")
    ap.add_argument("--recipe", default=None, help="the recipe the card cites: training/recipes/NAME.toml[:STAGE]")
    args = ap.parse_args(argv)
    base_card = args.base.with_suffix(".md")
    card_text = base_card.read_text() if base_card.is_file() else f"# {args.name}\n\n## Validation during training\n"
    out = args.assets / f"{args.name}.safetensors"
    args.assets.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp_out = Path(tmp) / "composed.safetensors"
        try:
            meta = compose(args.base, tmp_out, args.slow, args.slow_gain, args.mode_origin,
                           tuple(args.activity) if args.activity else None, args.leak_scale_s)
        except ShipError as e:
            raise SystemExit(f"ship: {e}")
        out.write_bytes(tmp_out.read_bytes())
    parts = []
    if args.slow:
        parts.append(f"- slow layer (SPEC 9.8, our addition to the paper): `{args.slow}` (gain "
                     f"{args.slow_gain if args.slow_gain is not None else 'of the file'}), added to the state before the "
                     "bound; `--slow 0` (CLI) or the viewer's slow slider at 0 turns it off")
    if args.mode_origin is not None:
        parts.append(f"- mode origin {args.mode_origin:g} (SPEC 9.5): the generator reads the expression modes from "
                     "this share of each face's own start, so faces unlike the mean face stay themselves")
    if args.activity:
        b, w, tau = args.activity
        parts.append(f"- activity envelope (SPEC 9.9, our addition to the paper): level log-sd {b:g} between "
                     f"characters, {w:g} within a stream, time constant {tau:g} s; the noise setting `activity` 0 "
                     "turns it off")
    if args.leak_scale_s is not None:
        parts.append(f"- log-scale mean reversion (SPEC 9.5, our addition): the face's size returns to its start with time "
                     f"constant {args.leak_scale_s:g} s (config key `leak_scale`), the other coordinates keep the "
                     "generator's own; the slow layer, added after it, carries the slow size changes")
    parts += [f"- {n}" for n in args.note]
    if args.recipe:
        parts.append(recipe_line(args.recipe))
    commit = _git_last_commit(str(args.base))
    if commit:
        parts.append(f"- base generator: `{args.base}` as committed in {commit} (`git show {commit}:{args.base}`), sha256 "
                     f"{json.loads(meta['train'])['composed']['base_sha256']}; its tensors are unchanged here")
    cmd = "python -m training.ship compose " + " ".join(a if " " not in a else repr(a) for a in argv)
    (args.assets / f"{args.name}.md").write_text(composed_card(card_text, args.name, meta, cmd, parts))
    print(f"ship: {out} ({out.stat().st_size / 1e6:.2f} MB), composed from {args.base}")
    bundled = BUNDLED_DIR / f"{args.name}.safetensors"
    if bundled.is_file() and args.assets.resolve() == (data.ROOT / "assets" / "models").resolve():
        bundled.write_bytes(out.read_bytes())
        print(f"ship: refreshed the bundled copy {bundled.relative_to(data.ROOT)}")
    return 0


def main(argv=None) -> int:
    import sys

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["compose"]:
        return compose_main(argv[1:])
    ap = argparse.ArgumentParser(description="ship a trained run into assets/models with a model card "
                                             "(or: python -m training.ship compose --help)")
    ap.add_argument("run", type=Path, help="training run folder (holds best.pt and log.jsonl)")
    ap.add_argument("name", help="shipped name, e.g. suhmo-rnn (writes NAME.safetensors and NAME.md)")
    ap.add_argument("--assets", type=Path, default=data.ROOT / "assets" / "models",
                    help="destination folder (default: the repository's assets/models, whatever the current directory)")
    ap.add_argument("--checkpoint", default="best.pt", help="checkpoint file inside RUN (best.pt or last.pt)")
    ap.add_argument("--f16-tolerance", type=float, default=0.01,
                    help="ship f16 when the maximum f16-vs-f32 deviation over the whole 200-frame roll-out is below "
                         "this (IOD units)")
    ap.add_argument("--data", default=None, help="data folder for the validation references (default: shared data)")
    ap.add_argument("--selection", default=None,
                    help="how the checkpoint was chosen, for the card (e.g. the path of a select.md)")
    ap.add_argument("--recipe", default=None, help="the recipe the card cites: training/recipes/NAME.toml[:STAGE]")
    args = ap.parse_args(argv)

    ckpt = args.run / args.checkpoint
    if not ckpt.is_file():
        raise SystemExit(f"ship: {ckpt} not found; train first (python -m training.train --out {args.run})")
    ck = torch.load(ckpt, map_location="cpu", weights_only=False)
    args.assets.mkdir(parents=True, exist_ok=True)
    val = data.load_pieces(args.data, split="val")
    wins, _ = data.eval_windows(val, 2, 64, seed=0)
    refs = wins[:, 0].reshape(64, 136)
    with tempfile.TemporaryDirectory() as tmp:
        p32, p16 = Path(tmp) / "f32.safetensors", Path(tmp) / "f16.safetensors"
        export.export_checkpoint(ckpt, p32, dtype="f32")
        try:
            export.export_checkpoint(ckpt, p16, dtype="f16")
            dev = f16_deviation(p32, p16, refs, frames=F16_FRAMES)
        except export.ExportError as e:          # a tensor beyond the f16 range: f32 ships, the card says inf
            print(f"ship: no f16 file ({e}); f32 ships")
            dev = dict.fromkeys(("mean_iod_40", "max_iod_40", f"mean_iod_{F16_FRAMES}", f"max_iod_{F16_FRAMES}"),
                                math.inf)
        use16 = f16_ok(dev, args.f16_tolerance)
        src = p16 if use16 else p32
        out = args.assets / f"{args.name}.safetensors"
        out.write_bytes(src.read_bytes())
    _, meta = export.load_with_meta(out)
    dtype = "f16" if use16 else "f32"
    plot = None
    if (args.run / "metrics.png").is_file():                      # the val curve beside the card
        plot = f"{args.name}-training.png"
        (args.assets / plot).write_bytes((args.run / "metrics.png").read_bytes())
    run_rel = args.run.resolve().relative_to(data.ROOT) if args.run.resolve().is_relative_to(data.ROOT) else args.run
    (args.assets / f"{args.name}.md").write_text(card(args.name, meta, ck, read_log(args.run), dev, dtype,
                                                             args.f16_tolerance, run=Path(run_rel),
                                                             checkpoint=args.checkpoint, plot=plot,
                                                             selection=args.selection, recipe=args.recipe))
    print(f"ship: {out} ({dtype}, {out.stat().st_size / 1e6:.2f} MB); f16 deviation {dev}")
    bundled = BUNDLED_DIR / f"{args.name}.safetensors"
    if bundled.is_file() and args.assets.resolve() == (data.ROOT / "assets" / "models").resolve():
        bundled.write_bytes(out.read_bytes())          # the crate's compiled-in copy (Model::bundled)
        print(f"ship: refreshed the bundled copy {bundled.relative_to(data.ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
