"""The import graph of bayescal: layers only import downward, and there are no cycles.

Layers, top to bottom (a module may import its own layer or any lower one)::

    commands, cli  ->  report, export  ->  qa, acquire  ->  pipeline, simulate  ->  io
    ->  bayes  ->  calib  ->  errors, _version, _signals, _status, data
"""

import ast
import pathlib

import pytest

PKG = pathlib.Path(__file__).resolve().parents[1] / "bayescal"

LAYERS = [
    {"commands", "cli", "__main__"},
    {"report", "export", "fleet"},
    {"qa", "acquire"},
    {"pipeline", "simulate", "validation", "survey"},
    {"io"},
    {"bayes"},
    {"calib"},
    {"errors", "_version", "_signals", "_status", "data"},
]
RANK = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _unit(module):
    """The layer unit of a dotted module name inside bayescal (``bayescal.io.x`` -> ``io``)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def module_name(path):
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path):
    """Every bayescal module that the file imports (at any depth, lazily or not)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    me = module_name(path)
    pkg = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("bayescal")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("bayescal"):
                out.add(mod)
                out |= {f"{mod}.{a.name}" for a in node.names}
    return out


def graph():
    g = {}
    for path in PKG.rglob("*.py"):
        g[module_name(path)] = imports_of(path)
    return g


def violations(g):
    """(importer, imported) pairs where a lower layer imports a higher one."""
    bad = []
    for mod, deps in g.items():
        u = _unit(mod)
        if u is None:  # bayescal/__init__.py is the public API: it may import anything
            continue
        for d in deps:
            v = _unit(d)
            if v is None or v not in RANK or d not in g:
                continue
            if RANK[v] < RANK[u]:
                bad.append((mod, d))
    return bad


def test_every_unit_has_a_layer():
    units = {_unit(m) for m in graph()} - {None}
    assert units <= set(RANK), f"modules outside every layer: {sorted(units - set(RANK))}"


def test_layers_import_only_downward():
    assert violations(graph()) == []


def test_check_catches_an_upward_import(tmp_path):
    g = graph()
    g["bayescal.calib.tensor"] = g["bayescal.calib.tensor"] | {"bayescal.report.plots"}
    assert ("bayescal.calib.tensor", "bayescal.report.plots") in violations(g)


def test_no_import_cycles():
    full = graph()
    g = {m: {d for d in deps if d in full} for m, deps in full.items()}
    seen, stack, cycles = set(), [], []

    def visit(m):
        if m in stack:
            cycles.append([*stack[stack.index(m):], m])
            return
        if m in seen:
            return
        seen.add(m)
        stack.append(m)
        for d in g.get(m, ()):
            if d != m and not m.startswith(d + "."):  # a package's own __init__ is not a cycle
                visit(d)
        stack.pop()

    for m in sorted(g):
        if m != "bayescal":
            visit(m)
    cycles = [c for c in cycles if "bayescal" not in c]
    assert cycles == []


@pytest.mark.parametrize("limit", [600])
def test_modules_stay_small(limit):
    big = {str(p.relative_to(PKG)): n for p in PKG.rglob("*.py")
           if (n := len(p.read_text(encoding="utf-8").splitlines())) > limit}
    assert big == {}
