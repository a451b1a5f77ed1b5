"""The `training` package imports from any folder once `training/setup.sh` installed it (pyproject.toml)."""
import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_training_imports_outside_the_repository(tmp_path):
    r = subprocess.run([sys.executable, "-c", "import training, training.data; print(training.__file__)"],
                       cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, f"`import training` fails outside the repo (run training/setup.sh): {r.stderr[-500:]}"
    # The editable install points at the checkout that owns the .venv: this one, or (a git worktree whose
    # .venv links to another checkout's) that checkout.
    owners = {ROOT / "training", Path(sys.prefix).resolve().parent / "training"}
    assert Path(r.stdout.strip()).resolve().parent in owners


def test_pyproject_installs_the_training_package():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert meta["tool"]["setuptools"]["packages"] == ["training"]
    assert (ROOT / "training" / "__init__.py").is_file()
    floor = re.fullmatch(r">=\s*(\d+)\.(\d+)", meta["project"]["requires-python"])
    assert floor and sys.version_info[:2] >= (int(floor[1]), int(floor[2])), "the .venv's Python is below requires-python"
    # dependencies come from the pinned requirements, which setuptools reads line by line: pins only
    assert "dependencies" in meta["project"]["dynamic"]
    files = meta["tool"]["setuptools"]["dynamic"]["dependencies"]["file"]
    assert files == ["training/requirements.txt"]
    lines = [l.split("#")[0].strip() for l in (ROOT / files[0]).read_text().splitlines()]
    pins = [l for l in lines if l]
    assert pins and all(re.fullmatch(r"[A-Za-z0-9_.-]+==[A-Za-z0-9_.+-]+", p) for p in pins), pins


def test_readme_quick_start_opens_with_the_viewer_and_the_tests():
    """Project rule (CI reads the README's test command): Quick start's first commands are the viewer and `cargo test`."""
    text = (ROOT / "README.md").read_text()
    quick = text.split("## Quick start", 1)[1]
    block = quick.split("```sh\n", 1)[1].split("```", 1)[0]
    commands = [l.split("#")[0].strip() for l in block.splitlines() if l.strip()]
    assert commands[:2] == ["cargo run --bin viewer", "cargo test"], commands
