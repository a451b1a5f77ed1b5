#!/usr/bin/env bash
# Every report of the shipped models, in order (test split):
#   1. reports/shipped/report.md   short windows (40 and 80 frames, N = 600, R = 5), with and without each part
#   2. reports/shipped/long.md     60-minute streams through the release CLI (the crate's draws and bound counts),
#      and reports/shipped/long-128/ the SUHMo rows with 128 streams (16 references x 8 seeds)
#   3. reports/shipped/parts/long.md  60-minute streams in PyTorch of the parts (slow layer off, activity off,
#                                  the slow layer alone on a still face) and of the previous shipped composition
#   4. reports/shipped/acceptance.md (and long-128/acceptance.md) and the README status table
# The previous SUHMo-RNN (the round-3 generator with the slow layer, mode origin and activity added open loop,
# shipped in commit 82569f0) is read from git into runs/issue27/cand/ (ignored) as a comparison row, and so is
# its round-3 generator (all parts off).
# Usage: bash scripts/shipped_reports.sh [STEP ...]   (steps 1 2 3 4; default all; step 2 needs
#        `cargo build --release -p headmotion-cli` first)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
py=.venv/bin/python
steps=("$@"); [ ${#steps[@]} -eq 0 ] && steps=(1 2 3 4)
mkdir -p runs/issue27/cand
comp=runs/issue27/cand/composition-rnn.safetensors
[ -f "$comp" ] || git show 82569f0:assets/models/suhmo-rnn.safetensors > "$comp"
alone=runs/issue27/cand/slow-alone-shipped.safetensors
[ -f "$alone" ] || $py -m training.slow attach "$comp" "$alone" --static
rnn=assets/models/suhmo-rnn.safetensors
tf=assets/models/suhmo-transformer.safetensors
for s in "${steps[@]}"; do
  case "$s" in
    1) $py -m training.evaluate report --models suhmo-rnn=$rnn suhmo-transformer=$tf \
         suhmo-rnn-noslow=$rnn@slow=0 suhmo-rnn-noact=$rnn@activity=0 \
         suhmo-rnn-composition=$comp suhmo-rnn-round3=$comp@slow=0,activity=0,mode_origin=0 \
         suhmo-transformer-round3=$tf@slow=0,activity=0,mode_origin=0 \
         l2-only=assets/models/l2-only.safetensors delta=assets/models/delta.safetensors \
         actor=assets/comparison/actor.safetensors hitdvae=assets/comparison/hitdvae.safetensors \
         --frames 40 80 --replicates 5 --drift-refs 30 --drift-seeds 1 --out reports/shipped ;;
    2) $py -m training.evaluate long --out reports/shipped --cli target/release/headmotion
       # the SUHMo rows again with 8 seeds per reference (128 streams): 32 streams leave the median stream's
       # band cells and the mean speed uncertain by several cells and about 0.1 (the activity envelope)
       $py -m training.evaluate long --models suhmo-rnn=$rnn suhmo-transformer=$tf suhmo-rnn-composition=$comp \
         --seeds 8 --baselines '' --cli target/release/headmotion --out reports/shipped/long-128 ;;
    3) $py -m training.evaluate long --python --models suhmo-rnn=$rnn suhmo-rnn-noslow=$rnn@slow=0 \
         suhmo-rnn-noact=$rnn@activity=0 suhmo-rnn-composition=$comp \
         suhmo-rnn-round3=$comp@slow=0,activity=0,mode_origin=0 "slow-alone=$alone@activity=0" \
         suhmo-transformer=$tf --baselines static,procedural --out reports/shipped/parts ;;
    4) $py scripts/acceptance_two_rate.py reports/shipped/report.json reports/shipped/long.json > reports/shipped/acceptance.md
       $py scripts/acceptance_two_rate.py reports/shipped/report.json reports/shipped/long-128/long.json > reports/shipped/long-128/acceptance.md
       $py scripts/readme_table.py reports/shipped/report.json reports/shipped/long.json ;;
    *) echo "unknown step $s (use 1 2 3 4)" >&2; exit 2 ;;
  esac
done
