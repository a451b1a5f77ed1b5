"""The house has no import circle: ``scripts/import_graph.py`` finds none in the Rust crates (module level,
code paths only) or in ``training/`` (every import), and it does find a circle where one is built."""
import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def load():
    spec = importlib.util.spec_from_file_location("import_graph", ROOT / "scripts" / "import_graph.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["import_graph"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_no_circle_in_crates_or_training(capsys):
    ig = load()
    assert ig.main(["--check"]) == 0, capsys.readouterr().out


def test_a_built_circle_is_found(tmp_path):
    ig = load()
    src = tmp_path / "src"
    (src / "kernels").mkdir(parents=True)
    (src / "a.rs").write_text("use crate::b::X;\n// crate::c is only a comment\n")
    (src / "b.rs").write_text("pub struct X;\nfn f() { crate::a::g(); }\n")
    (src / "c.rs").write_text("#[cfg(test)]\nmod tests {\n    use crate::a::*;\n}\n")
    (src / "kernels" / "mod.rs").write_text("pub mod k;\n")
    (src / "kernels" / "k.rs").write_text("use super::super::c;\nuse crate::c::Y;\n")
    g = ig.rust_graph(src)
    assert g["a"] == {"b"} and g["b"] == {"a"} and g["c"] == set() and g["kernels::k"] == {"c"}
    assert ig.circles(g) == [["a", "b"]]
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "x.py").write_text("def f():\n    from . import y\n")
    (pkg / "y.py").write_text("from pkg import x\n")
    (pkg / "z.py").write_text("import os\n")
    assert ig.circles(ig.python_graph(pkg)) == [["x", "y"]]
