#!/usr/bin/env bash
# The Bevy plugin (crates/headmotion-bevy, its own workspace so the root `cargo test` never builds Bevy).
# Usage: bash scripts/bevy.sh [test|example|shot]   (default test)
#   test:    build the plugin and run its headless tests (MinimalPlugins: no window, no GPU)
#   example: run the gizmo grid example (needs a display)
#   shot:    the example under Xvfb on Mesa's software Vulkan (apt-get install xvfb imagemagick
#            mesa-vulkan-drivers): two screenshots 1 s apart into reports/screenshots/bevy-grid.png,
#            and how many pixels differ (the faces move)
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
  shot)
    (cd crates/headmotion-bevy && cargo build --locked --release --example grid --features example)
    disp=95
    while [ -e "/tmp/.X11-unix/X$disp" ]; do disp=$((disp + 1)); done
    Xvfb ":$disp" -screen 0 1200x800x24 -nolisten tcp >/dev/null 2>&1 & xvfb=$!
    sleep 1
    DISPLAY=":$disp" WINIT_UNIX_BACKEND=x11 WGPU_BACKEND=vulkan \
      VK_ICD_FILENAMES=/usr/share/vulkan/icd.d/lvp_icd.x86_64.json \
      crates/headmotion-bevy/target/release/examples/grid >/dev/null 2>&1 & app=$!
    sleep "${WAIT:-25}"
    DISPLAY=":$disp" import -window root reports/screenshots/bevy-grid.png
    sleep 1
    DISPLAY=":$disp" import -window root /tmp/bevy-grid-2.png
    kill "$app" "$xvfb"; wait 2>/dev/null || true
    echo "pixels that differ 1 s apart: $(compare -metric AE reports/screenshots/bevy-grid.png /tmp/bevy-grid-2.png null: 2>&1 || true)"
    ;;
  *) echo "usage: $0 [test|example|shot]" >&2; exit 2 ;;
esac
echo "bevy.sh $what: $(( $(date +%s) - start )) s"
