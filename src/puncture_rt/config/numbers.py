"""The number policy: the rules every CLI number and sweep-file value goes through.

They are the run files' rules (:class:`~puncture_rt.config._base.Model`): finite, bounded,
no boolean or string for a number; durations ≤ 24 h (:data:`DURATION_MAX_S`); seeds
int64 ≥ 0. Counts that size an allocation (budgets, seed counts, grid points, workers)
have an upper bound, checked before anything is allocated.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import Field, TypeAdapter, ValidationError

from puncture_rt.config.scenario import DURATION_MAX_S
from puncture_rt.core.errors import UsageError

#: largest seed: numpy's generators take any int64 ≥ 0
SEED_MAX: int = 2**63 - 1
#: most parallel workers a command starts (a process each)
WORKERS_MAX: int = 1024
#: most candidates one tuning scores
BUDGET_MAX: int = 100_000
#: most seeds one tuning candidate or one sweep runs per point
SEEDS_MAX: int = 10_000
#: largest sweep (points × controllers × seeds); each run is a row held in memory
RUNS_MAX: int = 1_000_000

Seed = Annotated[int, Field(ge=0, le=SEED_MAX, strict=True, description="random seed, int64 ≥ 0")]
DurationS = Annotated[float, Field(gt=0.0, le=DURATION_MAX_S, allow_inf_nan=False,
                                   description="duration, s (> 0, ≤ 24 h)")]
Finite = Annotated[float, Field(allow_inf_nan=False, ge=-1e12, le=1e12, description="a finite number, |x| ≤ 1e12")]


def number_problem(value: Any, *, integer: bool = False, gt: float | None = None, ge: float | None = None,
                   le: float | None = None) -> str | None:
    """Why ``value`` breaks the number rules (None: it keeps them).

    Parameters
    ----------
    value
        The number (a bool or a string is refused, as in a run file).
    integer
        An int is required (a float is refused, even 3.0).
    gt, ge, le
        Bounds (``le`` defaults to 1e12 for a float: every number is bounded).
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"must be a number, not {type(value).__name__}"
    if integer and not isinstance(value, int):
        return "must be an integer"
    bound = le if le is not None else (SEED_MAX if integer else 1e12)
    tp: Any = Annotated[int if integer else float, Field(gt=gt, ge=ge, le=bound, allow_inf_nan=False)]
    try:
        _adapter(tp).validate_python(value)
    except ValidationError as exc:
        return "; ".join(str(e["msg"]).lower() for e in exc.errors())
    return None


def _adapter(tp: Any) -> TypeAdapter[Any]:
    return TypeAdapter(tp)


def check_number(name: str, value: Any, *, integer: bool = False, gt: float | None = None,
                 ge: float | None = None, le: float | None = None, unit: str = "") -> None:
    """Raise UsageError naming ``name`` (a parameter, or the CLI's flag) when ``value`` breaks the rules.

    None passes (an option left at its default).
    """
    if value is None:
        return
    why = number_problem(value, integer=integer, gt=gt, ge=ge, le=le)
    if why is not None:
        raise UsageError(option=name, value=value, rule=why + (f" ({unit})" if unit else ""))


def check_duration_s(name: str, value: float | None) -> None:
    """A duration: finite, > 0 s and ≤ 24 h."""
    check_number(name, value, gt=0.0, le=DURATION_MAX_S, unit="s, at most 24 h")


__all__ = ["BUDGET_MAX", "DURATION_MAX_S", "DurationS", "Finite", "RUNS_MAX", "SEEDS_MAX", "SEED_MAX", "Seed",
           "WORKERS_MAX", "check_duration_s", "check_number", "number_problem"]
