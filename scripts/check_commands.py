"""Run every shell command of the docs: ``python scripts/check_commands.py [--list] [FILE.md ...]``
(default: README.md and docs/*.md). Standard library only. Exits 1 if a command failed or is unclassified.

What is a command: each line of a fenced code block tagged ``sh``, ``bash``, ``shell`` or ``console`` (or
untagged, when every line of the block starts like a command: ``cargo``, ``python``, ``.venv/bin/...``,
``bash``, a ``$`` prompt, ...; other tags such as ``toml`` or ``rust`` are never shell). Lines ending in
``\\`` are joined with the next; comments (``# ...``) and ``$`` prompts are stripped; in ``console``
blocks only the ``$`` lines are commands (the rest is output).

How it is run: ``RULES`` below classifies each command by the first pattern that matches it:

- ``run``: as written (``info``, ``list``, ``--help``, short ``generate`` runs, ...);
- ``smoke``: a long command in a quick form the tool supports, said per command: ``--help`` appended
  (also each ``--flag`` of the command must appear in that help), a one-minute ``--minutes`` budget,
  ``cargo test --no-run``, ``pytest --collect-only``; GUI commands (the viewer) get ``--help``;
- ``skip``: not run, with the reason printed (installers: ``apt-get``, ``pip install``, ``cargo install``,
  ``training/setup.sh``);
- a rule may need ``../shared/data`` (``$HEADMOTION_DATA``) or programs on PATH: without them the
  command is skipped with the reason.

A command no rule matches fails the check (file:line and the command are printed): a new doc command
must be classified here. ``cargo run --release`` is run in the dev profile (``--release`` dropped: it
reuses the dependencies ``cargo test`` compiled instead of a release build of everything; only the
workspace's crates build once more, without the tests' ``bundled`` feature; ``--release`` keeps it). Commands run from the repository
root, one after another in document order, with a timeout (``--timeout``, default 600 s); what they write
goes to a temporary folder instead of the repository (``--out``/``--export`` values, ``> FILE``
redirects and the output folders a rule names), and a later command that reads such a file (e.g. the
README's ``generate --model my-rnn.safetensors`` after the training command that exports it) reads it
from there; the folder is deleted at the end (``--keep`` keeps it).

Prints one line per command (file:line, status, seconds, mode, command) and a summary; ``--list``
prints the classification without running anything (exit 1 if a command is unclassified); ``-k TEXT``
runs only the commands containing TEXT. The check is in .ci/run (after ``cargo test``, whose build the
cargo commands reuse).
"""
from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("HEADMOTION_DATA", ROOT.parent / "shared" / "data"))
FENCE = re.compile(r"^\s*(```+|~~~+)\s*([^\s`]*)")
SHELL_TAGS = {"sh", "bash", "shell", "console", "zsh"}
# the first word of a line of an untagged block that makes it a shell block
COMMAND_WORDS = re.compile(
    r"^(\$ |(sudo )?(cargo|rustup|python3?|\.venv/bin/\S+|bash|sh|git|pip3?|uv|apt(-get)?|make|cd|export|"
    r"torchrun|npm|docker|curl|wget|scripts/\S+)(\s|$))")


@dataclass(frozen=True)
class Command:
    """One shell command of a doc: where it is and its text (comments, prompt and continuations gone)."""
    file: str
    line: int
    text: str


@dataclass(frozen=True)
class Rule:
    """How to run the commands that ``pattern`` matches (``re.search`` on the command's text)."""
    pattern: str
    mode: str                      # "run" | "smoke" | "skip"
    why: str = ""                  # smoke: what is changed; skip: why it is not run
    subs: tuple = ()               # smoke: (regex, replacement) applied in turn; {scratch} = the temp folder
    help: bool = False             # smoke: append --help and check the command's --flags are in the help
    needs: tuple = ()              # "data" (../shared/data) and/or programs that must be on PATH
    outputs: tuple = ()            # positional words (1 = the first after the program) naming outputs


# First match wins. Keep the patterns specific enough that a new kind of command falls through to
# "unclassified" and has to be added here.
CARGO_RUN = r"^cargo run (--release )?"
RULES: list[Rule] = [
    Rule(r"^(sudo )?apt(-get)? ", "skip", "installs system packages"),
    Rule(r"^((\S*/)?pip3? install|\S*python\S* -m pip install|uv pip install) ", "skip", "installs Python packages"),
    Rule(r"^cargo install ", "skip", "installs a cargo binary"),
    Rule(r"^bash training/setup\.sh$", "skip",
         "installs the Python packages; .ci/run runs it as written (its `python setup` step)"),
    Rule(r"^cargo test( |$)", "smoke", "--no-run: builds the tests without running them (.ci/run runs them)",
         subs=((r"^cargo test", "cargo test --no-run"),)),
    Rule(CARGO_RUN + r"--bin viewer -- (--help|--version)$", "run"),
    Rule(CARGO_RUN + r"--bin viewer( |$)", "smoke", "--help: a GUI", help=True),
    Rule(CARGO_RUN + r"--bin headmotion -- (--help|--version|info|list|completions|render|bench --quick)( |$)",
         "run"),
    Rule(CARGO_RUN + r"--bin headmotion -- generate ", "run"),
    Rule(r"^bash scripts/viewer_screenshots\.sh( |$)", "run", needs=("Xvfb", "import", "compare"), outputs=(1,)),
    Rule(r"^\.venv/bin/python -m pytest( |$)", "smoke",
         "--collect-only: collects the tests without running them (.ci/run runs them)",
         subs=((r"^(\.venv/bin/python -m pytest)", r"\1 --collect-only -q -p no:cacheprovider"),)),
    Rule(r"^\.venv/bin/torchrun .*-m training\.\w+ ", "smoke", "--help: a multi-process training run", help=True),
    Rule(r"^\.venv/bin/python -m training\.train .*--device cuda", "smoke", "--help: a GPU training run", help=True),
    Rule(r"^\.venv/bin/python -m training\.train .*--minutes ", "smoke",
         "one-minute budget (--minutes 1), run folder in the temp folder",
         subs=((r"--minutes \S+", "--minutes 1"), (r"$", " --out {scratch}/train-run")), needs=("data",)),
    Rule(r"^\.venv/bin/python -m training\.pipeline \S+ status(\s+#.*)?$", "run"),
    Rule(r"^\.venv/bin/python -m training\.pipeline \S+ train( |$)", "smoke",
         "--dry-run: prints every training command of the plan, runs none",
         subs=((r"^(.*?)(\s+#.*)?$", r"\1 --dry-run"),)),
    Rule(r"^\.venv/bin/python -m training\.pipeline \S+ (select|ship|eval)( |$)", "smoke",
         "--help: ships into assets/models or scores for minutes", help=True),
]

OUTPUT_FLAGS = ("--out", "--export")
REDIRECT = re.compile(r"^\d*>>?$")
OPERATOR = re.compile(r"\s(\d*>>?|\||&&|;)(\s|$)")


def shell_lines(text: str, name: str) -> list[Command]:
    """The commands of the shell code blocks of one markdown text."""
    out: list[Command] = []
    block: list[tuple[int, str]] | None = None
    tag = fence = ""
    for n, line in enumerate(text.splitlines(), 1):
        m = FENCE.match(line)
        if block is None:
            if m:
                block, fence, tag = [], m.group(1), m.group(2).lower()
            continue
        if m and m.group(1).startswith(fence) and not m.group(2):
            out.extend(block_commands(block, tag, name))
            block = None
            continue
        block.append((n, line))
    return out


def block_commands(block: list[tuple[int, str]], tag: str, name: str) -> list[Command]:
    if tag and tag not in SHELL_TAGS:
        return []
    lines = [(n, l.strip()) for n, l in block]
    if not tag:
        meaningful = [l for _, l in lines if l and not l.startswith("#")]
        if not meaningful or not all(COMMAND_WORDS.match(l) for l in meaningful):
            return []
    cmds: list[Command] = []
    pending: tuple[int, str] | None = None
    for n, l in lines:
        if tag == "console" and pending is None:
            if not l.startswith("$ "):
                continue  # output
        if pending is None and l.startswith("$ "):
            l = l[2:]
        l = strip_comment(l).strip()
        if pending is not None:
            l = pending[1] + " " + l
            n = pending[0]
            pending = None
        if l.endswith("\\"):
            pending = (n, l[:-1].rstrip())
            continue
        if l:
            cmds.append(Command(name, n, re.sub(r"\s+", " ", l)))
    if pending is not None and pending[1]:
        cmds.append(Command(name, pending[0], pending[1]))
    return cmds


def strip_comment(line: str) -> str:
    """The line up to a ``#`` that starts a shell comment (at the start or after a blank, not in quotes)."""
    quote = ""
    for i, c in enumerate(line):
        if quote:
            if c == quote:
                quote = ""
        elif c in "'\"":
            quote = c
        elif c == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i]
    return line


def classify(cmd: Command) -> Rule | None:
    for rule in RULES:
        if re.search(rule.pattern, cmd.text):
            return rule
    return None


def words(text: str) -> list[str]:
    try:
        return shlex.split(text)
    except ValueError:
        return text.split()


def program_flags(text: str) -> list[str]:
    """The long options a command passes to its program: after ``--`` (cargo run) or ``-m MODULE``."""
    w = words(text)
    start = 0
    for i, x in enumerate(w):
        if x == "--":
            start = i + 1
        elif x == "-m" and i + 1 < len(w):
            start = i + 2
    if start == 0 and w[:1] == ["cargo"]:
        return []  # cargo's own flags only (`cargo run --bin viewer`)
    flags = []
    for x in w[start:]:
        if REDIRECT.match(x) or x in ("|", "&&", ";"):
            break
        if x.startswith("--") and len(x) > 2:
            flags.append(x.split("=", 1)[0])
    return flags


def output_names(text: str, rule: Rule) -> list[str]:
    """The relative paths a command writes: ``--out``/``--export`` values, ``>`` targets, rule outputs."""
    w = words(text)
    names = []
    for i, x in enumerate(w):
        if (x in OUTPUT_FLAGS or REDIRECT.match(x)) and i + 1 < len(w):
            names.append(w[i + 1])
        elif "=" in x and x.split("=", 1)[0] in OUTPUT_FLAGS:
            names.append(x.split("=", 1)[1])
    positional = [x for x in w[1:] if not x.startswith("-")]
    for k in rule.outputs:
        if 0 < k <= len(positional) - 1:
            names.append(positional[k])  # positional[0] is the script itself (bash SCRIPT ARG1 ...)
    return [n for n in names if n and not os.path.isabs(n) and not n.startswith(("$", "~"))]


def replace_word(text: str, name: str, new: str) -> str:
    return re.sub(r"(?<![^\s=>])" + re.escape(name) + r"(?![^\s;|&])", lambda _: new, text)


def smoke_text(cmd: Command, rule: Rule, scratch: str, written: dict[str, str], release: bool) -> str:
    """The command as it is run: the rule's changes, outputs (and earlier outputs it reads) in scratch."""
    text = cmd.text
    if not release:
        text = re.sub(r"^cargo run --release ", "cargo run ", text)
    for name in output_names(cmd.text, rule):
        written[name] = os.path.join(scratch, name)
    for name, path in sorted(written.items(), key=lambda kv: -len(kv[0])):
        text = replace_word(text, name, shlex.quote(path))
    if rule.mode == "smoke":
        for pattern, repl in rule.subs:
            text = re.sub(pattern, repl.replace("{scratch}", shlex.quote(scratch)), text, count=1)
        if rule.help:
            if text.startswith("cargo run") and not re.search(r"\s--(\s|$)", text):
                text += " --"
            m = OPERATOR.search(text)
            text = text[:m.start()] + " --help" + text[m.start():] if m else text + " --help"
    return text


def mode_text(cmd: Command, rule: Rule | None, release: bool) -> str:
    if rule is None:
        return "no rule matches it: add one to RULES in scripts/check_commands.py"
    if rule.mode == "skip":
        return f"skip: {rule.why}"
    parts = [rule.why] if rule.mode == "smoke" else []
    if not release and cmd.text.startswith("cargo run --release "):
        parts.append("dev build (--release dropped: cargo test's dependencies)")
    return ("smoke: " + "; ".join(parts)) if parts else "as written"


def missing_needs(rule: Rule) -> str:
    for need in rule.needs:
        if need == "data":
            if not (DATA / "clips.tsv").is_file():
                return f"needs the shared data ({DATA} has no clips.tsv; set HEADMOTION_DATA)"
        elif shutil.which(need) is None:
            return f"needs `{need}` on PATH"
    return ""


@dataclass
class Result:
    cmd: Command
    status: str  # ok | FAIL | skip | UNCLASSIFIED
    seconds: float = 0.0
    mode: str = ""
    detail: list[str] = field(default_factory=list)


def run_one(text: str, timeout: float) -> tuple[int | None, str, str, float]:
    """(exit code or None on timeout, stdout, stderr, seconds) of ``bash -c text`` at the repo root."""
    t0 = time.monotonic()
    p = subprocess.Popen(["bash", "-c", text], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         stdin=subprocess.DEVNULL, text=True, errors="replace", start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
        code: int | None = p.returncode
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        code = None
    return code, out, err, time.monotonic() - t0


def check(cmds: list[Command], args) -> list[Result]:
    results = []
    scratch = tempfile.mkdtemp(prefix="check_commands-")
    written: dict[str, str] = {}   # output name -> its path in scratch
    made_by: dict[str, tuple[str, bool]] = {}  # output name -> (file:line of its writer, written ok)
    try:
        for cmd in cmds:
            rule = classify(cmd)
            mode = mode_text(cmd, rule, args.release)
            where = f"{cmd.file}:{cmd.line}"
            if rule is None:
                results.append(report(Result(cmd, "UNCLASSIFIED", mode=mode)))
                continue
            reason = rule.why if rule.mode == "skip" else missing_needs(rule)
            if not reason:
                for w in words(cmd.text):
                    if w in made_by and not made_by[w][1] and w not in output_names(cmd.text, rule):
                        reason = f"reads {w}, which {made_by[w][0]} did not write"
                        break
            if reason:
                for name in output_names(cmd.text, rule):
                    made_by[name] = (where, False)
                results.append(report(Result(cmd, "skip", mode=f"skip: {reason}")))
                continue
            text = smoke_text(cmd, rule, scratch, written, args.release)
            for name in output_names(cmd.text, rule):
                os.makedirs(os.path.dirname(written[name]) or scratch, exist_ok=True)
            if args.list:
                results.append(report(Result(cmd, "listed", mode=mode,
                                             detail=[f"runs: {text}"] if text != cmd.text else [])))
                continue
            code, out, err, secs = run_one(text, args.timeout)
            detail = [] if text == cmd.text else [f"ran: {text}"]
            ok = code == 0
            if code is None:
                detail.append(f"timed out after {args.timeout:.0f} s")
            elif code != 0:
                detail.append(f"exit code {code}")
            if ok and rule.help:
                absent = [f for f in program_flags(cmd.text) if not re.search(
                    r"(?<![\w-])" + re.escape(f) + r"(?![\w-])", out)]
                if absent:
                    ok = False
                    detail.append(f"not in the --help output: {' '.join(absent)}")
            if not ok:
                tail = (out + err).strip().splitlines()[-15:]
                detail += ["| " + l for l in tail]
            for name in output_names(cmd.text, rule):
                made_by[name] = (where, ok)
            results.append(report(Result(cmd, "ok" if ok else "FAIL", secs, mode, detail)))
    finally:
        if args.keep:
            print(f"check_commands: outputs kept in {scratch}", file=sys.stderr)
        else:
            shutil.rmtree(scratch, ignore_errors=True)
    return results


def report(r: Result) -> Result:
    secs = f"{r.seconds:6.1f} s" if r.status in ("ok", "FAIL") else "       -"
    print(f"{r.cmd.file}:{r.cmd.line}: {r.status:<4} {secs}  [{r.mode}]  {r.cmd.text}", flush=True)
    for d in r.detail:
        print(f"    {d}", flush=True)
    return r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="*", help="markdown files (default README.md and docs/*.md)")
    ap.add_argument("--list", action="store_true", help="print each command's classification, run nothing")
    ap.add_argument("-k", dest="only", default="", help="only the commands whose text contains this")
    ap.add_argument("--timeout", type=float, default=600, help="seconds per command (default 600)")
    ap.add_argument("--release", action="store_true", help="keep `cargo run --release` (default: the dev profile)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder of the outputs")
    args = ap.parse_args(argv)
    files = [Path(a).resolve() for a in args.files] or [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    cmds = []
    for f in files:
        name = str(f.relative_to(ROOT)) if f.is_relative_to(ROOT) else str(f)
        cmds += [c for c in shell_lines(f.read_text(encoding="utf-8"), name) if args.only in c.text]
    t0 = time.monotonic()
    results = check(cmds, args)
    count = {s: sum(r.status == s for r in results) for s in ("ok", "FAIL", "skip", "UNCLASSIFIED", "listed")}
    ran = [r for r in results if r.status in ("ok", "FAIL", "listed")]
    smoke = sum(r.mode.startswith("smoke") for r in ran)
    print(f"check_commands: {len(results)} command(s) in {len(files)} file(s): "
          f"{len(ran)} {'to run' if args.list else 'run'} ({len(ran) - smoke} as written, {smoke} in a smoke mode)"
          + ("" if args.list else f", {count['ok']} ok, {count['FAIL']} failed")
          + f"; {count['skip']} skipped; {count['UNCLASSIFIED']} unclassified; {time.monotonic() - t0:.0f} s")
    return 1 if count["FAIL"] or count["UNCLASSIFIED"] else 0


if __name__ == "__main__":
    sys.exit(main())
