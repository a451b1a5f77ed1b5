"""Shared pytest setup: the repository root on sys.path and the shared data location."""
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_NUM_THREADS", "1")

SHARED_DATA = Path(os.environ.get("HEADMOTION_DATA", ROOT.parent / "shared" / "data"))
SHARED_DATA_LONG = Path(os.environ.get("HEADMOTION_DATA_LONG", ROOT.parent / "shared" / "data-long"))


@pytest.fixture
def shared_data():
    """The shared real data folder, or a skip with the reason when it is absent."""
    if not (SHARED_DATA / "clips.tsv").is_file():
        pytest.skip(f"shared data not found at {SHARED_DATA} (set HEADMOTION_DATA to a folder with clips.tsv)")
    return SHARED_DATA


@pytest.fixture
def shared_data_both():
    """Both shared folders (../shared/data and the long clips of ../shared/data-long), or a skip naming the
    missing one."""
    for d, env in ((SHARED_DATA, "HEADMOTION_DATA"), (SHARED_DATA_LONG, "HEADMOTION_DATA_LONG")):
        if not (d / "clips.tsv").is_file():
            pytest.skip(f"shared data not found at {d} (set {env} to a folder with clips.tsv)")
    return SHARED_DATA, SHARED_DATA_LONG


@pytest.fixture(scope="session")
def fm():
    """The committed face model (assets/state/face_model.safetensors)."""
    from training import state

    return state.FaceModel.load(state.DEFAULT_PATH)


@pytest.fixture(scope="session")
def ref():
    """The fixtures' reference face, normalised, f32 (a test module may override it, e.g. in f64)."""
    import numpy as np

    from training import fixtures

    return fixtures.reference_face(fixtures.DEFAULT_OUT).astype(np.float32)
