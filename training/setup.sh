#!/usr/bin/env bash
# Creates .venv/ at the repository root with the pinned requirements of training/.
# Safe to rerun: an existing .venv is reused and only missing packages are installed.
# `--bench` also installs bench/requirements.txt (ONNX Runtime and onnx: bench/compare.py and its tests).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
export UV_PYTHON_DOWNLOADS=never
py="${PYTHON:-python3}"
if ! command -v uv >/dev/null 2>&1; then
  echo "setup: installing uv with pip" >&2
  "$py" -m pip install --quiet "uv==0.13.8"
fi
uv_bin="$(command -v uv || echo "$("$py" -m site --user-base)/bin/uv")"
if [ ! -x .venv/bin/python ]; then
  "$uv_bin" venv --python "$py" .venv
fi
"$uv_bin" pip install --python .venv/bin/python -r training/requirements.txt
# `training` importable from any folder (pyproject.toml; editable, so the repository's files are used)
"$uv_bin" pip install --python .venv/bin/python --no-deps -e .
if [ "${1:-}" = --bench ]; then
  "$uv_bin" pip install --python .venv/bin/python -r bench/requirements.txt
fi
.venv/bin/python -c "import torch, numpy, dlib, av; print('setup: ok, torch', torch.__version__, 'dlib', dlib.__version__)"
