#!/usr/bin/env bash
# Short pipeline runs of every crate model kind in the semantic state (issue 14: every kind trains, exports
# v2 and runs in the crate, the CLI and the viewer). Not a quality run: motion quality is issue 16's job.
# Usage: bash scripts/train_semantic_short.sh [MINUTES_PER_RUN]   (default 6; runs/ holds checkpoints,
# a rerun resumes each run where it stopped).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
m="${1:-6}"
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
py=.venv/bin/python
run() {  # NAME then train flags
  local name="$1"; shift
  local out="runs/semantic-short/$name"
  local resume=()
  [ -f "$out/last.pt" ] && resume=(--resume)
  "$py" -m training.train "$@" --state semantic --minutes "$m" --val-every 100 --val-n 128 --out "$out" \
    --no-progress "${resume[@]}"
  "$py" -m training.ship "$out" "$name-semantic"
}
run suhmo-rnn --kind suhmo-rnn --variant gan
run suhmo-transformer --kind suhmo-transformer --variant gan
run l2-only --kind suhmo-rnn --variant l2
run delta --kind suhmo-rnn --variant delta
