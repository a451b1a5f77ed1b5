"""Issue 27: the fitted slow layer (training.slow) added open loop to the shipped SUHMo-RNN, judged by the
band rule on the VAL people (no test data: nothing is chosen here, but the gains come from the train fit).

``python scripts/issue27_slow_open_loop.py [--out reports/issue27/slow-layer/open-loop]``

Rows (8 val references x 2 seeds, minutes 1 and 10, as the checkpoint selection's quick score):
- ``suhmo-rnn``: the shipped model as it is (PyTorch reference inference);
- ``suhmo-rnn + slow xG``: its frames encoded into the semantic state (relative to the reference's pose), the
  slow layer's output (VAR(2) fit of ``training.slow`` on the train people, seed = stream) times G added to
  the pose and the first 8 modes, passed through the state bound (knees at the measured real range), decoded
  with the reference's identity: an open-loop version of item 3 with no training;
- ``slow xG on a static face``: the same layer on the reference frame repeated (what the layer alone adds).
G = 1 (the fit: the mean person) and the median gain of the fit's report (the median train person).
The share of frames on which the bound engages is printed per row (``bound_engaged`` in long.json).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from training import data, export, models, slow  # noqa: E402
from training import evaluate as EV  # noqa: E402
from training import long_report  # noqa: E402
from training import longeval as LE  # noqa: E402
from training import state as S  # noqa: E402


def add_slow(frames: np.ndarray, refs: np.ndarray, model: slow.VarModel, gain: float, seed: int, fm) -> tuple:
    """frames (N, T, 136), refs (N, 136) normalised -> frames with the layer added, share of bound engagement."""
    t = fm.torch()
    x = torch.from_numpy(np.asarray(frames, np.float64))
    r = torch.from_numpy(np.asarray(refs, np.float64))
    rp = S.pose(r, t["mean"])[:, None]
    s = S.encode(x, rp, t["mean"], t["basis"])
    z = torch.from_numpy(slow.simulate(model, x.shape[1], x.shape[0], seed=seed, gain=gain))
    s = s.clone()
    s[..., :z.shape[-1]] += z
    sb, eng = S.bound_state(s, torch.zeros(s.shape[-1], dtype=s.dtype), t["lo"], t["hi"], t["margin"])
    ident = S.identity(r, t["mean"], t["basis"])[:, None]
    return S.decode(sb, rp, ident, t["basis"]).numpy().astype(np.float32), float(eng.double().mean())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "reports" / "issue27" / "slow-layer" / "open-loop"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    fm = S.FaceModel.load()
    tr = slow.piece_states(data.load_pieces(None, split="train"), fm)
    model = slow.fit_var(slow.slow_series(tr), names=slow.signal_names())
    g_med = json.loads((ROOT / "reports" / "issue27" / "slow-layer" / "slow.json").read_text())["median_gain"]
    gen = export.load(str(ROOT / "assets" / "models" / "suhmo-rnn.safetensors"))
    settings = models.NoiseSettings()
    engaged: dict = {}

    def rnn(refs, n, seed):
        torch.manual_seed(seed)
        return models.generate(gen, np.asarray(refs, np.float32), int(n), settings, seed)

    def with_slow(gain, base):
        def run(refs, n, seed):
            fr, e = add_slow(base(refs, n, seed), refs, model, gain, seed, fm)
            engaged.setdefault(gain if base is rnn else -gain, []).append(e)
            return fr
        return run

    def static(refs, n, seed):
        return np.repeat(np.asarray(refs, np.float32)[:, None], n, 1)

    rows = [LE.python_source("suhmo-rnn", "model", rnn, None, {"about": "shipped, PyTorch"}, batch_refs=True)]
    for g in (1.0, g_med):
        rows.append(LE.python_source(f"suhmo-rnn + slow x{g:.2f}", "model", with_slow(g, rnn), None,
                                     {"about": "slow layer added open loop"}, batch_refs=True))
        rows.append(LE.python_source(f"slow x{g:.2f} on a static face", "baseline", with_slow(g, static), None,
                                     {"about": "the layer alone"}, batch_refs=True))
    real = EV.load_real(None, None)
    frozen, _ = EV.load_frozen(lambda: real)
    st = LE.LongSettings(minutes=LE.QUICK_MINUTES, references=8, seeds=2, quick=True)
    result = LE.run(rows, real.val, real.test, frozen, st, floor_name="real (test vs val)",
                    band_pieces=real.every(), outside_people=real.outside_train())
    for src in rows:
        name = src.name
        for key, v in engaged.items():
            g = abs(key)
            if name == (f"suhmo-rnn + slow x{g:.2f}" if key > 0 else f"slow x{g:.2f} on a static face"):
                for m in result["rows"][name]["minutes"].values():
                    m["bound_engaged"] = float(np.mean(v))
    info = {"command": "python scripts/issue27_slow_open_loop.py", "test_data": "the val split (judged people)",
            "frozen_sha256": LE.M.sha256_file(EV.FROZEN_PATH), "cli": "none (PyTorch)", "python": True}
    long_report.write_report(Path(args.out), result, info, None)
    print(f"wrote {args.out}/long.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
