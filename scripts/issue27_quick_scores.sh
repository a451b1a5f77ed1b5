#!/usr/bin/env bash
# Issue 27: the arms' comparison score, the long-stream quick score of scripts/select_checkpoint.py (val
# people, 8 references x 2 seeds, minutes 1 and 10, the band rule of METRICS.md) on the last 3 EMA
# checkpoints of a run, and their mean. The candidates come from the committed checkpoints-shared/ (a fresh
# clone has no runs/): NAME=rnn-warmup scores the branching point (its generator is the shipped SUHMo-RNN);
# NAME=control-sSEED the control arm's last 3 snapshots. Crate models run in PyTorch (--python).
# Usage: bash scripts/issue27_quick_scores.sh NAME...
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
for name in "$@"; do
  tmp=runs/issue27-select              # ignored; a stable name for the reports
  rm -rf "${tmp:?}/$name"
  mkdir -p "$tmp/$name/snapshots"
  case "$name" in
    rnn-warmup) cp checkpoints-shared/rnn-warmup.pt "$tmp/$name/snapshots/it000200.pt" ;;
    *) cp checkpoints-shared/"$name"-snapshots/*.pt "$tmp/$name/snapshots/" ;;
  esac
  .venv/bin/python scripts/select_checkpoint.py "$tmp/$name" --last 3 --python \
      --out "reports/training/issue27/select-$name"
done
