#!/usr/bin/env bash
# The paper's ablations (its Tables 2 and 3) at one equal, stated budget: SUHMo-RNN in the semantic state,
# the shipped long-horizon recipe without the two-rate parts (no slow layer, no activity envelope, no mode
# origin), the default data (../shared/data + ../shared/data-long).
#   bash scripts/ablations.sh pilot              the full arm from scratch (seed 0), validated every 100
#                                                iterations up to PILOT_ITERS (default 1500): where its val
#                                                score flattens sets the budget; its snapshot at WARM_ITER is
#                                                the shared generator warm-up of every arm (the one the
#                                                reported arms used: checkpoints-shared/ablations-warmup-it000500.pt).
#   bash scripts/ablations.sh arm ARM SEED       one arm: full | no-window-d | no-joint-d | no-pair-g, from the
#                                                warm-up's generator (G and its EMA; the Ds fresh, built for the
#                                                arm), D_WARM iterations of the Ds alone, then ARM_ITERS
#                                                iterations of G and D (training.ablations scores its last.pt).
#   bash scripts/ablations.sh queue              every arm x seeds 1 2 3 not yet finished (start one runner per
#                                                core: they share the list)
# Every run resumes from its own last.pt. One thread per run (OMP_NUM_THREADS=1).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
py=.venv/bin/python
root=runs/ablations
PILOT_ITERS=${PILOT_ITERS:-1500}   # the reported pilot was stopped after its validation at 1,000
WARM_ITER=${WARM_ITER:-500}
D_WARM=${D_WARM:-100}
ARM_ITERS=${ARM_ITERS:-500}
recipe=(--kind suhmo-rnn --variant gan --state semantic --streams 4 --leak-s 4 --lr-d 4e-4 --w-bound 5
        --val-long-s 60 --val-n 128 --val-every 100 --face-model assets/state/face_model.safetensors
        --d-jitter 0 --latent 8 --latent-hold 20 --no-progress --threads 1 --minutes 600)
case "${1:-}" in
  pilot)
    out=$root/pilot
    if [ -f "$out/last.pt" ]; then
      exec $py -m training.train --out "$out" --resume --max-iters "$PILOT_ITERS" --minutes 600 --no-progress --threads 1
    fi
    exec $py -m training.train "${recipe[@]}" --ema 0.999 --seed 0 --max-iters "$PILOT_ITERS" --out "$out" ;;
  arm)
    arm="$2"; seed="$3"; name="$arm-s$seed"; out="$root/$name"
    case "$arm" in full) abl=none ;; no-window-d|no-joint-d|no-pair-g) abl="$arm" ;;
      *) echo "unknown arm $arm: use full, no-window-d, no-joint-d or no-pair-g" >&2; exit 2 ;; esac
    total=$((D_WARM + ARM_ITERS))
    if [ -f "$out/last.pt" ]; then
      exec $py -m training.train --out "$out" --resume --max-iters "$total" --minutes 600 --no-progress --threads 1
    fi
    # the pilot's snapshot; on a fresh clone the committed copy of the one the reported arms used
    warm=$(printf "%s/pilot/snapshots/it%06d.pt" "$root" "$WARM_ITER")
    [ -f "$warm" ] || warm=$(printf "checkpoints-shared/ablations-warmup-it%06d.pt" "$WARM_ITER")
    [ -f "$warm" ] || { echo "no warm-up $warm: run 'bash scripts/ablations.sh pilot' first" >&2; exit 1; }
    # EMA 0.99 (time constant 100 iterations): the exported EMA generator is the arm's own, not the warm-up's
    exec $py -m training.train "${recipe[@]}" --ema 0.99 --ablation "$abl" --seed "$seed" --init-from "$warm" \
        --init-fresh-d --d-warmup "$D_WARM" --max-iters "$total" --out "$out" ;;
  queue)
    # every arm x seed whose run has not ended (no `end` record in its log), in order; several runners may share the list (start one per
    # core): each arm is claimed by the runner that takes it (runs/ablations/.claims/NAME holds its
    # process id; a dead runner's claim is taken over)
    mkdir -p "$root/.claims"
    for seed in 1 2 3; do for arm in full no-window-d no-joint-d no-pair-g; do
      name="$arm-s$seed"; claim="$root/.claims/$name"
      grep -qs '"type": "end"' "$root/$name/log.jsonl" && continue
      if ! mkdir "$claim" 2>/dev/null; then
        owner=$(cat "$claim/pid" 2>/dev/null || echo 0)
        if [ "$owner" != 0 ] && kill -0 "$owner" 2>/dev/null; then continue; fi
      fi
      echo $$ > "$claim/pid"
      echo "$(date -u +%FT%TZ) $name" >&2
      bash "$0" arm "$arm" "$seed" > "$root/$name.log" 2>&1 || echo "$name failed (see $root/$name.log)" >&2
    done; done ;;
  *) echo "usage: $0 pilot | arm {full|no-window-d|no-joint-d|no-pair-g} SEED | queue" >&2; exit 2 ;;
esac
