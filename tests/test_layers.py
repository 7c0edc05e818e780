"""The layout rules of ros2_control, enforced on every import in the package (function-level ones too).

controllers/ never imports hal/, hal/ never imports controllers/ (only loop/ wires them),
and nothing imports cli/.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "puncture_rt"


def _imports(path: Path) -> set[str]:
    """Every module that ``path`` imports, absolute (relative imports resolved)."""
    mod = ".".join(("puncture_rt", *path.relative_to(PKG).with_suffix("").parts))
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
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


def _area(path: Path) -> str:
    return path.relative_to(PKG).parts[0] if len(path.relative_to(PKG).parts) > 1 else ""


#: (area of the importing module, forbidden prefix)
RULES = [("controllers", "puncture_rt.hal"), ("hal", "puncture_rt.controllers")]


@pytest.mark.parametrize("area,forbidden", RULES, ids=[f"{a}-not-{f.split('.')[-1]}" for a, f in RULES])
def test_area_does_not_import(area: str, forbidden: str) -> None:
    files = sorted((PKG / area).rglob("*.py"))
    assert files, area
    bad = {str(f.relative_to(PKG)): sorted(i for i in _imports(f) if i == forbidden or i.startswith(forbidden + "."))
           for f in files}
    assert not {k: v for k, v in bad.items() if v}


def test_nothing_imports_the_cli() -> None:
    bad = {str(f.relative_to(PKG)): sorted(i for i in _imports(f) if i.startswith("puncture_rt.cli"))
           for f in PKG.rglob("*.py") if _area(f) != "cli"}
    assert not {k: v for k, v in bad.items() if v}


def test_the_checker_sees_imports() -> None:
    """The rules above must be able to fail: the checker finds the loop's imports of both sides."""
    seen = set().union(*(_imports(f) for f in (PKG / "loop").rglob("*.py")))
    assert any(i.startswith("puncture_rt.hal") for i in seen)
    assert any(i.startswith("puncture_rt.controllers") for i in seen)
