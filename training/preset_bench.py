"""``python -m training.preset_bench --bench``: times a generator's forward+backward (32 pairs x 45
steps, 1 thread) per size, the measurement the ``cpu`` presets of ``training.model_config.PRESETS`` were
chosen by.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from training.model_config import N_COORDS, PRESETS, GenConfig
from training.generators import build_generator, count_params


def bench(cfg: GenConfig, pairs: int = 32, steps: int = 45, observed: int = 5, repeats: int = 3) -> float:
    """Minimum seconds (robust to a shared machine) of one G forward+backward on ``pairs`` pairs and ``steps`` frames (``observed``
    teacher-forced) on the current torch thread count."""
    torch.manual_seed(0)
    gen = build_generator(cfg)
    frames = 0.5 + 0.1 * torch.randn(2 * pairs, observed, N_COORDS)
    vel0 = 0.01 * torch.randn(2 * pairs, N_COORDS)
    times = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        out = gen(frames, vel0, steps - observed)
        (out["pos"].square().mean() + out["recon"].square().mean()).backward()
        times.append(time.perf_counter() - t0)
        gen.zero_grad(set_to_none=True)
    return float(np.min(times[1:]))


def main(argv=None):
    ap = argparse.ArgumentParser(description="Time generator forward+backward per size (the preset choice).")
    ap.add_argument("--bench", action="store_true", help="run the timing table (the only action)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as the presets assume)")
    ap.add_argument("--pairs", type=int, default=32, help="pairs per batch (default 32)")
    ap.add_argument("--steps", type=int, default=45, help="frames per sequence (default 45 = 5 + 40)")
    args = ap.parse_args(argv)
    if not args.bench:
        ap.print_help()
        return
    torch.set_num_threads(max(1, args.threads))
    sizes = [
        ("suhmo-rnn", PRESETS["suhmo-rnn"]["tiny"]), ("suhmo-rnn", {"hidden": 64, "mlp": 64}),
        ("suhmo-rnn", {"hidden": 128, "mlp": 128}), ("suhmo-rnn", {"hidden": 192, "mlp": 192}),
        ("suhmo-rnn", {"hidden": 256, "mlp": 256}), ("suhmo-rnn", {"hidden": 384, "mlp": 384}),
        ("suhmo-transformer", {k: v for k, v in PRESETS["suhmo-transformer"]["tiny"].items() if k != "context"}),
        ("suhmo-transformer", {"embed": 64, "layers": 2, "heads": 4, "ff": 128, "head_hidden": 128}),
        ("suhmo-transformer", {"embed": 96, "layers": 3, "heads": 4, "ff": 192, "head_hidden": 192}),
        ("suhmo-transformer", {"embed": 128, "layers": 3, "heads": 4, "ff": 256, "head_hidden": 256}),
        ("suhmo-transformer", {"embed": 128, "layers": 4, "heads": 4, "ff": 256, "head_hidden": 256}),
    ]
    print(f"G forward+backward, {args.pairs} pairs x {args.steps} frames, {torch.get_num_threads()} thread(s)")
    print(f"{'kind':<18} {'sizes':<58} {'params':>9} {'seconds':>8}")
    for kind, s in sizes:
        cfg = GenConfig(kind=kind, **s)
        sec = bench(cfg, args.pairs, args.steps)
        print(f"{kind:<18} {str(s):<58} {count_params(build_generator(cfg)):>9} {sec:>8.3f}", flush=True)


if __name__ == "__main__":
    main()
