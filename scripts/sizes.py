#!/usr/bin/env python3
"""The house's size rules over the package: files over 500 lines, functions over 80 lines or 8 parameters.

Prints one JSON document::

    {"limits": {"file_lines": 500, "function_lines": 80, "function_params": 8},
     "files": [{"path": "hal/nidaq.py", "lines": 766}, ...],
     "functions": [{"path": "service/realtime.py", "line": 88, "name": "run", "lines": 217, "params": 18}, ...]}

A function's lines run from its ``def`` to its last line (docstring included); its
parameters are every name in its signature (``self``, ``*args``, ``**kw`` too). A function
that keeps a long signature or body for a reason says why in a comment, and is then not
listed: the comment is on the lines directly above the ``def`` (or its decorators), or
inside the signature. ``--all`` lists those too (each with ``"why": true``).

tests/test_layers.py runs :func:`measure` and fails when an entry appears that its list of
known ones (other engineers' modules, being worked on) does not hold.

Usage::

    python scripts/sizes.py                # the package under src/puncture_rt
    python scripts/sizes.py --all          # also the functions that say why
    python scripts/sizes.py --root DIR     # another tree
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "src" / "puncture_rt"
FILE_LINES = 500
FUNCTION_LINES = 80
FUNCTION_PARAMS = 8


def _params(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = fn.args
    return (len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs)
            + (a.vararg is not None) + (a.kwarg is not None))


def _says_why(fn: ast.FunctionDef | ast.AsyncFunctionDef, lines: list[str]) -> bool:
    """A comment directly above the def (or its decorators), or inside its signature."""
    top = min([fn.lineno, *(d.lineno for d in fn.decorator_list)])  # 1-based
    if top >= 2 and lines[top - 2].strip().startswith("#") and _is_why(lines[top - 2]):
        return True
    body0 = fn.body[0].lineno if fn.body else fn.lineno
    return any(_is_why(line) for line in lines[fn.lineno - 1:body0 - 1])


def _is_why(line: str) -> bool:
    """A comment on the line that says something (a bare ``noqa``, ``type: ignore`` or banner says no why)."""
    if "#" not in line:
        return False
    text = line.split("#", 1)[1].strip()
    return bool(text) and not text.startswith(("noqa", "type: ignore", "---", "==="))  # nor a section banner


def measure(root: Path = ROOT, *, include_why: bool = False) -> dict[str, object]:
    """The files and functions under ``root`` that break a size rule (see the module docstring)."""
    files: list[dict[str, object]] = []
    functions: list[dict[str, object]] = []
    for path in sorted(root.rglob("*.py")):
        text = path.read_text()
        lines = text.splitlines()
        rel = path.relative_to(root).as_posix()
        if len(lines) > FILE_LINES:
            files.append({"path": rel, "lines": len(lines)})
        for node in ast.walk(ast.parse(text, str(path))):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            n_lines = (node.end_lineno or node.lineno) - node.lineno + 1
            n_params = _params(node)
            if n_lines <= FUNCTION_LINES and n_params <= FUNCTION_PARAMS:
                continue
            why = _says_why(node, lines)
            if why and not include_why:
                continue
            entry: dict[str, object] = {"path": rel, "line": node.lineno, "name": node.name,
                                        "lines": n_lines, "params": n_params}
            if include_why:
                entry["why"] = why
            functions.append(entry)
    functions.sort(key=lambda e: (str(e["path"]), int(str(e["line"]))))
    return {"limits": {"file_lines": FILE_LINES, "function_lines": FUNCTION_LINES,
                       "function_params": FUNCTION_PARAMS},
            "files": files, "functions": functions}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--root", type=Path, default=ROOT, help="package directory (default: src/puncture_rt)")
    ap.add_argument("--all", action="store_true", help="also list the functions whose comment says why")
    args = ap.parse_args(argv)
    if not args.root.is_dir():
        print(f"error: --root {args.root}: not a directory", file=sys.stderr)
        return 2
    print(json.dumps(measure(args.root, include_why=args.all), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
