#!/usr/bin/env bash
# Issue 27 item 4: the slow-layer arms one after the other on one core (never two trainings at once), each
# MINUTES long (default 30), branched from checkpoints-shared/rnn-warmup.pt (scripts/train_issue27.sh).
# After each run: its last.pt and its last 3 EMA snapshots go to checkpoints-shared/ (committed by hand),
# its log and plots to reports/training/issue27/NAME/, and its quick score (scripts/issue27_quick_scores.sh,
# on the other core, lowest priority) to reports/training/issue27/select-NAME/. A run starts only when it
# can end before DEADLINE (HHMM UTC, default 0545).
# Usage: bash scripts/chain_issue27_arms.sh "slow:1 slowfix:1 slow:2 slowfix:2" [MINUTES] [DEADLINE]
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
arms="${1:-slow:1 slowfix:1 slow:2 slowfix:2}"; minutes="${2:-30}"; deadline="${3:-0545}"
for arm in $arms; do
  kind="${arm%%:*}"; seed="${arm##*:}"; name="$kind-s$seed"; out="runs/issue27/$name"
  end=$(date -u -d "+$((minutes + 2)) minutes" +%H%M)
  if [ "$end" -gt "$deadline" ]; then echo "$name: would end at $end, after $deadline: stopping"; break; fi
  if [ -f "$out/log.jsonl" ] && grep -q '"type": "end"' "$out/log.jsonl"; then
    echo "$name: already finished"
  else
    bash scripts/train_issue27.sh "$kind" "$seed" "$minutes"
  fi
  cp "$out/last.pt" "checkpoints-shared/$name-last.pt"
  mkdir -p "checkpoints-shared/$name-snapshots" "reports/training/issue27/$name"
  rm -f "checkpoints-shared/$name-snapshots/"*.pt
  ls "$out/snapshots/"*.pt | sort | tail -3 | xargs -I{} cp {} "checkpoints-shared/$name-snapshots/"
  cp "$out/log.jsonl" "$out/config.json" "reports/training/issue27/$name/"
  cp "$out"/*.png "reports/training/issue27/$name/" 2>/dev/null || true
  # its own session (autogroup) at a lower priority than the next training: renicing this script's own
  # autogroup would slow the training too
  setsid bash -c 'echo 5 > /proc/self/autogroup 2>/dev/null; exec bash scripts/issue27_quick_scores.sh "$0"' "$name" \
      > "logs/score-$name.log" 2>&1 &
done
wait
