#!/usr/bin/env bash
# Writes reports/parity/parity.md: the worst per-stage and 120-frame errors of every parity fixture
# (tests/fixtures, SPEC 8) through both kernel paths, as printed by `cargo test --test parity`. The README's
# parity figures are quoted from this report.
#
#   bash scripts/parity_report.sh
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p reports/parity
log=$(mktemp)
cargo test -q -p headmotion --test parity -- --nocapture --test-threads=1 2>&1 | tee "$log" >/dev/null
out=reports/parity/parity.md
{
    echo "# Parity of the Rust generator with the PyTorch reference"
    echo
    echo "Written by \`bash scripts/parity_report.sh\` ($(date -u +%Y-%m-%d), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs))."
    echo "Error = max over values of |rust - torch| / (1 + |torch|); tolerances 1e-5 per stage, 1e-4 after 120 frames."
    echo "\`Auto\` is the kernel this CPU picks (AVX-512 when present), \`Portable\` the portable tile forced for the whole model."
    echo
    echo "| fixture | kernels | stages | worst stage error | 120-frame error |"
    echo "|---|---|---|---|---|"
    sed -n 's/^\.*\([^.].*\) (\(Auto\|Portable\) kernels): \([0-9]*\) stages, worst stage error \([^,]*\), 120-frame error \(.*\)$/| \1 | \2 | \3 | \4 | \5 |/p' "$log"
    echo
    awk '/kernels\): [0-9]+ stages/ {s=$(NF-3); f=$NF; sub(",","",s); if (s+0>ms) ms=s+0; if (f+0>mf) mf=f+0}
         END {printf "Worst over all fixtures and both paths: %.1e per stage, %.1e after 120 frames.\n", ms, mf}' "$log"
    grep -E "^test result" "$log" | tail -1 | sed 's/^/\n`cargo test --test parity`: /'
} > "$out"
rm -f "$log"
echo "wrote $out"
