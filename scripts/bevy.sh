#!/usr/bin/env bash
# The Bevy plugin (crates/headmotion-bevy, its own workspace so the root `cargo test` never builds Bevy).
# Usage: bash scripts/bevy.sh [test|example]   (default test)
#   test:    build the plugin and run its headless tests (MinimalPlugins: no window, no GPU)
#   example: run the gizmo grid example (needs a display; under Xvfb wgpu needs a software Vulkan/GL
#            driver such as Mesa's lavapipe/llvmpipe)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
what="${1:-test}"
start=$(date +%s)
case "$what" in
  test)
    (cd crates/headmotion-bevy && cargo test --locked)
    ;;
  example)
    (cd crates/headmotion-bevy && cargo run --locked --release --example grid --features example)
    ;;
  *) echo "usage: $0 [test|example]" >&2; exit 2 ;;
esac
echo "bevy.sh $what: $(( $(date +%s) - start )) s"
