#!/usr/bin/env bash
# One training run on whatever accelerator this machine has (CUDA GPUs, else the CPU), everything it
# writes in one folder so a run on a borrowed GPU machine is a single call whose folder is copied back.
#
# Usage: bash scripts/train_gpu.sh OUT_DIR [MINUTES] [extra python -m training.train flags ...]
#   MINUTES   wall-clock training budget (default 20); the run stops cleanly, validates, saves, exports
#   env DATA=DIR        landmark data folder (default ../shared/data)
#   env KIND=NAME       generator kind (default suhmo-rnn); NAME=file stem of the export (default KIND)
#   env NPROC=N         processes (default: one per visible GPU, 1 on the CPU); N > 1 runs torchrun
#   env SETUP=0         skip `bash training/setup.sh` (the venv is already there)
# Writes OUT_DIR/machine.txt (device, torch, GPUs), OUT_DIR/train.log (the console), OUT_DIR/run/ (config,
# log.jsonl, last.pt, best.pt, plots) and OUT_DIR/NAME.safetensors. A rerun with the same OUT_DIR resumes.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ $# -lt 1 ]; then
  sed -n '2,14p' "${BASH_SOURCE[0]}" >&2
  exit 2
fi
mkdir -p "$1"
out="$(cd "$1" && pwd)"
shift
minutes="${1:-20}"
[ $# -gt 0 ] && shift
cd "$root"
if [ "${SETUP:-1}" != "0" ]; then
  bash training/setup.sh
fi
py=.venv/bin/python
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" OMP_WAIT_POLICY=PASSIVE
gpus="$("$py" -c 'import torch; print(torch.cuda.device_count() if torch.cuda.is_available() else 0)')"
nproc="${NPROC:-$(( gpus > 0 ? gpus : 1 ))}"
device=cpu
[ "$gpus" -gt 0 ] && device=cuda
kind="${KIND:-suhmo-rnn}"
name="${NAME:-$kind}"
{
  echo "date: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
  echo "device: $device"
  echo "gpus: $gpus"
  echo "processes: $nproc"
  echo "cpu cores: $(nproc)"
  echo "load: $(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null || echo unknown)"
  "$py" -c 'import torch; print("torch:", torch.__version__, "cuda:", torch.version.cuda)'
  if [ "$gpus" -gt 0 ] && command -v nvidia-smi >/dev/null 2>&1; then
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  fi
  echo "git: $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
} > "$out/machine.txt"
cat "$out/machine.txt"
flags=(--kind "$kind" --device "$device" --minutes "$minutes" --out "$out/run" --export "$out/$name.safetensors"
       --no-progress)
[ -n "${DATA:-}" ] && flags+=(--data "$DATA")
[ -f "$out/run/last.pt" ] && flags+=(--resume)
if [ "$nproc" -gt 1 ]; then
  cmd=("$py" -m torch.distributed.run --standalone --nproc_per_node "$nproc" -m training.train)
else
  cmd=("$py" -m training.train)
fi
echo "+ ${cmd[*]} ${flags[*]} $*" | tee -a "$out/train.log"
"${cmd[@]}" "${flags[@]}" "$@" 2>&1 | tee -a "$out/train.log"
echo "wrote $out (run/, $name.safetensors, train.log, machine.txt)"
