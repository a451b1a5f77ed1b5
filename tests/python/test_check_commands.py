"""scripts/check_commands.py: the extractor and the classifier (nothing is run)."""
import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("check_commands", ROOT / "scripts" / "check_commands.py")
cc = importlib.util.module_from_spec(_spec)
sys.modules["check_commands"] = cc  # dataclasses look their module up
_spec.loader.exec_module(cc)

MARKDOWN = """\
# Title

Prose with `cargo run --bin nothing` inline: not a command.

```sh
cargo test                    # a comment
# a whole-line comment
$ cargo run --bin headmotion -- generate \\
    --frames 10 --out a.gif   # joined
echo "# not a comment" && ls
```

```toml
[dependencies]
headmotion = { path = "x" }
```

```rust
fn main() {}
```

```
init.fc1: Linear(272 -> 2H)
```

```
.venv/bin/python -m training.train --help
```

```console
$ cargo run --bin viewer -- --help
Usage: viewer [OPTIONS]
```
"""


def test_extracts_shell_lines_only():
    cmds = cc.shell_lines(MARKDOWN, "x.md")
    assert [(c.line, c.text) for c in cmds] == [
        (6, "cargo test"),
        (8, "cargo run --bin headmotion -- generate --frames 10 --out a.gif"),
        (10, 'echo "# not a comment" && ls'),
        (27, ".venv/bin/python -m training.train --help"),
        (31, "cargo run --bin viewer -- --help"),
    ]


def test_classifies_and_rewrites():
    c = cc.Command("x.md", 1, "cargo run --release --bin viewer -- --face face2")
    rule = cc.classify(c)
    assert rule.mode == "smoke" and rule.help
    assert cc.smoke_text(c, rule, "/s", {}, release=False) == "cargo run --bin viewer -- --face face2 --help"
    assert cc.program_flags(c.text) == ["--face"]
    assert cc.classify(cc.Command("x.md", 1, "rm -rf /")) is None
    assert cc.classify(cc.Command("x.md", 1, "sudo apt-get install -y xvfb")).mode == "skip"

    written = {}
    gen = cc.Command("x.md", 1, "cargo run --bin headmotion -- completions bash > h.bash")
    assert cc.smoke_text(gen, cc.classify(gen), "/s", written, release=False).endswith("> /s/h.bash")
    train = cc.Command("x.md", 2, ".venv/bin/python -m training.train --minutes 25 --export m.safetensors")
    text = cc.smoke_text(train, cc.classify(train), "/s", written, release=False)
    assert text == ".venv/bin/python -m training.train --minutes 1 --export /s/m.safetensors --out /s/train-run"
    use = cc.Command("x.md", 3, "cargo run --bin headmotion -- generate --model m.safetensors --out w.gif")
    assert cc.smoke_text(use, cc.classify(use), "/s", written, release=False) == (
        "cargo run --bin headmotion -- generate --model /s/m.safetensors --out /s/w.gif")


def test_every_doc_command_is_classified():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "check_commands.py"), "--list"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "UNCLASSIFIED" not in out.stdout
    assert "cargo run" in out.stdout  # the README's commands were found
