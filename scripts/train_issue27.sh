#!/usr/bin/env bash
# Issue 27 (a two-rate SUHMo): the shared branching point and the arms branched from it.
#   bash scripts/train_issue27.sh warmup          the discriminators warmed up once (200 iterations, G frozen)
#                                                 against the shipped SUHMo-RNN with the round-3 recipe
#                                                 (scripts/train_round3.sh rnn-latent); its last.pt is copied to
#                                                 checkpoints-shared/rnn-warmup.pt (G, D, EMA, optimisers), committed.
#   bash scripts/train_issue27.sh control SEED MINUTES
#                                                 the control arm: the round-3 recipe unchanged, branched from
#                                                 checkpoints-shared/rnn-warmup.pt (networks and Adam states,
#                                                 --init-optim), this seed, no further D warm-up.
#   bash scripts/train_issue27.sh slow SEED MINUTES
#                                                 item 4: the slow layer in the loop (assets/state/slow_layer.safetensors,
#                                                 gain 0.6, SPEC 9.8): the Ds judge slow layer + G; both data folders.
#   bash scripts/train_issue27.sh slowfix SEED MINUTES
#                                                 item 4: "slow" plus the slow D repaired: its real windows drawn with
#                                                 every person weighing the same (--slow-d-people), its G loss x2 (--w-slow 2).
#   bash scripts/train_issue27.sh slowmo SEED MINUTES
#                                                 items 4 + 5 (session 3): "slow" trained with the mode origin 0.5
#                                                 (--mode-origin: G reads the modes from half of each face's own start;
#                                                 the file keeps the key) and the moments loss (--w-moments 2: the real
#                                                 speed and spread per state dimension, against the speed dropouts).
#   bash scripts/train_issue27.sh twofull SEED MINUTES
#                                                 session 3: every two-rate part in the loop: the slow layer, the mode
#                                                 origin 1 and the activity envelope 0.6,0.8,1 (SPEC 9.9), so the Ds
#                                                 judge what ships (training.ship compose adds the same parts open loop).
#   bash scripts/train_issue27.sh twofullmom SEED MINUTES
#                                                 session 3: twofull continued (networks and Adam states of
#                                                 checkpoints-shared/twofull-s1-last.pt) with the moments loss
#                                                 (--w-moments 2: real speed, window and 8-s spread per state
#                                                 dimension), against twofull's translation drift.
#   bash scripts/train_issue27.sh twoleak SEED MINUTES
#                                                 session 4: twofullmom continued (networks and Adam states of
#                                                 checkpoints-shared/twofullmom-s1-last.pt) with the log-scale's own
#                                                 mean reversion in the loop (--leak-scale-s 1, config key leak_scale,
#                                                 SPEC 9.5): its faces shrank by up to 19% over minutes (|log-scale|
#                                                 p95 3.5x real); open loop the leak fixes the size but worsens shape FD.
#   bash scripts/train_issue27.sh twospeed SEED MINUTES
#                                                 session 5: twoleak continued (checkpoints-shared/twoleak-s1-last.pt)
#                                                 with the moments loss 4x stronger (--w-moments 8): twoleak's shown
#                                                 frames move at 0.65-0.68x the test people's speed (CLI, 128 streams).
#   bash scripts/train_issue27.sh tfslow SEED MINUTES
#                                                 item 7: SUHMo-Transformer from its shipped weights, slow layer in the
#                                                 loop, streams restarted every 20 s on average (more onsets).
#   bash scripts/train_issue27.sh bothdata SEED MINUTES
#                                                 item 2 alone: the control with the default data, ../shared/data
#                                                 + ../shared/data-long (the slow D's real pool gets the long clips).
# A run resumes from runs/issue27/NAME/last.pt when it exists, else from checkpoints-shared/NAME-last.pt (the
# committed checkpoint of an unfinished run: a fresh clone keeps no ignored file), else starts.
# The control keeps the round-3 data too: ../shared/data alone (--data pins it; the default data is now
# ../shared/data + ../shared/data-long). control-s1 started before that default changed, with data "" in its
# checkpoint: its committed checkpoint has train_config.data set to ../shared/data (see the report), so a
# resume reads the same single folder.
# One thread (OMP_NUM_THREADS=1): the machine's other core belongs to someone else.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
py=.venv/bin/python
recipe=(--kind suhmo-rnn --variant gan --state semantic --streams 4 --leak-s 4 --ema 0.999 --lr-d 4e-4 --w-bound 5
        --val-long-s 60 --val-n 128 --val-every 250 --face-model assets/state/face_model.safetensors
        --d-jitter 0 --latent 8 --latent-hold 20 --no-progress --threads 1)
# Resumes run NAME in OUT for MINUTES when it has a checkpoint (its own last.pt, else the committed
# checkpoints-shared/NAME-last.pt of an unfinished run); returns only when there is none.
resume_if_started() {
  local name="$1" out="$2" minutes="$3"
  if [ ! -f "$out/last.pt" ] && [ -f "checkpoints-shared/$name-last.pt" ]; then
    mkdir -p "$out"; cp "checkpoints-shared/$name-last.pt" "$out/last.pt"
  fi
  if [ -f "$out/last.pt" ]; then
    exec $py -m training.train --out "$out" --resume --minutes "$minutes" --no-progress --lr-d 4e-4 --threads 1
  fi
}
case "${1:-}" in
  warmup)
    out=runs/issue27/rnn-warmup
    $py -m training.train "${recipe[@]}" --seed 0 --init-from assets/models/suhmo-rnn.safetensors \
        --d-warmup 200 --max-iters 200 --minutes 60 --out "$out"
    cp "$out/last.pt" checkpoints-shared/rnn-warmup.pt
    ls -l checkpoints-shared/rnn-warmup.pt ;;
  control|bothdata|slow|slowfix|slowmo|twofull)
    seed="$2"; minutes="$3"; name="$1-s$seed"; out="runs/issue27/$name"
    data=(--data ../shared/data); [ "$1" != control ] && data=()
    [ "$1" = slow ] && data+=(--slow assets/state/slow_layer.safetensors)
    [ "$1" = slowmo ] && data+=(--slow assets/state/slow_layer.safetensors --mode-origin 0.5 --w-moments 2)
    [ "$1" = twofull ] && data+=(--slow assets/state/slow_layer.safetensors --mode-origin 1.0 --activity 0.6,0.8,1)
    [ "$1" = slowfix ] && data+=(--slow assets/state/slow_layer.safetensors --slow-d-people --w-slow 2)
    resume_if_started "$name" "$out" "$minutes"
    exec $py -m training.train "${recipe[@]}" --seed "$seed" --init-from checkpoints-shared/rnn-warmup.pt \
        --init-optim --d-warmup 0 --minutes "$minutes" --out "$out" "${data[@]}" ;;
  twofullmom|twoleak|twospeed)
    # each continues the previous arm's last checkpoint (networks and Adam states), every part in the loop
    seed="$2"; minutes="$3"; name="$1-s$seed"; out="runs/issue27/$name"
    case "$1" in
      twofullmom) from=twofull-s1;    extra=(--w-moments 2) ;;
      twoleak)    from=twofullmom-s1; extra=(--w-moments 2 --leak-scale-s 1) ;;
      twospeed)   from=twoleak-s1;    extra=(--w-moments 8 --leak-scale-s 1) ;;
    esac
    resume_if_started "$name" "$out" "$minutes"
    exec $py -m training.train "${recipe[@]}" --seed "$seed" --init-from "checkpoints-shared/$from-last.pt" \
        --init-optim --d-warmup 0 --minutes "$minutes" --out "$out" --slow assets/state/slow_layer.safetensors \
        --mode-origin 1.0 --activity 0.6,0.8,1 "${extra[@]}" ;;
  tfslow)
    # item 7: the SUHMo-Transformer fine-tuned from its shipped weights with the slow layer in the loop and
    # streams restarted 3x as often (mean age 20 s: more onset windows), the round-3 recipe otherwise
    seed="$2"; minutes="$3"; name="tfslow-s$seed"; out="runs/issue27/$name"
    resume_if_started "$name" "$out" "$minutes"
    tf=("${recipe[@]}"); tf[1]=suhmo-transformer
    exec $py -m training.train "${tf[@]}" --seed "$seed" --init-from assets/models/suhmo-transformer.safetensors \
        --d-warmup 200 --stream-mean-s 20 --slow assets/state/slow_layer.safetensors --minutes "$minutes" --out "$out" ;;
  *) echo "usage: $0 warmup | {control|bothdata|slow|slowfix|slowmo|twofull|twofullmom|twoleak|twospeed|tfslow} SEED MINUTES" >&2; exit 2 ;;
esac
