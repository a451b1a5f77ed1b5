#!/usr/bin/env bash
# The embedding checks, outside the repository:
#   1. a fresh cargo project in a temporary folder that depends on crates/headmotion by path (feature
#      `bundled`) runs Model::bundled(), a 64-character Crowd on 2 threads and interpolated frames,
#      with no file path;
#   2. `cargo package -p headmotion`, then the packaged crate alone (unpacked elsewhere, no workspace,
#      no assets/) builds and runs its doc example and its bundled-model tests (`--features bundled`:
#      the self dev-dependency that turns it on in the repository is not packaged).
# Usage: bash scripts/embed_check.sh [fresh|package|all]   (default all). Prints the time each part took.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
what="${1:-all}"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
export CARGO_TARGET_DIR="$work/target"
if [ "$what" = fresh ] || [ "$what" = all ]; then
  start=$(date +%s)
  mkdir -p "$work/game/src"
  cat > "$work/game/Cargo.toml" <<TOML
[package]
name = "game"
version = "0.1.0"
edition = "2021"

[dependencies]
headmotion = { path = "$root/crates/headmotion", features = ["bundled"] }

[profile.dev.package.headmotion]
opt-level = 3
TOML
  cat > "$work/game/src/main.rs" <<'RS'
use headmotion::{CharacterSpec, Crowd, Face, Model};

fn main() {
    let model = Model::bundled();
    let face = Face::bundled("face2").expect("bundled face");
    let specs = (0..64).map(|s| CharacterSpec::new(face.clone(), s)).collect();
    let mut crowd = Crowd::with_threads(model, specs, 2).expect("crowd");
    let start = *crowd.frame(0);
    for _ in 0..250 {
        crowd.step(); // 10 s at 25 fps
    }
    let (prev, cur) = (crowd.frame_at(0, 0.0), *crowd.frame(0));
    let mid = crowd.frame_at(0, 0.5);
    for k in 0..68 {
        for d in 0..2 {
            let want = 0.5 * (prev[k][d] + cur[k][d]);
            assert!((mid[k][d] - want).abs() < 1e-5, "interpolated point {k}");
        }
    }
    assert!((0..64).all(|i| crowd.frame(i).iter().all(|p| p[0].is_finite() && p[1].is_finite())));
    assert_ne!(start, cur, "the face moved");
    println!("ok: 64 characters, 2 threads, 250 frames from the bundled model; frame 250 of character 0, nose tip {:?}", cur[30]);
}
RS
  (cd "$work/game" && cargo run --quiet)
  echo "embed_check fresh: $(( $(date +%s) - start )) s"
fi
if [ "$what" = package ] || [ "$what" = all ]; then
  start=$(date +%s)
  (cd "$root" && cargo package -p headmotion --allow-dirty --no-verify --quiet)
  crate=$(ls -t "$CARGO_TARGET_DIR"/package/headmotion-*.crate | head -1)
  tar -xzf "$crate" -C "$work"
  src=$(ls -d "$work"/headmotion-*/ | head -1)
  echo "packaged: $(basename "$crate") ($(du -h "$crate" | cut -f1))"
  (cd "$src" && cargo test --quiet --features bundled --doc && cargo test --quiet --features bundled --test bundled)
  echo "embed_check package: $(( $(date +%s) - start )) s"
fi
