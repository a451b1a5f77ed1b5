"""Issue 27 item 7: per 10-frame block, the mean landmark speed and centroid displacement of the first 80
generated frames (64 test references, seed 1) of both shipped SUHMo models against real test pieces.
`OMP_NUM_THREADS=1 .venv/bin/python scripts/issue27_onset_speed.py`"""
import sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import numpy as np, json, torch
from training import export, models, data
torch.set_num_threads(1)
pieces = data.load_pieces(None, split="test")
rng = np.random.default_rng(0)
refs = []
for i in range(64):
    p = pieces[rng.integers(len(pieces))]
    refs.append(data.normalise(p.landmarks[:1], data.fit_norm(p.landmarks[0])).reshape(-1))
refs = np.array(refs, np.float32)
# real speeds: first 80 frames of pieces
real = []
for p in pieces:
    if len(p) >= 81:
        x = data.normalise(p.landmarks[:81], data.fit_norm(p.landmarks[0])).reshape(81, -1)
        real.append(np.linalg.norm(np.diff(x.reshape(81, 68, 2), axis=0), axis=-1).mean(-1))
real = np.array(real).mean(0)
for name in ("suhmo-rnn", "suhmo-transformer"):
    g = export.load(f"assets/models/{name}.safetensors")
    x = models.generate(g, refs, 80, seed=1)
    full = np.concatenate([refs[:, None], x], 1).reshape(64, 81, 68, 2)
    sp = np.linalg.norm(np.diff(full, axis=1), axis=-1).mean((0, 2))
    c = full.mean(2)                         # centroid
    print(name, "speed by 10-frame block", np.round(sp.reshape(8, 10).mean(1) * 1e3, 2))
    print(name, "centroid |d| from start by block", np.round(np.linalg.norm(c - c[:, :1], axis=-1).mean(0).reshape(-1)[1:].reshape(8, 10).mean(1) * 1e3, 1))
print("real speed by block", np.round(real.reshape(8, 10).mean(1) * 1e3, 2))
