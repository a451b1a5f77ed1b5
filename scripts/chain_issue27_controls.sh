#!/usr/bin/env bash
# Issue 27: the two control seeds one after the other (never two trainings at once), each 35 minutes, each
# final checkpoint copied to checkpoints-shared/control-sSEED-last.pt (committed by hand) and its log to
# reports/training/issue27/control-sSEED/. The second seed starts only before 02:05 UTC (so it ends by ~02:42).
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
for seed in 1 2; do
  if [ "$seed" = 2 ] && [ "$(date -u +%H%M)" -gt 0205 ]; then echo "no time for seed 2"; break; fi
  bash scripts/train_issue27.sh control "$seed" 35
  out=runs/issue27/control-s$seed
  cp "$out/last.pt" "checkpoints-shared/control-s$seed-last.pt"
  mkdir -p "reports/training/issue27/control-s$seed"
  cp "$out/log.jsonl" "$out/config.json" "reports/training/issue27/control-s$seed/"
  cp "$out"/*.png "reports/training/issue27/control-s$seed/" 2>/dev/null || true
done
