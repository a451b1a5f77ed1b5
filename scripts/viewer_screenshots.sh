#!/usr/bin/env bash
# Start the real viewer under Xvfb, take two screenshots one second apart and check that they
# differ (the face moves). Needs Xvfb and imagemagick:
#   apt-get install -y xvfb imagemagick
#
# usage: scripts/viewer_screenshots.sh [OUT_DIR]      (default reports/screenshots)
# env:   PROFILE=release|dev (default dev)  WAIT=seconds before the first shot (default 10)
#        VIEWER_ARGS="--assets DIR --model NAME --face NAME --characters N"   (see `viewer --help`)
set -euo pipefail

cd "$(dirname "$0")/.."
OUT_DIR=${1:-reports/screenshots}
PROFILE=${PROFILE:-dev}
WAIT=${WAIT:-10}
mkdir -p "$OUT_DIR"

for tool in Xvfb import compare; do
    command -v "$tool" >/dev/null || { echo "error: $tool not found; run: apt-get install -y xvfb imagemagick" >&2; exit 2; }
done

if [ "$PROFILE" = release ]; then
    nice cargo build --release -p headmotion-viewer --bin viewer
    BIN=target/release/viewer
else
    nice cargo build -p headmotion-viewer --bin viewer
    BIN=target/debug/viewer
fi

# a free display number
DISP=99
while [ -e "/tmp/.X11-unix/X$DISP" ] || [ -e "/tmp/.X$DISP-lock" ]; do DISP=$((DISP + 1)); done

XVFB_PID=""
VIEWER_PID=""
cleanup() {
    [ -n "$VIEWER_PID" ] && kill "$VIEWER_PID" 2>/dev/null || true
    [ -n "$XVFB_PID" ] && kill "$XVFB_PID" 2>/dev/null || true
    wait 2>/dev/null || true
}
trap cleanup EXIT

Xvfb ":$DISP" -screen 0 1100x760x24 -nolisten tcp >/dev/null 2>&1 &
XVFB_PID=$!
for _ in $(seq 50); do [ -e "/tmp/.X11-unix/X$DISP" ] && break; sleep 0.1; done

# software GL inside Xvfb; the window opens at the top-left corner (no window manager)
# shellcheck disable=SC2086
DISPLAY=":$DISP" LIBGL_ALWAYS_SOFTWARE=1 WINIT_UNIX_BACKEND=x11 "$BIN" ${VIEWER_ARGS:-} >"$OUT_DIR/viewer.log" 2>&1 &
VIEWER_PID=$!

sleep "$WAIT"
kill -0 "$VIEWER_PID" 2>/dev/null || { echo "error: the viewer exited early; see $OUT_DIR/viewer.log" >&2; cat "$OUT_DIR/viewer.log" >&2; exit 1; }
DISPLAY=":$DISP" import -window root "$OUT_DIR/viewer_1.png"
sleep 1
DISPLAY=":$DISP" import -window root "$OUT_DIR/viewer_2.png"
kill -0 "$VIEWER_PID" 2>/dev/null || { echo "error: the viewer died while running; see $OUT_DIR/viewer.log" >&2; exit 1; }

# number of differing pixels (compare prints it on stderr and exits 1 when images differ)
DIFF=$(compare -metric AE "$OUT_DIR/viewer_1.png" "$OUT_DIR/viewer_2.png" null: 2>&1 || true)
DIFF=${DIFF%% *}
echo "screenshots: $OUT_DIR/viewer_1.png $OUT_DIR/viewer_2.png, $DIFF pixels differ"
rm -f "$OUT_DIR/viewer.log"
if [ "${DIFF%.*}" -gt 0 ] 2>/dev/null; then
    echo "ok: the face moves"
else
    echo "error: the two screenshots are identical: the animation does not move" >&2
    exit 1
fi
