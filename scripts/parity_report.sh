#!/usr/bin/env bash
# Writes reports/parity/parity.md: the worst per-stage and 120-frame errors of every parity fixture
# (tests/fixtures, SPEC 8) through every kernel path this CPU has, as printed by `cargo test --test parity`. The README's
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
    echo "Every fixture runs through every kernel path this CPU has ($(grep -qw avx512f /proc/cpuinfo && echo 'avx512, avx2, portable' || echo 'avx2 and portable; this CPU has no AVX-512, so that path was not run here'))," 
    echo "each forced for the whole model (\`Model::with_kernel_path\`)."
    echo
    echo "| fixture | kernels | stages | worst stage error | 120-frame error | semantic state (120-state error, bound probe, bound engaged per row) |"
    echo "|---|---|---|---|---|---|"
    # one row per fixture and path (two tests print the semantic fixtures), in the order printed
    sed -n 's/^\.*\([^.].*\) (\(avx512\|avx2\|portable\) kernels): \([0-9]*\) stages, worst stage error \([^,]*\), 120-frame error \([^,]*\)\(, \(.*\)\)\{0,1\}$/| \1 | \2 | \3 | \4 | \5 | \7 |/p' "$log" \
        | awk '!seen[$0]++' | sed 's/|  |$/| - |/'
    echo
    sed -n 's/^.* (\([a-z0-9]*\) kernels): [0-9]* stages, worst stage error \([^,]*\), 120-frame error \([^,]*\).*$/\1 \2 \3/p' "$log" \
        | awk '{ if ($2+0 > ms[$1]) ms[$1] = $2+0; if ($3+0 > mf[$1]) mf[$1] = $3+0; seen[$1] = 1 }
               END { for (p in seen) printf "Worst over all fixtures on the %s path: %.1e per stage, %.1e after 120 frames.  \n", p, ms[p], mf[p] }' | sort
    grep -E "^test result" "$log" | tail -1 | sed 's/^/\n`cargo test --test parity`: /'
} > "$out"
rm -f "$log"
echo "wrote $out"
