"""The package is in layers (issue 30): each subpackage imports only the ones below it, and
no module imports itself back through others (no cycle).

``umbrella.solve`` < ``model`` < ``study`` < ``pipeline`` < ``figures`` < ``bench``: the
solvers know nothing of the jellyfish, the model nothing of files, the study nothing of
Snakemake, and nothing below draws or benchmarks.  Read from the source (``ast``), so a
deferred import inside a function counts as much as one at the top.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

import umbrella

ROOT = Path(umbrella.__file__).parent
ORDER = ("solve", "model", "study", "pipeline", "figures", "bench")


def imports_of(path):
    """The ``umbrella`` modules (and names) a source file imports; relative imports are
    reported as such (the layers are spelled out in full)."""
    found, relative = set(), []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                relative.append(node.module or ".")
            elif node.module and node.module.split(".")[0] == "umbrella":
                found.add(node.module)
                found.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "umbrella")
    return found, relative


def modules():
    out = {}
    for p in sorted(ROOT.rglob("*.py")):
        rel = p.relative_to(ROOT)
        if "__pycache__" in rel.parts:
            continue
        parts = rel.with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(("umbrella",) + parts)] = p
    return out


def layer(name):
    parts = name.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ORDER else None


def test_every_module_is_in_a_layer():
    loose = [m for m, p in modules().items() if m != "umbrella" and layer(m) is None]
    assert not loose, f"modules outside the layers {ORDER}: {loose}"


def test_imports_go_only_downward():
    up, rel = [], []
    for mod, path in modules().items():
        found, relative = imports_of(path)
        rel += [f"{mod}: from {r} import" for r in relative]
        here = layer(mod)
        if here is None:
            continue
        up += [f"{mod} -> {d}" for d in sorted(found)
               if layer(d) is not None and ORDER.index(layer(d)) > ORDER.index(here)]
    assert not rel, "relative imports: " + "; ".join(rel)
    assert not up, "imports up a layer: " + "; ".join(up)


def test_no_import_cycle():
    mods = modules()
    graph = {}
    for mod, path in mods.items():
        found, _ = imports_of(path)
        # a name imported from a module is an edge to that module unless it is a submodule
        deps = {d if d in mods else d.rsplit(".", 1)[0] for d in found}
        graph[mod] = {d for d in deps & set(mods) if d != mod and not d.startswith(mod + ".")
                      and not mod.startswith(d + ".")}
    state, cycles = {}, []

    def visit(u, stack):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                cycles.append(" -> ".join(stack[stack.index(v):] + [v]))
            elif v not in state:
                visit(v, stack)
        stack.pop()
        state[u] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert not cycles, "import cycles: " + "; ".join(cycles)


@pytest.mark.parametrize("source, expect", [
    ("from umbrella.bench.timing import md_table\n", "imports up a layer"),
    ("from .energy import Springs\n", "relative imports"),
])
def test_the_checks_catch_what_they_forbid(tmp_path, monkeypatch, source, expect):
    """The checks themselves can fail: a study module importing a benchmark, or a relative import."""
    bad = tmp_path / "umbrella" / "study"
    bad.mkdir(parents=True)
    (bad / "x.py").write_text(source)
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path / "umbrella")
    with pytest.raises(AssertionError, match=expect):
        test_imports_go_only_downward()


def test_the_cycle_check_finds_a_cycle(tmp_path, monkeypatch):
    pkg = tmp_path / "umbrella" / "model"
    pkg.mkdir(parents=True)
    (pkg / "a.py").write_text("from umbrella.model.b import f\n")
    (pkg / "b.py").write_text("from umbrella.model import a\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path / "umbrella")
    with pytest.raises(AssertionError, match="import cycles"):
        test_no_import_cycle()
