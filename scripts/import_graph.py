"""The module import graph of the Rust crates and of ``training/``, and its circles.

    python scripts/import_graph.py            # every crate under crates/ and the training package
    python scripts/import_graph.py --dot      # also the graph in Graphviz dot form
    python scripts/import_graph.py --check    # exit 1 when any circle exists

Rust: a module is a file under a crate's ``src/`` (``kernels/linear.rs`` is ``kernels::linear``; a
``mod.rs`` is its folder). An edge A -> B is any ``crate::B`` (or ``super::B`` from a submodule) path in A's
code; comments and doc links are not code, and ``#[cfg(test)]`` modules (tests beside the code they test)
are left out (and so are the `tests.rs` files such a module lives in), so a test that drives the whole model does not make a kernel import the model. A module's
edge to its own parent folder (``kernels::linear`` -> ``kernels``) counts only when it names the parent's
own items. Python: every ``import``/``from ... import`` of another ``training`` module, at any depth of
the file (a function-level import is an edge too).

A circle is a strongly connected component of more than one module (Tarjan's algorithm).
"""
from __future__ import annotations

import argparse
import ast
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def strip_rust(text: str) -> str:
    """Rust source without comments, string literals and ``#[cfg(test)]`` modules."""
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    text = re.sub(r"//[^\n]*", "", text)
    text = re.sub(r'r#*"(?:.|\n)*?"#*', '""', text)
    text = re.sub(r'"(?:\\.|[^"\\])*"', '""', text)
    out, i = [], 0
    for m in re.finditer(r"#\[cfg\(test\)\]\s*(?:#\[[^\]]*\]\s*)*mod\s+\w+\s*(\{|;)", text):
        if m.start() < i:
            continue
        out.append(text[i:m.start()])
        if m.group(1) == ";":
            i = m.end()
            continue
        depth, j = 1, m.end()
        while j < len(text) and depth:
            depth += {"{": 1, "}": -1}.get(text[j], 0)
            j += 1
        i = j
    out.append(text[i:])
    return "".join(out)


def rust_modules(src: Path) -> dict[str, Path]:
    """``{"kernels::linear": path, ...}`` of one crate's ``src``."""
    mods = {}
    for p in sorted(src.rglob("*.rs")):
        rel = p.relative_to(src).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "mod":
            parts = parts[:-1]
        if parts in (["lib"], ["main"]) or parts[:1] == ["bin"] or parts[-1] == "tests":
            continue
        mods["::".join(parts)] = p
    return mods


def rust_graph(src: Path) -> dict[str, set[str]]:
    mods = rust_modules(src)
    graph = {m: set() for m in mods}
    for name, path in mods.items():
        code = strip_rust(path.read_text())
        parent = name.rsplit("::", 1)[0] if "::" in name else ""
        targets = [m.group(1) for m in re.finditer(r"\bcrate((?:::\w+)+)", code)]
        targets = [t[2:] for t in targets]
        for m in re.finditer(r"(?<!::)\bsuper((?:::\w+)+)", code):
            # `super::super::x` climbs one module per `super`
            base, rest = name.split("::")[:-1], m.group(1)[2:].split("::")
            while rest and rest[0] == "super":
                base, rest = base[:-1], rest[1:]
            targets.append("::".join(base + rest))
        for m in re.finditer(r"\buse\s+crate::\{([^}]*)\}", code):
            targets += [t.strip() for t in m.group(1).split(",") if t.strip()]
        for t in targets:
            parts = t.split("::")
            # the longest module path that the path names
            best = None
            for k in range(len(parts), 0, -1):
                cand = "::".join(parts[:k])
                if cand in mods:
                    best = cand
                    break
            if best is None or best == name:
                continue
            if name.startswith(best + "::") and best == parent and len(parts) > 1 and \
                    "::".join(parts[:2]) in mods:
                continue
            graph[name].add(best)
    return graph


def python_graph(pkg: Path) -> dict[str, set[str]]:
    names = {p.stem for p in pkg.glob("*.py") if p.stem != "__init__"}
    graph = {n: set() for n in names}
    for n in names:
        tree = ast.parse((pkg / f"{n}.py").read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                mod = node.module or ""
                if node.level == 1 and not mod or mod == pkg.name:
                    graph[n].update(a.name for a in node.names if a.name in names)
                elif node.level == 1 and mod.split(".")[0] in names:
                    graph[n].add(mod.split(".")[0])
                elif mod.startswith(pkg.name + "."):
                    graph[n].add(mod.split(".")[1])
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith(pkg.name + "."):
                        graph[n].add(a.name.split(".")[1])
        graph[n].discard(n)
        graph[n] &= names
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]
    sys.setrecursionlimit(10000)

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dot", action="store_true", help="print each graph in Graphviz dot form")
    ap.add_argument("--check", action="store_true", help="exit 1 when any circle exists")
    args = ap.parse_args(argv)
    graphs = {f"crates/{c.name}": rust_graph(c / "src") for c in sorted((ROOT / "crates").iterdir())
              if (c / "src").is_dir()}
    graphs["training"] = python_graph(ROOT / "training")
    bad = 0
    for name, g in graphs.items():
        cs = circles(g)
        bad += len(cs)
        print(f"{name}: {len(g)} modules, {sum(map(len, g.values()))} imports, "
              f"{'no circle' if not cs else f'{len(cs)} circle(s)'}")
        for c in cs:
            print("  circle: " + " <-> ".join(c))
            for a in c:
                inside = sorted(set(g[a]) & set(c))
                print(f"    {a} -> {', '.join(inside)}")
        if args.dot:
            print(f'  digraph "{name}" {{')
            for a in sorted(g):
                for b in sorted(g[a]):
                    print(f'    "{a}" -> "{b}";')
            print("  }")
    return 1 if (args.check and bad) else 0


if __name__ == "__main__":
    sys.exit(main())
