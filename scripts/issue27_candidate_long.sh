#!/usr/bin/env bash
# Issue 27 item 8 (preliminary): long streams on the test split (16 references x 2 seeds, minutes 1, 10, 30
# and 60, PyTorch generation, the band rule of METRICS.md) for a candidate with the slow layer in the loop,
# the same candidate with the layer off (@slow=0), the slow layer alone on a still face and the shipped
# SUHMo-RNN. Candidate files are exported into runs/issue27/cand/ (ignored; commands in the report):
#   python -m training.export checkpoints-shared/slow-s1-snapshots/it001250.pt runs/issue27/cand/slow-s1-1250.safetensors
#   python -m training.slow attach assets/models/suhmo-rnn.safetensors runs/issue27/cand/slow-alone.safetensors --static
# Usage: bash scripts/issue27_candidate_long.sh CANDIDATE.safetensors OUT [extra evaluate-long flags]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
cand="$1"; out="$2"; shift 2
exec .venv/bin/python -m training.evaluate long --python \
  --models "candidate=$cand" "candidate-noslow=$cand@slow=0" slow-alone=runs/issue27/cand/slow-alone.safetensors \
           suhmo-rnn=assets/models/suhmo-rnn.safetensors \
  --baselines static,procedural --out "$out" "$@"
