"""Issue 27 item 5: does the mode origin change the motion? The long-stream quick score of the shipped
SUHMo-RNN today and with ``mode_origin`` 0.5 and 1 (role: the motion-quality check of the fix).

``python scripts/issue27_unusual_longeval.py [--out reports/issue27/unusual-faces/longeval]``;
``--full --out reports/issue27/unusual-faces/longeval-60``: minutes 1, 10, 30, 60, today and 0.5 only.

The long-stream evaluation (``training.longeval``, METRICS.md) in its quick form: 16 real_test references x 2
seeds, minutes 1 and 10, PyTorch reference inference (``models.generate`` with the default ``NoiseSettings``
and the option), judged against real_test with real_val as the floor row, the band rule against every real
person with pieces of >= 10 s. Writes ``long.md`` / ``long.json`` / ``long_metrics.png``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from training import export, models  # noqa: E402
from training import evaluate as EV  # noqa: E402
from training import long_report  # noqa: E402
from training import longeval as LE  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "reports" / "issue27" / "unusual-faces" / "longeval"))
    ap.add_argument("--full", action="store_true", help="minutes 1, 10, 30 and 60 (the full evaluation), rows "
                    "today and mode_origin 0.5 only")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    gen = export.load(str(ROOT / "assets" / "models" / "suhmo-rnn.safetensors"))
    settings = models.NoiseSettings()

    def rnn(m):
        def run(refs, n, seed):
            return models.generate(gen, np.asarray(refs, np.float32), int(n), settings, seed, mode_origin=m)
        return run

    rows = [LE.python_source("suhmo-rnn", "model", rnn(0.0), None, {"about": "shipped, PyTorch"}, batch_refs=True),
            LE.python_source("suhmo-rnn mode_origin 0.5", "model", rnn(0.5), None, {"about": "issue 27 item 5"},
                             batch_refs=True),
            LE.python_source("suhmo-rnn mode_origin 1", "model", rnn(1.0), None, {"about": "issue 27 item 5"},
                             batch_refs=True)]
    if args.full:
        rows = rows[:2]
    real = EV.load_real(None, None)
    frozen, _ = EV.load_frozen(lambda: real)
    st = (LE.LongSettings(minutes=LE.MINUTES, references=16, seeds=2, python_minutes=60) if args.full else
          LE.LongSettings(minutes=LE.QUICK_MINUTES, references=16, seeds=2, quick=True))
    result = LE.run(rows, real.test, real.val, frozen, st, band_pieces=real.every(), outside_people=real.outside_train())
    info = {"command": "python scripts/issue27_unusual_longeval.py" + (" --full --out " + args.out if args.full else ""), "test_data": "the test split",
            "frozen_sha256": LE.M.sha256_file(EV.FROZEN_PATH), "cli": "none (PyTorch)", "python": True}
    long_report.write_report(Path(args.out), result, info, None)
    print(f"wrote {args.out}/long.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
