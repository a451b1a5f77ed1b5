#!/usr/bin/env bash
# Times the shipped weights files (the semantic-state v2 models) in the crate, one thread, for crowds of
# 1 to 4,096 characters, with the roofline columns, and the Transformer with its KV cache in f32, f16 and
# i8: reports/bench/shipped.md (+ shipped.txt, the raw tables). bench/compare.py --presets v2 compares
# runtimes on the same files; this is the crate alone, with every KV storage.
#
#   bash scripts/bench_shipped.sh [SECONDS_PER_CASE]      (default 1; run on a quiet machine)
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-1}
cargo build --release -q -p headmotion-cli
bin=target/release/headmotion
out=reports/bench/shipped.md
raw=reports/bench/shipped.txt
load=$(cut -d' ' -f1-3 /proc/loadavg)
{
  echo "== suhmo-rnn"
  "$bin" bench --model suhmo-rnn --characters 1,64,256,1024,4096 --seconds "$secs"
  echo "== suhmo-transformer"
  "$bin" bench --model suhmo-transformer --characters 1,64,256,1024,2048,4096 --kv f32,f16,i8 --seconds "$secs"
} > "$raw"
{
  echo "# The shipped models in the crate (one thread)"
  echo
  echo "Written by \`bash scripts/bench_shipped.sh $secs\` ($(date -u +%Y-%m-%d), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), load average at start $load)."
  echo "Median and 95th percentile of per-step thread CPU time after the Transformer's KV windows are full;"
  echo "\`bound\`/\`% limit\`: the roofline (compute at the sgemm peak, or the streamed per-row state at the"
  echo "streaming read bandwidth; \`cache\`: bandwidth-bound by the count but faster than DRAM allows)."
  echo
  awk '
    /^== / { model = $2; next }
    /^model / { next }
    /^roofline limits/ { print ""; print "**" model "**: " substr($0, 1); print ""; next }
    /^characters/ { print "| characters | block rows | kv | steps | median ms | p95 ms | us/character | characters in 40 ms | bound | % limit |"; print "|---:|---:|---|---:|---:|---:|---:|---:|---|---:|"; next }
    NF == 10 { printf "| %s | %s | %s | %s | %s | %s | %s | %s | %s | %s |\n", $1, $2, $3, $4, $5, $6, $7, $8, $9, $10 }
  ' "$raw"
} > "$out"
echo "wrote $out"
