"""Issue 27 item 7: the SUHMo-Transformer's first 40 frames. Does a window filled before frame 1 help?

The shipped Transformer (context 64 tokens) is trained mostly on persistent streams whose window is full;
at inference its window starts with the pair's single start token. This scores the first 40 generated
frames (``evaluate report --quick`` settings: test split, N 250, R 3) with the pair observed 1 (today), 8,
32 or 64 times before frame 1 (``training.models.generate(prefill=P)``: the still start teacher forced),
the shipped SUHMo-RNN beside it (1 and 32) as a control.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/issue27_onset.py --out reports/issue27/onset
"""
import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from training import evaluate as E  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="reports/issue27/onset")
    ap.add_argument("--prefill", type=int, nargs="+", default=[1, 8, 32, 64])
    ap.add_argument("--replicates", type=int, default=3)
    args = ap.parse_args()
    specs = [f"suhmo-transformer-p{p}=assets/models/suhmo-transformer.safetensors@prefill={p}" for p in args.prefill]
    specs += [f"suhmo-rnn-p{p}=assets/models/suhmo-rnn.safetensors@prefill={p}" for p in (1, 32)]
    return E.main(["report", "--quick", "--frames", "40", "--replicates", str(args.replicates), "--baselines",
                   "static,procedural", "--out", args.out, "--device", "cpu", "--models", *specs])


if __name__ == "__main__":
    raise SystemExit(main())
