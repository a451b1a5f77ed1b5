"""Issue 27: per state coordinate, how fast the generated state changes against real people (role: the check
behind the moments-loss diagnosis in reports/issue27/session4.md F).

``python scripts/issue27_moments_check.py``: 16 test references x 2 seeds, 30 s of PyTorch generation per model
(the shipped SUHMo-RNN and runs/issue27/cand/twospeed-1989.safetensors, exported from
checkpoints-shared/twospeed-s1-snapshots/it001989.pt with ``python -m training.export``), every frame encoded
into the semantic state relative to its frame 0. Prints the RMS per-frame change per coordinate as a ratio to
the train people's (pieces > 4 s, each piece weighing the same), its mean over all coordinates (what the training
log's ``ratio_speed`` reports, ``losses.Moments``) and the landmark speed ratio (``metrics.speed_stats``, what the
evaluation measures).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from training import data, export, metrics, models  # noqa: E402
from training import evaluate as EV  # noqa: E402
from training import state as S  # noqa: E402

MODELS = {"suhmo-rnn (twoleak)": "assets/models/suhmo-rnn.safetensors",
          "twospeed": "runs/issue27/cand/twospeed-1989.safetensors"}


def normalised(p) -> np.ndarray:
    """A real piece in model space, (T, 136) float64."""
    return data.normalise(p.landmarks, data.fit_norm(p.landmarks[0])).reshape(len(p), -1).astype(np.float64)


def ms_change(fm: S.FaceModel, seqs) -> np.ndarray:
    """Mean square of the per-frame state change per coordinate (D,), each sequence weighing the same."""
    out = []
    for x in seqs:
        s = fm.encode_seq(x[None])[0]
        out.append(((s[1:] - s[:-1]) ** 2).mean(0))
    return np.mean(out, 0)


def speed(seqs) -> float:
    """Mean landmark speed in IOD per frame, each sequence weighing the same."""
    return float(np.mean([metrics.speed_stats(x.reshape(1, len(x), 68, 2))["speed"][0] for x in seqs]))


def main() -> int:
    torch.set_num_threads(1)
    real = EV.load_real(None, None)
    fm = S.FaceModel.load()
    train = [normalised(p) for p in real.train if len(p) > 100]
    test = [normalised(p) for p in real.test if len(p) > 100]
    refs = np.stack([p[0] for p in test[:16]])
    ms_train = ms_change(fm, train)
    print(f"pieces train/test {len(train)}/{len(test)}; landmark speed train {speed(train):.4f} test {speed(test):.4f}")
    for name, path in MODELS.items():
        gen = export.load(path)
        g = list(models.generate(gen, np.repeat(refs, 2, 0), 750, None, 100).astype(np.float64))
        ratio = np.sqrt(ms_change(fm, g) / ms_train)
        print(f"{name}: landmark speed {speed(g):.4f} = {speed(g) / speed(train):.2f}x train, "
              f"{speed(g) / speed(test):.2f}x test")
        print("  RMS-change ratio to the train people: pose x, y, log-scale, roll", np.round(ratio[:4], 2),
              "| modes 1-8", np.round(ratio[4:12], 2), f"| modes 9-24 median {np.median(ratio[12:]):.2f}")
        print(f"  mean over all {len(ratio)} coordinates (as the training log's ratio_speed): {ratio.mean():.2f}; "
              f"moments-loss speed term (mean squared log ratio): {np.mean(np.log(ratio) ** 2):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
