#!/usr/bin/env bash
# Issue 16, round 3: the round-2 latent recipe (scripts/train_round2.sh: no pose jitter on the D inputs, 8 latent
# channels every 0.8 s) started from the shipped round-1 weights files instead of round-1 checkpoints, which a
# fresh clone does not have: G and its EMA come from assets/models/KIND.safetensors (standardisation unfolded,
# latent columns at zero), the discriminators start fresh and train alone for the first 200 iterations
# (--d-warmup), so G's first gradients come from Ds that already tell its windows from real ones.
# Each run resumes from runs/round3/NAME/last.pt when it exists. Usage: bash scripts/train_round3.sh NAME MINUTES
#   NAME: rnn-latent | transformer-latent | rnn-latent-moments (the same plus --w-moments 2)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
name="$1"; minutes="$2"
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
out="runs/round3/$name"
if [ -f "$out/last.pt" ]; then
  exec .venv/bin/python -m training.train --out "$out" --resume --minutes "$minutes" --no-progress --lr-d 4e-4
fi
case "$name" in
  rnn-*) kind=suhmo-rnn ;;
  transformer-*) kind=suhmo-transformer ;;
  *) echo "usage: $0 rnn-latent|transformer-latent|rnn-latent-moments MINUTES" >&2; exit 2 ;;
esac
init=assets/models/$kind.safetensors
common=(--kind "$kind" --variant gan --state semantic --streams 4 --leak-s 4 --ema 0.999 --lr-d 4e-4 --w-bound 5
        --val-long-s 60 --val-n 128 --val-every 250 --face-model assets/state/face_model.safetensors
        --init-from "$init" --d-warmup 200 --d-jitter 0 --latent 8 --latent-hold 20
        --minutes "$minutes" --out "$out" --no-progress)
case "$name" in
  rnn-latent|transformer-latent) exec .venv/bin/python -m training.train "${common[@]}" ;;
  rnn-latent-moments) exec .venv/bin/python -m training.train "${common[@]}" --w-moments 2 ;;
  *) echo "usage: $0 rnn-latent|transformer-latent|rnn-latent-moments MINUTES" >&2; exit 2 ;;
esac
