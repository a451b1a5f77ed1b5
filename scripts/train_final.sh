#!/usr/bin/env bash
# The long-horizon recipe (issue 16) for the four crate models, in the semantic state. Each run resumes
# from runs/final/NAME/last.pt when it exists, so rerunning continues; a wall-clock budget per call.
# Usage: bash scripts/train_final.sh NAME MINUTES     (NAME: suhmo-rnn | suhmo-transformer | l2-only | delta)
# then:  .venv/bin/python -m training.ship runs/final/NAME NAME
# Recipe: persistent stream cohorts (4 x 32 pairs, 40-frame windows with gradients, restarts at a mean age
# of 60 s), lagged real windows, the slow window D (8 s at 5 fps), mirror/jitter augmentation of every D
# input (which read the state minus its start offset, S - C), mean-reverting integration (4 s), a loss
# (weight 5) on the excess beyond the bound knees, EMA 0.999 of G
# (validated and shipped), D learning rate 4e-4 (G 1e-4); checkpoints chosen on the val people by the
# window score at the start plus the same score 60 s into each stream. L2-only cannot learn from
# persistent streams (no real continuation): it keeps the classic roll-outs with the same state, leak and EMA.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
name="$1"; minutes="$2"
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
out="runs/final/$name"
resume=()
[ -f "$out/last.pt" ] && resume=(--resume)
common=(--state semantic --ema 0.999 --lr-d 4e-4 --w-bound 5 --val-long-s 60 --val-n 128 --val-every 250 --minutes "$minutes"
        --out "$out" --no-progress)
case "$name" in
  suhmo-rnn)         flags=(--kind suhmo-rnn --variant gan --streams 4 --leak-s 4) ;;
  suhmo-transformer) flags=(--kind suhmo-transformer --variant gan --streams 4 --leak-s 4) ;;
  l2-only)           flags=(--kind suhmo-rnn --variant l2 --leak-s 4) ;;
  delta)             flags=(--kind suhmo-rnn --variant delta --streams 4) ;;
  *) echo "usage: $0 suhmo-rnn|suhmo-transformer|l2-only|delta MINUTES" >&2; exit 2 ;;
esac
if [ ${#resume[@]} -gt 0 ]; then   # the recipe and sizes come from the checkpoint
  exec .venv/bin/python -m training.train --out "$out" --resume --minutes "$minutes" --no-progress --lr-d 4e-4
fi
exec .venv/bin/python -m training.train "${flags[@]}" "${common[@]}"
