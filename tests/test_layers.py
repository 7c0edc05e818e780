"""The house's floors, enforced on every import in the package (function-level ones too).

Each package imports only packages on floors below its own (docs/architecture.md, "Floors").
Two packages on one floor never import each other. On top of the order:

* the laws and the references (``blocks/controllers``, ``blocks/references``) never import
  the HAL: they see numbers, not devices; only the tick wires a law to a backend;
* nothing imports ``cli``;
* the module graph has no cycle, also within a package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "puncture_rt"

#: lowest first; the root module (``puncture_rt/__init__.py``, the version) counts as core
FLOORS: list[set[str]] = [
    {"core"},
    {"config"},
    {"hal", "recording"},
    {"blocks", "analysis", "telemetry"},
    {"tick"},
    {"run"},
    {"service", "replay"},
    {"apps"},
    {"cli"},
]
FLOOR = {pkg: i for i, floor in enumerate(FLOORS) for pkg in floor}
#: (importing area prefix, forbidden module prefix): rules beyond the floor order
RULES = [("blocks/controllers", "puncture_rt.hal"), ("blocks/references", "puncture_rt.hal")]


def _module(path: Path) -> str:
    return ".".join(("puncture_rt", *path.relative_to(PKG).with_suffix("").parts)).removesuffix(".__init__")


MODULES = {_module(p): p for p in PKG.rglob("*.py")}


def _imports(path: Path) -> set[str]:
    """Every package module that ``path`` imports, absolute (relative imports resolved)."""
    mod = _module(path)
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = pkg.rsplit(".", node.level - 1)[0] if node.level > 1 else pkg
                base = f"{parent}.{base}" if base else parent
            for a in node.names:
                full = f"{base}.{a.name}"
                out.add(full if full in MODULES else base)
    return {m for m in out if m.split(".")[0] == "puncture_rt"}


def _area(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and (len(parts) > 2 or MODULES[module].name == "__init__.py") else "core"


GRAPH = {m: {i for i in _imports(p) if i in MODULES and i != m} for m, p in MODULES.items()}


def test_every_package_has_a_floor() -> None:
    assert {_area(m) for m in MODULES} <= set(FLOOR), sorted({_area(m) for m in MODULES} - set(FLOOR))


def test_each_package_imports_only_lower_floors() -> None:
    bad = sorted(f"{m} -> {i}" for m, deps in GRAPH.items() for i in deps
                 if _area(i) != _area(m) and FLOOR[_area(i)] >= FLOOR[_area(m)])
    assert not bad


@pytest.mark.parametrize("area,forbidden", RULES, ids=[f"{a}-not-{f.split('.')[-1]}" for a, f in RULES])
def test_area_does_not_import(area: str, forbidden: str) -> None:
    files = sorted((PKG / area).rglob("*.py"))
    assert files, area
    bad = {str(f.relative_to(PKG)): sorted(i for i in _imports(f) if i == forbidden or i.startswith(forbidden + "."))
           for f in files}
    assert not {k: v for k, v in bad.items() if v}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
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


def test_the_import_graph_has_no_cycle() -> None:
    assert not _cycles(GRAPH)


def test_the_checkers_can_fail() -> None:
    """The rules above must be able to fail: a cycle is found, an upward import is seen, and the
    checker sees the tick's imports of both the HAL and the laws."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    seen = set().union(*(GRAPH[m] for m in MODULES if _area(m) == "tick"))
    assert any(i.startswith("puncture_rt.hal") for i in seen)
    assert any(i.startswith("puncture_rt.blocks.controllers") for i in seen)
    assert FLOOR["hal"] < FLOOR["blocks"] < FLOOR["tick"] < FLOOR["cli"]


# --------------------------------------------------------------------- sizes (scripts/sizes.py)

#: size-rule entries allowed for now (none: every file and function keeps the rules or says why)
KNOWN_SIZES: set[tuple[str, str]] = set()


def _sizes() -> dict[str, object]:
    import importlib.util

    path = PKG.parents[1] / "scripts" / "sizes.py"
    spec = importlib.util.spec_from_file_location("_sizes_script", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    result: dict[str, object] = mod.measure(PKG)
    return result


def test_no_new_file_or_function_breaks_the_size_rules() -> None:
    """No file over 500 lines, no function over 80 lines or 8 parameters without a comment saying why."""
    sizes = _sizes()
    files = sizes["files"]
    functions = sizes["functions"]
    assert isinstance(files, list) and isinstance(functions, list)
    found = {(str(f["path"]), "") for f in files} | {(str(f["path"]), str(f["name"])) for f in functions}
    new = sorted(found - KNOWN_SIZES)
    assert not new, [e for e in [*files, *functions] if (e["path"], e.get("name", "")) in new]


def test_the_size_rules_catch_a_long_function(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(85))
    (pkg / "m.py").write_text(f"def long():\n{body}\n\n\ndef many(a, b, c, d, e, f, g, h, i):\n    pass\n\n\n"
                              f"# why: a reason\ndef kept(a, b, c, d, e, f, g, h, i):\n    pass\n"
                              + "\n" * 420)
    import importlib.util

    spec = importlib.util.spec_from_file_location("_sizes_script", PKG.parents[1] / "scripts" / "sizes.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    got = mod.measure(pkg)
    assert [(f["name"], f["lines"], f["params"]) for f in got["functions"]] == [("long", 86, 0), ("many", 2, 9)]
    assert got["files"] == [{"path": "m.py", "lines": len((pkg / "m.py").read_text().splitlines())}]
