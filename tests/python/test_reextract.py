"""scripts/reextract_report.py: the re-extraction figure the README quotes (needs ../shared/data and dlib)."""
import importlib.util
import json
from pathlib import Path

import pytest

from conftest import ROOT


def _script():
    spec = importlib.util.spec_from_file_location("reextract_report", ROOT / "scripts" / "reextract_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_missing_data_folder_is_a_named_error(tmp_path, capsys):
    assert _script().main(["--data", str(tmp_path / "nowhere"), "--out", str(tmp_path)]) == 1
    assert "clips.tsv not found" in capsys.readouterr().err


def test_one_clip_reextracts_close_to_the_reference(shared_data, tmp_path):
    pytest.importorskip("dlib", reason="dlib not installed (bash training/setup.sh installs dlib-bin)")
    mod = _script()
    clips = mod.pick_clips(shared_data, 1)
    assert clips, "no clip of 2-10 s with a full reference detection"
    assert mod.main(["--data", str(shared_data), "--clip", clips[0], "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "reextract.json").read_text())["clips"]
    assert len(rows) == 1 and rows[0]["frames_compared"] > 0.9 * rows[0]["reference_frames"]
    assert rows[0]["mean_error_iod"] < 0.03                # the report measures 0.3-1.5% per clip
    assert "| clip |" in (tmp_path / "reextract.md").read_text()
