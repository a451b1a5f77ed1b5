"""Export generators to the weights file the Rust crates read (SPEC.md section 7), and load it back.

Format ``headmotion-weights``, version history:

- **version 2** (SPEC.md section 9): semantic-state models. As version 1 plus metadata ``state``
  (``semantic``), ``config`` with ``state`` and ``modes``, network widths ``D = 4 + K`` instead of 136,
  and the face model tensors ``face.mean``, ``face.basis``, ``face.lambda``, ``bound.lo``, ``bound.hi``,
  ``bound.margin`` (always F32; the F16 option applies to the network tensors). Landmark-state models
  are still written as version 1, which every reader takes as ``state = landmarks``.
- **version 1**: one safetensors file. Tensors: exactly the SPEC.md section 4 names of the
  generator kind (``SuhmoRNN.tensor_names()`` / ``SuhmoTransformer.tensor_names()``), all F32 or all F16,
  spectral norm folded into ``out.fc1..fc3``. ``__metadata__`` strings: ``format``, ``version``,
  ``kind``, ``variant``, ``ablation`` (``none`` or a sorted comma list), ``config`` (JSON, every size plus
  ``output`` and ``pair_mixing``), ``norm`` (JSON ``{"face_size": 0.45}``), ``fps`` (``25``),
  ``landmarks`` (``68``), ``train`` (JSON provenance, free-form).

The file is written by our own small serializer (8-byte little-endian header length, the JSON header
with ``__metadata__`` first and tensors sorted by name, padded with spaces to a multiple of 8, then the
raw little-endian data in the same order) because the ``safetensors`` package writes metadata keys in
a random order, and the fixtures must be byte-for-byte reproducible. Reading uses the ``safetensors``
package, which checks the layout.

API: :func:`save`, :func:`load`, :func:`load_with_meta`, :func:`write_safetensors` (also used by
``training.fixtures``). CLI: ``python -m training.export CHECKPOINT OUT.safetensors [--f16]``; the
checkpoint is the training's ``torch.save`` dict with ``gen_config`` (``GenConfig.to_meta()`` plus
``kind``, ``variant``, ``ablation``), ``gen`` (state_dict) and ``train_info``.
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import sys
from pathlib import Path

import torch

from training import generators, landmarks, model_config, slow_layer
from training.state import FaceState

FACE_EXPORT = FaceState.EXPORT

FORMAT = "headmotion-weights"
VERSION = "1"
VERSION_SEMANTIC = "2"
READ_VERSIONS = ("1", "2")
FACE_SIZE = landmarks.FACE_SIZE
ABLATIONS = ("no-window-d", "no-joint-d", "no-pair-g")
_DTYPES = {"f32": (torch.float32, "F32"), "f16": (torch.float16, "F16")}
_ST_DTYPES = {torch.float32: "F32", torch.float16: "F16"}


class ExportError(ValueError):
    """A weights file or checkpoint that cannot be written or read; the message names the fix."""


def _ablation_string(ablation) -> str:
    if ablation is None:
        items = []
    elif isinstance(ablation, str):
        items = ablation.split(",")
    else:
        items = list(ablation)
    out = set()
    for item in items:
        item = str(item).strip()
        if item in ("", "none"):
            continue
        if item not in ABLATIONS:
            raise ExportError(f"unknown ablation {item!r}: use none or a comma list of {', '.join(ABLATIONS)}")
        out.add(item)
    return ",".join(sorted(out)) if out else "none"


def write_safetensors(path, tensors: dict[str, torch.Tensor], metadata: dict[str, str]) -> None:
    """Write a safetensors file deterministically (see the module doc); atomic (temp file + rename)."""
    header: dict = {"__metadata__": {k: str(metadata[k]) for k in sorted(metadata)}}
    blobs, offset = [], 0
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        if t.dtype not in _ST_DTYPES:
            raise ExportError(f"tensor {name} has dtype {t.dtype}: only float32 and float16 are written")
        raw = t.view(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b""
        if sys.byteorder != "little":  # pragma: no cover - no big-endian CPUs in use
            raise ExportError("writing weights needs a little-endian CPU")
        header[name] = {"dtype": _ST_DTYPES[t.dtype], "shape": list(t.shape),
                        "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    text = json.dumps(header, separators=(",", ":"), ensure_ascii=True).encode()
    text += b" " * (-len(text) % 8)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            f.write(struct.pack("<Q", len(text)))
            f.write(text)
            for b in blobs:
                f.write(b)
        os.replace(tmp, path)
    except OSError as e:
        raise ExportError(f"cannot write {path}: {e}; check the folder exists and is writable") from e


def save(gen: generators.Generator, path, dtype: str = "f32", variant: str | None = None,
         ablation="none", train_info: dict | None = None) -> dict[str, str]:
    """Write ``gen`` as a version-1 weights file; returns the metadata written.

    ``dtype``: ``"f32"`` or ``"f16"``; ``variant`` defaults to ``gen.cfg.variant``; ``ablation``: ``"none"``,
    a comma list or a sequence of names (``no-pair-g`` must match ``gen.cfg.pair_mixing = False``);
    ``train_info``: JSON-serialisable provenance. Refuses non-finite weights and f16 overflow.
    """
    if not isinstance(gen, generators.Generator):
        raise ExportError(f"save needs a SuhmoRNN or SuhmoTransformer, got {type(gen).__name__}")
    if dtype not in _DTYPES:
        raise ExportError(f"unknown dtype {dtype!r}: use f32 or f16")
    cfg = gen.cfg
    variant = variant or cfg.variant
    if variant not in model_config.VARIANTS:
        raise ExportError(f"unknown variant {variant!r}: use one of {', '.join(model_config.VARIANTS)}")
    if ("delta" if variant == "delta" else "velocity") != cfg.output:
        raise ExportError(f"variant {variant} does not match the generator's {cfg.output} head: pass the "
                          f"variant it was built with ({cfg.variant})")
    abl = _ablation_string(ablation)
    if ("no-pair-g" in abl.split(",")) == cfg.pair_mixing:
        raise ExportError(f"ablation {abl!r} disagrees with pair_mixing={cfg.pair_mixing}: no-pair-g is "
                          "exactly pair_mixing = false")
    info = dict(train_info or {})
    io = gen.io_meta()
    if cfg.semantic:
        info.setdefault("face_model", gen.face.model().meta or {"modes": cfg.modes})
    if io != {"pos_centre": 0.0, "pos_std": 1.0, "vel_std": 1.0, "out_std": 1.0, "basis": 0}:
        info["standardisation_folded"] = io        # provenance only: the tensors already include it
    try:
        train = json.dumps(info, sort_keys=True, default=str)
    except (TypeError, ValueError) as e:
        raise ExportError(f"train_info is not JSON-serialisable ({e}): pass plain numbers and strings") from e
    torch_dtype, _ = _DTYPES[dtype]
    tensors = {}
    for name, t in gen.export_tensors().items():
        if not torch.isfinite(t).all():
            raise ExportError(f"tensor {name} has NaN/inf values: export an earlier (good) checkpoint")
        if name.startswith(("face.", "bound.", "slow.")):            # face model, slow layer stay F32 (SPEC 9.2, 9.8)
            tensors[name] = t.to(torch.float32)
            continue
        if dtype == "f16" and t.abs().max() > 65504.0:
            raise ExportError(f"tensor {name} exceeds the f16 range: export with f32")
        tensors[name] = t.to(torch_dtype)
    meta = {
        "format": FORMAT, "version": VERSION, "kind": cfg.kind, "variant": variant, "ablation": abl,
        "config": json.dumps({**cfg.to_meta(), **(gen.slow_layer.config() if gen.slow_layer is not None else {})}),
        "norm": json.dumps({"face_size": FACE_SIZE}),
        "fps": "25", "landmarks": "68", "train": train,
    }
    if cfg.semantic:
        meta.update(version=VERSION_SEMANTIC, state="semantic")
    write_safetensors(path, tensors, meta)
    return meta


def _read(path) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise ExportError(f"weights file {path} not found: export one with `python -m training.export`")
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = dict(f.metadata() or {})
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:  # SafetensorError, OSError, ...
        raise ExportError(f"{path} is not a readable safetensors file ({e}); re-export it") from e
    return tensors, meta


def load_with_meta(path) -> tuple[generators.Generator, dict[str, str]]:
    """Read a weights file: ``(generator in eval mode, f32, no spectral norm; metadata)``. Every tensor
    name, shape and dtype is checked; each problem is an :class:`ExportError` naming the fix."""
    tensors, meta = _read(path)
    if meta.get("format") != FORMAT:
        raise ExportError(f"{path}: format {meta.get('format')!r} is not {FORMAT!r}: export the weights "
                          "with `python -m training.export`")
    if meta.get("version") not in READ_VERSIONS:
        raise ExportError(f"{path}: weights version {meta.get('version')!r}, this code reads versions "
                          f"{', '.join(READ_VERSIONS)}: re-export with `python -m training.export`")
    st = meta.get("state", "landmarks")
    if (st == "semantic") != (meta.get("version") == VERSION_SEMANTIC) or st not in ("landmarks", "semantic"):
        raise ExportError(f"{path}: state {st!r} with version {meta.get('version')!r}: semantic models are "
                          "version 2, landmark models version 1; re-export the weights")
    try:
        config = json.loads(meta.get("config", ""))
    except json.JSONDecodeError as e:
        raise ExportError(f"{path}: metadata 'config' is not JSON ({e}): re-export the weights") from e
    try:
        cfg = model_config.GenConfig.from_meta(config, kind=meta.get("kind"), variant=meta.get("variant"))
    except model_config.ModelConfigError as e:
        raise ExportError(f"{path}: {e}") from e
    if cfg.state != st:
        raise ExportError(f"{path}: metadata state {st!r} but config state {cfg.state!r}: re-export the weights")
    gen = generators.build_generator(cfg, spectral_norm=False)
    expected = {k: tuple(v.shape) for k, v in gen.state_dict().items() if k not in generators.IO_KEYS}
    if cfg.semantic:
        for name, buf in FACE_EXPORT.items():
            expected[name] = expected.pop(f"face.{buf}")
    slow_t = {k: tensors.pop(k) for k in list(tensors) if k.startswith("slow.")}
    names = set(tensors)
    if names != set(expected):
        missing, extra = sorted(set(expected) - names), sorted(names - set(expected))
        raise ExportError(f"{path}: tensor names do not match the {cfg.kind} config (missing {missing[:5]}, "
                          f"unexpected {extra[:5]}): re-export the weights")
    dtypes = {t.dtype for t in tensors.values()}
    if not dtypes <= {torch.float32, torch.float16}:
        raise ExportError(f"{path}: tensor dtypes {sorted(map(str, dtypes))}: only F32 and F16 are allowed")
    for k, t in tensors.items():
        if tuple(t.shape) != expected[k]:
            raise ExportError(f"{path}: tensor {k} has shape {tuple(t.shape)}, the config needs "
                              f"{expected[k]}: re-export the weights")
    gen.load_state_dict({k: t.to(torch.float32) for k, t in tensors.items()})
    if cfg.semantic:
        try:
            gen.face.model().validate()
        except Exception as e:
            raise ExportError(f"{path}: {e}") from e
    if slow_t:
        try:
            gen.set_slow_layer(slow_layer.SlowLayer.from_tensors(slow_t, config))
        except (slow_layer.SlowError, model_config.ModelConfigError) as e:
            raise ExportError(f"{path}: {e}") from e
    return gen.eval(), meta


def load(path) -> generators.Generator:
    """:func:`load_with_meta` without the metadata."""
    return load_with_meta(path)[0]


def export_checkpoint(checkpoint, out, dtype: str = "f32") -> dict[str, str]:
    """Convert a training checkpoint (see the module doc) to a weights file; returns the metadata."""
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise ExportError(f"checkpoint {checkpoint} not found: pass the .pt file written by training.train")
    try:
        ck = torch.load(checkpoint, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ExportError(f"cannot read checkpoint {checkpoint} ({e}): pass a checkpoint written by "
                          "training.train") from e
    if not isinstance(ck, dict) or "gen_config" not in ck or "gen" not in ck:
        raise ExportError(f"{checkpoint} lacks 'gen_config'/'gen': pass a checkpoint written by training.train")
    gc = dict(ck["gen_config"])
    try:
        cfg = model_config.GenConfig.from_meta(gc)
    except model_config.ModelConfigError as e:
        raise ExportError(f"{checkpoint}: {e}") from e
    state = ck.get("gen_ema") or ck["gen"]        # the EMA generator when the run kept one (what validation scored)
    sn = any("parametrizations" in k for k in state)
    gen = generators.build_generator(cfg, spectral_norm=sn)
    try:
        gen.load_state_dict(state)
    except RuntimeError as e:
        raise ExportError(f"{checkpoint}: generator weights do not fit its config ({e})") from e
    if ck.get("slow_layer"):                       # SPEC 9.8: the run's slow layer goes into the file
        try:
            gen.set_slow_layer(slow_layer.SlowLayer.from_tensors(ck["slow_layer"]["tensors"], ck["slow_layer"]["config"]))
        except (slow_layer.SlowError, model_config.ModelConfigError, KeyError) as e:
            raise ExportError(f"{checkpoint}: its slow layer is unusable ({e})") from e
    info = dict(ck.get("train_info") or {})
    info.setdefault("checkpoint", checkpoint.name)
    if ck.get("gen_ema"):
        info.setdefault("weights", "EMA of the generator")
    return save(gen, out, dtype=dtype, variant=cfg.variant, ablation=gc.get("ablation", "none"), train_info=info)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Export a training checkpoint to the Rust weights format "
                                             "(headmotion-weights version 1, docs/SPEC.md section 7).")
    ap.add_argument("checkpoint", help="training checkpoint (.pt) written by training.train")
    ap.add_argument("out", help="output weights file (.safetensors)")
    ap.add_argument("--f16", action="store_true", help="store tensors as float16 (half the size)")
    args = ap.parse_args(argv)
    try:
        meta = export_checkpoint(args.checkpoint, args.out, "f16" if args.f16 else "f32")
    except (ExportError, model_config.ModelConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    size = Path(args.out).stat().st_size
    print(f"wrote {args.out} ({size / 1024:.0f} KiB): {meta['kind']} {meta['variant']} ablation={meta['ablation']} "
          f"config={meta['config']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
