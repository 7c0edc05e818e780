"""The side-by-side metric table of ``replay resimulate`` and ``replay compare``."""

from __future__ import annotations

from typing import Any

from puncture_rt.cli._common import out_console


def _rows(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    rows = {"overall": summary.get("overall") or {}}
    rows.update(summary.get("phases") or {})
    return rows


def _f(v: object) -> str:
    return f"{v:9.4g}" if isinstance(v, float | int) else f"{'-':>9s}"


def print_side_by_side(res: Any) -> None:
    """Force/position RMSE and MAX per phase: recorded | re-simulated."""
    a, b = res.original, res.resimulated
    out_console.print(f"clock {res.clock}; changes: {', '.join(res.changes) or 'none'}; "
                      f"samples identical: {'yes' if res.identical else 'no'}")
    for note in res.notes:
        out_console.print(f"note: {note}", soft_wrap=True)
    print_pair(a, b, ("recorded", "re-simulated"))


def print_pair(a: dict[str, Any], b: dict[str, Any], labels: tuple[str, str]) -> None:
    """Force/position RMSE and MAX per phase of two metric results, side by side (``labels``: A's, B's)."""
    out_console.print(f"{'':14s} | {labels[0] + ': ' + str(a['controller']):^41s} | "
                      f"{labels[1] + ': ' + str(b['controller']):^41s}", soft_wrap=True)
    head = f"{'f RMSE':>9s} {'f MAX':>9s} {'x RMSE':>9s} {'x MAX':>9s}"
    out_console.print(f"{'phase':14s} | {head} | {head}", soft_wrap=True)
    ra, rb = _rows(a), _rows(b)
    for name in dict.fromkeys([*ra, *rb]):
        cells = []
        for r in (ra.get(name) or {}, rb.get(name) or {}):
            f, p = r.get("force") or {}, r.get("position") or {}
            cells.append(f"{_f(f.get('rmse_uN'))} {_f(f.get('max_uN'))} {_f(p.get('rmse_um'))} {_f(p.get('max_um'))}")
        out_console.print(f"{name:14s} | {cells[0]} | {cells[1]}", soft_wrap=True)
    for label, s in zip(labels, (a, b)):
        if s.get("fault"):
            f = s["fault"]
            out_console.print(f"{label}: FAULT {f.get('check')} at seq {f.get('seq')}", soft_wrap=True)
    out_console.print("units: force µN, position µm", soft_wrap=True)
