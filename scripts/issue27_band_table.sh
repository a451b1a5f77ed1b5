#!/usr/bin/env bash
# Issue 27 item 1: the shipped SUHMo-RNN and the reference rows judged by the band rule of METRICS.md
# (median stream inside the real people's interquartile range), 16 test references x 2 seeds, minutes 1, 10,
# 30 and 60. The crate models run in PyTorch (--python: this machine has no built headmotion CLI; no bound
# count then; the Transformer is left out: in PyTorch its 60-min streams took over 30 min and were stopped). The default data: ../shared/data + ../shared/data-long (the 6 long-clip people join the band
# reference as train people). One thread.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
exec .venv/bin/python -m training.evaluate long --python \
  --models suhmo-rnn=assets/models/suhmo-rnn.safetensors \
  --baselines static,procedural --out reports/issue27/band-rule "$@"
