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
    echo "| fixture | kernels | stages | worst stage error | 120-frame error | semantic state (120-state error, bound probe, bound engaged per row) |"
    echo "|---|---|---|---|---|---|"
    # one row per fixture and path (two tests print the semantic fixtures), in the order printed
    sed -n 's/^\.*\([^.].*\) (\(Auto\|Portable\) kernels): \([0-9]*\) stages, worst stage error \([^,]*\), 120-frame error \([^,]*\)\(, \(.*\)\)\{0,1\}$/| \1 | \2 | \3 | \4 | \5 | \7 |/p' "$log" \
        | awk '!seen[$0]++' | sed 's/|  |$/| - |/'
    echo
    sed -n 's/^.* kernels): [0-9]* stages, worst stage error \([^,]*\), 120-frame error \([^,]*\).*$/\1 \2/p' "$log" \
        | awk '{ if ($1+0 > ms) ms = $1+0; if ($2+0 > mf) mf = $2+0 }
               END { printf "Worst over all fixtures and both paths: %.1e per stage, %.1e after 120 frames.\n", ms, mf }'
    grep -E "^test result" "$log" | tail -1 | sed 's/^/\n`cargo test --test parity`: /'
} > "$out"
rm -f "$log"
echo "wrote $out"
