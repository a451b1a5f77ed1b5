#!/usr/bin/env bash
# Issue 16, round 2: the round-1 SUHMo-RNN (runs/final/suhmo-rnn/best.pt, the shipped iteration 1750) trained on
# with two changes measured against each other, one thread each, side by side:
#   nojitter: the D inputs are mirrored but no longer jittered in pose (--d-jitter 0): the jitter (up to 0.05 in
#             log-scale) hid the constant offset the round-1 model learned (its face shrinks by 6.5% in the state,
#             9% in landmarks, within 6 s, reports/training/round2.md);
#   latent:   the same plus 8 latent noise channels that change every 0.8 s (--latent 8, SPEC 9.7): the round-1
#             generator is autonomous (its only noise is the partner and the start velocity), and it puts 4% of
#             the real power into 0.1-0.5 Hz pose.
#   transformer-latent: the latent recipe on the round-1 SUHMo-Transformer (runs/final/suhmo-transformer/best.pt);
#   latent-moments: the latent run's best checkpoint trained on with a G loss matching the real speed and
#             spread of every state dimension (--w-moments 2): the latent streams still move at 0.7-0.8 of the
#             real speed with yaw at 0.35 of its real spread (reports/training/diagnose-*.md).
# Each run resumes from runs/round2/NAME/last.pt when it exists. Usage: bash scripts/train_round2.sh NAME MINUTES
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
name="$1"; minutes="$2"
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
out="runs/round2/$name"
if [ -f "$out/last.pt" ]; then
  exec .venv/bin/python -m training.train --out "$out" --resume --minutes "$minutes" --no-progress --lr-d 4e-4
fi
kind=suhmo-rnn
[ "$name" = transformer-latent ] && kind=suhmo-transformer
init=runs/final/$kind/best.pt
[ "$name" = latent-moments ] && init=runs/round2/latent/best.pt
[ -f "$init" ] || { echo "error: $init missing: run bash scripts/train_final.sh $kind MINUTES first" >&2; exit 2; }
common=(--kind "$kind" --variant gan --state semantic --streams 4 --leak-s 4 --ema 0.999 --lr-d 4e-4 --w-bound 5
        --val-long-s 60 --val-n 128 --val-every 250 --face-model assets/state/face_model.safetensors
        --init-from "$init" --d-jitter 0 --minutes "$minutes" --out "$out" --no-progress)
case "$name" in
  nojitter) exec .venv/bin/python -m training.train "${common[@]}" ;;
  latent|transformer-latent) exec .venv/bin/python -m training.train "${common[@]}" --latent 8 --latent-hold 20 ;;
  latent-moments) exec .venv/bin/python -m training.train "${common[@]}" --latent 8 --latent-hold 20 --w-moments 2 ;;
  *) echo "usage: $0 nojitter|latent|transformer-latent|latent-moments MINUTES" >&2; exit 2 ;;
esac
