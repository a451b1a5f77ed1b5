"""Starting a run's networks from a checkpoint or a weights file (``training.train --init-from``).

A run's checkpoint gives G, its EMA and the Ds (``--init-fresh-d``: G alone; ``--init-optim``: the Adam states
too); a shipped weights file gives G, its standardisation unfolded from the file (the Ds start fresh, see
``--d-warmup``). Latent input columns the source lacks start at zero (:func:`transfer_generator`).
"""
from __future__ import annotations

import json
from pathlib import Path

import torch

from training import export, generators, model_config
from training.train_config import TrainError, load_checkpoint


def _grow(old: torch.Tensor, new: torch.Tensor, at: int) -> torch.Tensor:
    """``old`` weights into the shape of ``new``: the columns from ``at`` on move right by the width
    difference and the inserted columns are zero (a new input the old network never read)."""
    if old.shape == new.shape:
        return old
    if old.dim() != 2 or new.dim() != 2 or old.shape[0] != new.shape[0] or new.shape[1] < old.shape[1]:
        raise TrainError(f"cannot grow a {tuple(old.shape)} weight into {tuple(new.shape)}")
    extra = new.shape[1] - old.shape[1]
    out = torch.zeros_like(new)
    out[:, :at] = old[:, :at]
    out[:, at + extra:] = old[:, at:]
    return out


def transfer_generator(gen: generators.Generator, old: dict) -> list[str]:
    """Load a generator state ``old`` into ``gen``, growing the input layers by the latent columns
    ``gen`` has and ``old`` lacks (SPEC 9.7: the latent follows ``[S, V]`` in every step input); spectral
    norm's right vector gets zeros there too, so the grown generator computes what the old one did.
    Returns the names that were grown."""
    cfg = gen.cfg
    new = gen.state_dict()
    inserts = {"lstm.weight_ih": 2 * cfg.width, "embed.weight": 2 * cfg.width,
               "out.fc1.parametrizations.weight.original": cfg.hidden + 2 * cfg.width,
               "out.fc1.weight": cfg.hidden + 2 * cfg.width}
    state, grown = {}, []
    for k, v in new.items():
        if k not in old:
            raise TrainError(f"--init-from: the checkpoint has no {k}: it is another kind of model")
        o = old[k]
        if o.shape != v.shape:
            sn_v = k.replace(".parametrizations.weight.0._v", ".parametrizations.weight.original")
            if k in inserts:
                o = _grow(o, v, inserts[k])
                grown.append(k)
            elif k.endswith("._v") and sn_v in inserts:
                # spectral norm's right singular vector: zero on the new columns keeps sigma's estimate
                o = _grow(o[None], v[None], inserts[sn_v])[0]
            else:
                raise TrainError(f"--init-from: {k} is {tuple(o.shape)} there, {tuple(v.shape)} here: "
                                 "only latent input columns can be added")
        state[k] = o
    gen.load_state_dict(state)
    return grown


def generator_state_from_weights(gen: generators.Generator, path: str) -> dict:
    """The state dict of ``gen`` (a training generator: spectral norm, data standardisation) that computes
    what the exported weights file ``path`` computes. The file folds the standardisation and ``W / sigma``
    into its tensors (SPEC 4); its metadata keeps the standardisation (``standardisation_folded``), so the
    buffers are set from it and the tensors unfolded (:meth:`generators.Generator.unfold_io`); each spectral-norm
    ``original`` takes the unfolded weight, whose largest singular value is 1, so the norm leaves it as it
    is once the power iteration has converged (:func:`settle_spectral_norm`). The face model comes from
    the file. Raises :class:`TrainError` naming the fix when the file is another kind of model."""
    from training import export
    try:
        shipped, meta = export.load_with_meta(path)
    except export.ExportError as e:
        raise TrainError(f"--init-from: {e}") from e
    if shipped.cfg.kind != gen.cfg.kind or shipped.cfg.output != gen.cfg.output or shipped.cfg.state != gen.cfg.state:
        raise TrainError(f"--init-from {path}: a {shipped.cfg.kind} ({shipped.cfg.output}, {shipped.cfg.state} "
                         f"state) file, the run trains a {gen.cfg.kind} ({gen.cfg.output}, {gen.cfg.state}): pass "
                         "the matching --kind/--variant/--state")
    try:
        io = json.loads(meta.get("train", "{}")).get("standardisation_folded")
    except json.JSONDecodeError:
        io = None
    src = {k: v.clone() for k, v in shipped.state_dict().items()}
    with torch.no_grad():
        if io is None:                                             # trained without standardisation
            for key in generators.IO_BUFFERS:
                getattr(gen, key).fill_(0.0 if key == "io_shift" else 1.0)
        elif gen.cfg.semantic:
            d = gen.cfg.width
            gen.set_io_vectors(torch.tensor(io["shift"] + [0.0] * d), torch.tensor(io["state_std"] + io["vel_std"]),
                               torch.tensor(io["out_std"]))
        else:
            gen.set_io(io["pos_centre"], io["pos_std"], io["vel_std"], io["out_std"])
    try:
        gen.unfold_io(src)
    except (model_config.ModelConfigError, KeyError) as e:
        raise TrainError(f"--init-from {path}: {e}") from e
    state = {}
    for k, v in gen.state_dict().items():
        plain = k.replace(".parametrizations.weight.original", ".weight")
        if k.split(".")[-1] in generators.IO_BUFFERS or ".parametrizations.weight.0._" in k:
            state[k] = v                         # the standardisation set above; power iteration settled later
        elif plain in src:
            state[k] = src[plain]                # without the latent columns it lacks: transfer_generator
        else:
            raise TrainError(f"--init-from {path}: the file has no tensor for {k}: it was made with other sizes "
                             "(--preset) or another recipe")
    return state


def settle_spectral_norm(gen: torch.nn.Module, iterations: int = 50) -> None:
    """Run the spectral-norm power iteration of every parametrised weight until its vectors converge."""
    was = gen.training
    gen.train()
    with torch.no_grad():
        for m in gen.modules():
            if torch.nn.utils.parametrize.is_parametrized(m, "weight"):
                for _ in range(iterations):
                    m.weight
    gen.train(was)


def init_from(trainer: "Trainer", path: str) -> str:
    """Start ``trainer`` from the networks of checkpoint ``path`` (``--init-from``): a run's checkpoint
    (G, its EMA and the Ds), or a shipped weights file (G and its EMA; the Ds start fresh, see
    ``--d-warmup``)."""
    if path.endswith(".safetensors"):
        nets = [trainer.gen] + ([trainer.ema.model] if trainer.ema is not None else [])
        grown = []
        for net in nets:
            state = generator_state_from_weights(net, path)
            grown = transfer_generator(net, state)
            settle_spectral_norm(net)
        note = f"generator from the weights file {path} (the discriminators fresh)"
        return note + (f", latent columns added to {', '.join(grown)}" if grown else "")
    ck = load_checkpoint(Path(path))
    grown = transfer_generator(trainer.gen, ck["gen"])
    if trainer.ema is not None:
        transfer_generator(trainer.ema.model, ck.get("gen_ema", ck["gen"]))
        trainer.ema.n = int(ck.get("ema_n", 0))
    fresh_d = trainer.cfg.init_fresh_d
    if trainer.ds is not None and ck.get("d") and not fresh_d:
        try:
            trainer.ds.load_state_dict(ck["d"])
        except RuntimeError as e:
            raise TrainError(f"--init-from: the discriminators do not match ({e}); use the same recipe") from e
    note = f"{'the generator' if fresh_d else 'networks'} from {path} (iteration {ck.get('iter')})"
    if fresh_d:
        note += " (the discriminators fresh)"
    if trainer.cfg.init_optim:
        note += ", " + _init_optimisers(trainer, ck, grown)
    return note + (f", latent columns added to {', '.join(grown)}" if grown else "")


def _init_optimisers(trainer: "Trainer", ck: dict, grown) -> str:
    """``--init-optim``: the Adam states of checkpoint ``ck`` (a branching point such as
    ``checkpoints-shared/rnn-warmup.pt``: G, D, EMA and optimisers after a D warm-up), so every arm branched
    from it continues the same optimiser moments. A network whose parameters changed shape (grown latent
    columns, another recipe's Ds) keeps a fresh optimiser; the note says which were taken."""
    taken = []
    opt = ck.get("opt") or {}
    pairs = [("g", trainer.opt_g, not grown), ("d", trainer.opt_d,
                                              trainer.ds is not None and bool(ck.get("d")) and not trainer.cfg.init_fresh_d)]
    for name, o, fits in pairs:
        if o is None or not fits or not opt.get(name):
            continue
        try:
            o.load_state_dict(opt[name])
        except (ValueError, RuntimeError, KeyError):
            continue
        taken.append(name.upper())
    for o, lr in ((trainer.opt_g, trainer.cfg.lr_g), (trainer.opt_d, trainer.cfg.lr_d)):
        for g in (o.param_groups if o is not None else []):
            g["lr"] = lr     # the learning rates are this run's, not the checkpoint's
    return f"optimiser states of {', '.join(taken) or 'none'} taken"
