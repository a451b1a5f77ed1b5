#!/usr/bin/env bash
# Ship the long-horizon runs (scripts/train_final.sh) as the crate models, then evaluate them.
# Usage: bash scripts/ship_final.sh [ship|eval|gifs|all]   (default all)
# - ship: runs/final/NAME -> assets/models/NAME.safetensors + NAME.md (training.ship; the EMA generator)
# - eval: reports/shipped/long.md (python -m training.evaluate long, 16 refs x 2 seeds x 60 min)
# - gifs: reports/shipped/samples/NAME-{0s,1min,10min,60min}.gif, 4 s each, 4 characters, portrait style
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
what="${1:-all}"
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
py=.venv/bin/python
cli=target/debug/headmotion
[ -x target/release/headmotion ] && cli=target/release/headmotion
names=(suhmo-rnn suhmo-transformer l2-only delta)
if [ "$what" = ship ] || [ "$what" = all ]; then
  for n in "${names[@]}"; do
    [ -f "runs/final/$n/best.pt" ] && "$py" -m training.ship "runs/final/$n" "$n"
  done
fi
if [ "$what" = eval ] || [ "$what" = all ]; then
  "$py" -m training.evaluate long --out reports/shipped --cli "$cli"
fi
if [ "$what" = gifs ] || [ "$what" = all ]; then
  mkdir -p reports/shipped/samples
  tmp=$(mktemp -d)
  for n in "${names[@]}"; do
    "$cli" generate --model "assets/models/$n.safetensors" --characters 4 --seed 3 --frames 90100 --out "$tmp/$n.npy" >/dev/null
    for spec in 0:0s 1500:1min 15000:10min 90000:60min; do
      start="${spec%%:*}"; label="${spec##*:}"
      "$py" -c "import numpy as np, sys; a = np.load(sys.argv[1], mmap_mode='r'); np.save(sys.argv[2], np.ascontiguousarray(a[:, int(sys.argv[3]):int(sys.argv[3]) + 100]))" \
        "$tmp/$n.npy" "$tmp/clip.npy" "$start"
      "$cli" render --style portrait --input "$tmp/clip.npy" --out "reports/shipped/samples/$n-$label.gif" >/dev/null
    done
    rm -f "$tmp/$n.npy"
  done
  rm -rf "$tmp"
fi
