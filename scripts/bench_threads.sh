#!/usr/bin/env bash
# The crowd-threads table (Crowd::with_threads): 1 vs 2 threads for 64-4,096 characters of both kinds
# (random weights of the shipped `cpu` sizes, f32), REPEATS runs of `headmotion bench`; writes
# reports/bench/threads.md (median over the runs and range), threads.json (the first run's JSON) and
# threads.txt (the first run's table). Run it on a quiet machine: the 2-thread rows need both cores.
#
#   bash scripts/bench_threads.sh [REPEATS]      (default 3)
set -euo pipefail
cd "$(dirname "$0")/.."
reps=${1:-3}
cargo build --release -q -p headmotion-cli
bin=target/release/headmotion
load=$(cut -d' ' -f1-3 /proc/loadavg)
tmp=$(mktemp -d)
cmd=(bench --kinds rnn,transformer --presets cpu --characters 1 --weights f32 --seconds 1 --threads 1,2)
for r in $(seq 1 "$reps"); do
  "$bin" "${cmd[@]}" --json "$tmp/run$r.json" > "$tmp/run$r.txt"
done
cp "$tmp/run1.json" reports/bench/threads.json
cp "$tmp/run1.txt" reports/bench/threads.txt
.venv/bin/python - "$tmp" "$reps" "$load" "${cmd[*]}" <<'PY'
import json, statistics, sys
from pathlib import Path
tmp, reps, load, cmd = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
docs = [json.loads((tmp / f"run{r}.json").read_text()) for r in range(1, reps + 1)]
runs = [d["crowd_threads"] for d in docs]
cpu, kernels = docs[0].get("cpu", "?"), docs[0].get("kernels", "?")
rows = {}
for run in runs:
    for c in run:
        rows.setdefault((c["kind"], c["characters"], c["threads"]), []).append(c["step_ms_median_wall"])
L = ["# Crowd threads", "",
     f"`target/release/headmotion {cmd}` run {reps} times by `bash scripts/bench_threads.sh {reps}` on this "
     f"2-core machine ({cpu}, {kernels} kernels; load average at the start {load}). Workers are started once per "
     "crowd (`Crowd::with_threads`), not per step. Step time = wall-clock median per crowd step within a "
     f"run; the table gives the median over the {reps} runs and the range. Speed-up = 1-thread median / "
     "2-thread median. Frames are bit-identical for any thread count (`crates/headmotion/tests/api.rs`, "
     "`threads_give_frames_bit_identical_to_one_thread`). Random weights of the shipped `cpu` sizes, f32. "
     "First run's full output: `threads.txt`, JSON `threads.json`.", "",
     "| model | characters | 1 thread ms (range) | 2 threads ms (range) | speed-up |", "|---|---:|---:|---:|---:|"]
for (kind, n, t), v in sorted(rows.items()):
    if t != 1 or (kind, n, 2) not in rows:
        continue
    a, b = rows[(kind, n, 1)], rows[(kind, n, 2)]
    ma, mb = statistics.median(a), statistics.median(b)
    L.append(f"| {kind} | {n} | {ma:.3f} ({min(a):.3f}-{max(a):.3f}) | {mb:.3f} ({min(b):.3f}-{max(b):.3f}) | {ma / mb:.2f}x |")
Path("reports/bench/threads.md").write_text("\n".join(L) + "\n")
print("wrote reports/bench/threads.md")
PY
rm -rf "$tmp"
