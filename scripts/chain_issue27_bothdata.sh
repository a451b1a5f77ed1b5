#!/usr/bin/env bash
# Issue 27: after the control seeds (wait for PID $1 to end; never two trainings at once), the control with
# both data folders (item 2 alone), seed 1, 35 minutes, when it can start before 02:05 UTC; its final
# checkpoint goes to checkpoints-shared/bothdata-s1-last.pt, its last 3 snapshots to
# checkpoints-shared/bothdata-s1-snapshots/, its log to reports/training/issue27/bothdata-s1/ (committed by hand).
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
while kill -0 "$1" 2>/dev/null; do sleep 20; done
if [ "$(date -u +%H%M)" -gt 0205 ]; then echo "no time for bothdata-s1"; exit 0; fi
bash scripts/train_issue27.sh bothdata 1 35
out=runs/issue27/bothdata-s1
cp "$out/last.pt" checkpoints-shared/bothdata-s1-last.pt
mkdir -p checkpoints-shared/bothdata-s1-snapshots "reports/training/issue27/bothdata-s1"
cp $(ls "$out"/snapshots/it*.pt | tail -3) checkpoints-shared/bothdata-s1-snapshots/
cp "$out/log.jsonl" "$out/config.json" "$out"/*.png "reports/training/issue27/bothdata-s1/" 2>/dev/null || true
