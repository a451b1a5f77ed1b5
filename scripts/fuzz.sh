#!/usr/bin/env bash
# Repeats the fuzzing campaign of issue 17 (cargo-fuzz, nightly): one target at a time, lowest priority.
#
#   bash scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET ...]      (default 600 s, every target)
#
# Targets (fuzz/fuzz_targets/): weights (Model::from_bytes), face_json, face_npy, face_npz (the face
# readers), cli_face_file (the CLI's --face PATH resolution for json/npy/npz), cli_render (the CLI's
# render --input IN.npy --out OUT.png|gif --style S). Seed corpora are built
# from the repository's own files (tests/fixtures and assets/ models and faces, plus small landmark
# .npy/.npz written here with numpy from assets/faces) into fuzz/corpus/TARGET (not committed). Each
# run's libFuzzer log goes to fuzz/logs/TARGET.log; crashes land in fuzz/artifacts/TARGET/. Every crash
# input must become a regression test under crates/*/tests/fuzz_regressions/ (see fuzz/README.md).
# Needs: rustup nightly, `cargo install cargo-fuzz`, .venv (numpy) for the npy/npz seeds.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-600}
shift || true
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=(weights face_json face_npy face_npz cli_face_file cli_render)
py=.venv/bin/python
[ -x "$py" ] || py=python3

seed() {  # seed TARGET FILE...
    mkdir -p "fuzz/corpus/$1"
    shift_target=$1; shift
    for f in "$@"; do cp -f "$f" "fuzz/corpus/$shift_target/seed-$(basename "$f")"; done
}
seed weights tests/fixtures/*-*.safetensors assets/models/*.safetensors   # every shipped model (0.5-1.2 MB)
rm -f fuzz/corpus/weights/seed-*.fixture.safetensors
seed face_json assets/faces/*.json tests/fixtures/reference_face.json
mkdir -p fuzz/corpus/face_npy fuzz/corpus/face_npz fuzz/corpus/cli_face_file fuzz/corpus/cli_render
"$py" - <<'PY'
import glob, io, json, os, zipfile
import numpy as np
def pts(f):
    v = json.load(open(f))
    if isinstance(v, dict):
        v = v.get("points") or v.get("landmarks") or v.get("face")
    return np.array(v, dtype=np.float32).reshape(68, 2)
faces = [pts(f) for f in sorted(glob.glob("assets/faces/*.json"))]
seq = np.stack([faces[0], np.full((68, 2), np.nan, np.float32), faces[1]])          # (3, 68, 2), a NaN frame
for name, a in {"face": faces[0], "flat": faces[1].reshape(136), "f64": faces[2].astype(np.float64),
                "seq": seq, "f16": faces[3].astype(np.float16)}.items():
    np.save(f"fuzz/corpus/face_npy/seed-{name}.npy", a)
for name, kw, comp in [("plain", dict(landmarks=seq), False),
                       ("shared", dict(landmarks=seq[:2], detected=np.array([1, 0], np.int8)), True)]:
    buf = io.BytesIO()
    (np.savez_compressed if comp else np.savez)(buf, **kw)
    open(f"fuzz/corpus/face_npz/seed-{name}.npz", "wb").write(buf.getvalue())
# the CLI target: first byte selects the format (0 json, 1 npy, 2 npz; +0x80 with a --face-frame)
for i, d in enumerate(["face_json", "face_npy", "face_npz"]):
    for f in sorted(glob.glob(f"fuzz/corpus/{d}/seed-*"))[:3]:
        open(f"fuzz/corpus/cli_face_file/seed-{i}-{os.path.basename(f)}", "wb").write(bytes([i]) + open(f, "rb").read())
# the render target: first byte selects .png/.gif (bit 0) and the style (bits 1-2), then frames as .npy
frames = {"one": np.stack(faces[:3]), "crowd": np.stack([np.stack(faces[:2]), np.stack(faces[2:4])]),
          "f16": np.stack(faces[:2]).astype(np.float16), "f64": np.stack(faces[1:3]).astype(np.float64)}
for sel, (name, a) in enumerate(frames.items()):
    buf = io.BytesIO()
    np.save(buf, a)
    for b in (2 * sel, 2 * sel + 1):
        open(f"fuzz/corpus/cli_render/seed-{b}-{name}.npy", "wb").write(bytes([b]) + buf.getvalue())
PY
mkdir -p fuzz/logs
for t in "${targets[@]}"; do
    max_len=8192
    [ "$t" = weights ] && max_len=2097152   # the shipped models (1.2 MB and 0.5 MB) are seeds
    echo "== $t: ${secs}s"
    (cd fuzz && nice -n 19 cargo +nightly fuzz run "$t" "corpus/$t" -- \
        -max_total_time="$secs" -max_len="$max_len" -jobs=1 -workers=1 -rss_limit_mb=2048 \
        -print_final_stats=1 > "logs/$t.log" 2>&1) || echo "   $t stopped with a finding: see fuzz/logs/$t.log and fuzz/artifacts/$t/"
    # with -jobs, libFuzzer's worker writes its own log (fuzz-0.log) beside the main one
    for w in fuzz/fuzz-*.log; do [ -f "$w" ] && cat "$w" >> "fuzz/logs/$t.log" && rm -f "$w"; done
    grep -E "^stat::number_of_executed_units|^stat::peak_rss_mb|Done [0-9]+ runs" "fuzz/logs/$t.log" | sed "s/^/   /" || true
done
