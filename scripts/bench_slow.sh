#!/usr/bin/env bash
# Issue 27 acceptance "the slow layer adds under 10% to a crowd step": the shipped SUHMo models against the
# same files with the fitted slow layer attached (python -m training.slow attach; the networks identical),
# crowds of 1, 64, 256 and 1,024 characters, one thread, 5 alternating repeats; medians in
# reports/bench/slow.md and slow.json. Run on a quiet machine (this script pauses nothing).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
cli=target/release/headmotion
mkdir -p runs/issue27/cand reports/bench
for k in rnn transformer; do
  [ -f "runs/issue27/cand/$k-slow.safetensors" ] || \
    .venv/bin/python -m training.slow attach "assets/models/suhmo-$k.safetensors" "runs/issue27/cand/$k-slow.safetensors" >/dev/null
done
tmp=$(mktemp -d)
for rep in 1 2 3 4 5; do
  for k in rnn transformer; do
    for v in plain slow; do
      m="assets/models/suhmo-$k.safetensors"; [ "$v" = slow ] && m="runs/issue27/cand/$k-slow.safetensors"
      "$cli" bench --model "$m" --characters 1,64,256,1024 --seconds 2 --threads 1 > "$tmp/$k-$v-$rep.txt"
    done
  done
done
.venv/bin/python - "$tmp" <<'PY'
import json, re, statistics, subprocess, sys
from pathlib import Path
tmp = Path(sys.argv[1])
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
rows, out = [], {"cpu": cpu, "load": open("/proc/loadavg").read().split()[:3], "rows": []}
for k in ("rnn", "transformer"):
    per = {}
    for v in ("plain", "slow"):
        for f in sorted(tmp.glob(f"{k}-{v}-*.txt")):
            for line in f.read_text().splitlines():
                c = line.split()          # characters, block rows, kv, steps, median ms, p95 ms, us/character, ...
                if len(c) >= 7 and c[0].isdigit() and c[2] in ("f32", "f16", "i8"):
                    per.setdefault((int(c[0]), v), []).append(float(c[6]) * int(c[0]))   # us per character x characters
    for n in sorted({c for c, _ in per}):
        a, b = statistics.median(per[(n, "plain")]), statistics.median(per[(n, "slow")])
        out["rows"].append({"model": f"suhmo-{k}", "characters": n, "plain_us": a, "slow_us": b, "overhead": b / a - 1})
L = ["# The slow layer's cost in a crowd step", "",
     f"`bash scripts/bench_slow.sh`: `headmotion bench --model` on the shipped files and on the same files with the fitted "
     f"slow layer attached (`training.slow attach`), one thread, medians of 5 alternating runs of 2 s each. CPU: {cpu}; "
     f"kernel path AVX2 (auto on this CPU); load average at the end {' '.join(out['load'])}; kernel path auto.", "",
     "| model | characters | crowd step without (us) | with the slow layer (us) | added |", "|---|---:|---:|---:|---:|"]
for r in out["rows"]:
    L.append(f"| {r['model']} | {r['characters']} | {r['plain_us']:.1f} | {r['slow_us']:.1f} | {100 * r['overhead']:+.1f}% |")
Path("reports/bench/slow.md").write_text("\n".join(L) + "\n")
Path("reports/bench/slow.json").write_text(json.dumps(out, indent=1) + "\n")
print("\n".join(L))
PY
for f in "$tmp"/rnn-plain-1.txt; do echo "--- raw sample ($f)"; cat "$f"; done
rm -rf "$tmp"
