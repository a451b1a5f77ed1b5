#!/usr/bin/env bash
# Sample GIFs of one model at 0 s, 1, 10 and 60 minutes (4 s each, 4 characters, portrait style) through the
# release CLI, with the slow layer at amplitude SLOW (default 1; 0 = off).
# Usage: bash scripts/samples.sh MODEL.safetensors OUT_DIR [FACE] [SEED] [SLOW]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
model="$1"; out="$2"; face="${3:-mean}"; seed="${4:-3}"; slow="${5:-1}"
cli=target/release/headmotion
mkdir -p "$out"
tmp=$(mktemp -d)
"$cli" generate --model "$model" --face "$face" --characters 4 --seed "$seed" --slow "$slow" --frames 90100 --out "$tmp/s.npy" >/dev/null
for spec in 0:0s 1500:1min 15000:10min 90000:60min; do
  start="${spec%%:*}"; label="${spec##*:}"
  .venv/bin/python -c "import numpy as np, sys; a = np.load(sys.argv[1], mmap_mode='r'); np.save(sys.argv[2], np.ascontiguousarray(a[:, int(sys.argv[3]):int(sys.argv[3]) + 100]))" \
    "$tmp/s.npy" "$tmp/clip.npy" "$start"
  "$cli" render --style portrait --input "$tmp/clip.npy" --out "$out/$(basename "${face%.json}")-seed$seed-slow$slow-$label.gif" >/dev/null
done
rm -rf "$tmp"
ls "$out"
