"""The `training` package imports from any folder once `training/setup.sh` installed it (pyproject.toml)."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_training_imports_outside_the_repository(tmp_path):
    r = subprocess.run([sys.executable, "-c", "import training, training.data; print(training.__file__)"],
                       cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, f"`import training` fails outside the repo (run training/setup.sh): {r.stderr[-500:]}"
    assert Path(r.stdout.strip()).resolve().parent == ROOT / "training"
