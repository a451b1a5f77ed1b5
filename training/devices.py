"""Where training runs: the device (``--device auto|cpu|cuda``) and, under ``torchrun``, the process group.

Device: :func:`resolve` turns the flag into a ``torch.device``; ``auto`` is CUDA when PyTorch sees a GPU,
else the CPU (so the CPU stays the default on a machine without one), and ``cuda`` without a GPU is an
error that names the fix. Under ``torchrun`` each process takes the GPU of its ``LOCAL_RANK``.

Several processes (``torchrun --nproc_per_node N -m training.train ...``): :func:`init_from_env` joins the
process group that ``torchrun`` describes in the environment (``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``,
``MASTER_ADDR``/``MASTER_PORT``), with NCCL on CUDA and gloo on the CPU. Every rank builds the same
networks (rank 0's weights and buffers are broadcast once, :func:`broadcast`, as
``DistributedDataParallel`` does in its constructor), draws its own data stream (seed + rank) and, after
every backward, :func:`average_gradients` all-reduces the gradients of the network being updated (one
flat collective per update) before the clip and the optimiser step, so the ranks stay bit-identical.

Why not ``DistributedDataParallel`` around each network: DDP synchronises gradients through hooks armed
by the wrapped module's ``forward``, while the generator is stepped manually (``Generator.begin`` /
``Stream.advance``, and the long-horizon cohorts keep streams alive across iterations), the
discriminators are called several times per update (real, fake, slow window), and the lazy R1 penalty
needs a double backward, which DDP does not support. Averaging the gradients explicitly with
``torch.distributed.all_reduce`` is the same collective DDP runs (without its bucketing overlap, which
matters little at these model sizes) and works for every path of ``training.train`` unchanged. The rule
for a parameter that has no gradient on some ranks is DDP's: zeros from those ranks in the average; a
parameter with no gradient on any rank keeps ``grad = None`` (so Adam leaves it alone, as on one process).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

DEVICES = ("auto", "cpu", "cuda")


class DeviceError(ValueError):
    """A device or process setting that cannot work; the message names the fix."""


def resolve(name: str) -> torch.device:
    """``auto`` | ``cpu`` | ``cuda`` -> the device of this process (``cuda:LOCAL_RANK`` under torchrun)."""
    if name not in DEVICES:
        raise DeviceError(f"unknown --device {name!r}: use one of {', '.join(DEVICES)}")
    has_cuda = torch.cuda.is_available()
    if name == "cuda" and not has_cuda:
        why = ("this PyTorch build has no CUDA support" if torch.version.cuda is None
               else "PyTorch sees no CUDA GPU on this machine (torch.cuda.is_available() is False)")
        raise DeviceError(f"--device cuda: {why}; use --device cpu, or --device auto to take a GPU only when "
                          "there is one")
    if name == "cpu" or not has_cuda:
        return torch.device("cpu")
    local = int(os.environ.get("LOCAL_RANK", "0"))
    count = torch.cuda.device_count()
    if local >= count:
        raise DeviceError(f"process with LOCAL_RANK {local} but this machine has {count} GPU(s): start torchrun "
                          f"with --nproc_per_node {count} or fewer, or pass --device cpu")
    torch.cuda.set_device(local)
    return torch.device("cuda", local)


# --------------------------------------------------------------------------------------------------
# several processes
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Ranks:
    """This process's place in the group (``rank 0 of 1`` without torchrun)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        """Rank 0: the one process that writes checkpoints, logs, plots and exports."""
        return self.rank == 0

    @property
    def on(self) -> bool:
        """More than one process: gradients are averaged, stop decisions agreed."""
        return self.world > 1


def current() -> Ranks:
    if dist.is_available() and dist.is_initialized():
        return Ranks(dist.get_rank(), dist.get_world_size())
    return Ranks()


def init_from_env(device: torch.device) -> Ranks:
    """Join the process group described by torchrun's environment (once; a group that is already
    initialised, as in tests, is used as it is). Without ``WORLD_SIZE`` > 1: one process, no group."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        if not dist.is_available():
            raise DeviceError("WORLD_SIZE > 1 but this PyTorch build has no torch.distributed: run one process")
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return current()


def shutdown() -> None:
    """Leave the process group (the end of a torchrun process)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def broadcast(*modules: torch.nn.Module | None) -> None:
    """Rank 0's parameters and buffers into every rank (in place)."""
    for m in modules:
        if m is None:
            continue
        for t in list(m.parameters()) + list(m.buffers()):
            dist.broadcast(t.data, 0)


def average_gradients(params, ok: bool = True) -> bool:
    """Average ``.grad`` of ``params`` over the ranks with one all-reduce (see the module doc for the rule
    on missing gradients). ``ok = False``: this rank's loss was not finite (it ran no backward); then
    every rank gets False and must skip the update, so the ranks stay in step. Returns True when every
    rank was ok."""
    params = list(params)
    dev = params[0].device
    parts = [torch.zeros(p.numel(), device=dev, dtype=torch.float32) if p.grad is None
             else p.grad.reshape(-1).float() for p in params]
    flags = [torch.ones(1, device=dev) if p.grad is not None else torch.zeros(1, device=dev) for p in params]
    flags.append(torch.zeros(1, device=dev) if ok else torch.ones(1, device=dev))     # "a rank was bad"
    buf = torch.cat(parts + flags)
    dist.all_reduce(buf)
    n = buf.numel() - len(flags)
    counts = buf[n:].tolist()                                        # the one device->host read
    if counts[-1] > 0:
        for p in params:
            p.grad = None
        return False
    buf = buf[:n] / dist.get_world_size()
    o = 0
    for p, c in zip(params, counts):
        k = p.numel()
        p.grad = buf[o:o + k].view_as(p).to(p.dtype) if c > 0 else None
        o += k
    return True


def any_rank(flag: bool, device: torch.device) -> bool:
    """True on every rank when ``flag`` is True on any rank (the wall-clock stop, decided together)."""
    t = torch.ones(1, device=device) if flag else torch.zeros(1, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def gather(obj) -> list:
    """``obj`` of every rank, in rank order (pickled; for the checkpoint's per-rank RNG states)."""
    out = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def weight_spread(*modules: torch.nn.Module | None) -> float:
    """Largest ``|w - w_rank0|`` over every floating-point parameter and buffer of ``modules`` on any
    rank: 0.0 when the ranks hold identical weights (checked at the end of a multi-process run)."""
    flat = torch.cat([t.detach().reshape(-1).float() for m in modules if m is not None
                      for t in m.state_dict().values() if t.is_floating_point()])
    ref = flat.clone()
    dist.broadcast(ref, 0)
    d = (flat - ref).abs().nan_to_num(nan=float("inf")).max().reshape(1)
    dist.all_reduce(d, op=dist.ReduceOp.MAX)
    return float(d.item())
