"""The compiled path: one source for every hot equation, compiled by numba or run as Python.

Every per-tick equation (the controllers' pieces and laws, the simulated physics and
sensors, the drivers' conversions, the supervisor's checks, the loop body's
arithmetic) is a plain function over small flat state and parameter containers,
written in the subset of Python that numba compiles, and decorated with :func:`njit`.

* ``PUNCTURE_RT_JIT`` unset or ``1``: :func:`njit` is ``numba.njit(cache=True)``; the
  containers are float64 numpy arrays (:func:`floats`).
* ``PUNCTURE_RT_JIT=0``, numba missing, or numba unable to compile a probe function:
  :func:`njit` returns the function unchanged, so the very same source runs
  interpreted; the containers are Python lists of floats (faster than numpy scalars
  in the interpreter). The reason is said once, on stderr, unless the user asked
  for the interpreted path.

The choice is made once, at import, and cannot change within a process: a test that
needs the other path runs it in a subprocess with the variable set.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import numpy as np

F = TypeVar("F", bound=Callable[..., Any])

#: A flat float64 state or parameter container: ndarray (compiled) or list (interpreted).
FloatBuf = Any

#: Environment variable that selects the path (``0``: interpreted).
ENV_VAR = "PUNCTURE_RT_JIT"


def _probe() -> tuple[bool, str, Any]:
    """Decide the path: (compiled, why not, the numba module or None)."""
    if os.environ.get(ENV_VAR, "1").strip() == "0":
        return False, f"{ENV_VAR}=0", None
    try:
        import numba
    except Exception as exc:  # noqa: BLE001 - any import failure means: run interpreted
        return False, f"numba cannot be imported ({type(exc).__name__}: {exc})", None
    try:
        def _twice(x: float) -> float:
            return 2.0 * x

        if numba.njit(cache=False)(_twice)(1.5) != 3.0:
            return False, "numba compiled a probe function wrongly", None
    except Exception as exc:  # noqa: BLE001 - a broken LLVM or numba install
        return False, f"numba cannot compile ({type(exc).__name__}: {exc})", None
    return True, "", numba


ENABLED, REASON, _numba = _probe()

if not ENABLED and not REASON.startswith(ENV_VAR):
    print(f"puncture-rt: running interpreted: {REASON}", file=sys.stderr)


def njit(fn: F) -> F:
    """Compile ``fn`` with ``numba.njit(cache=True)``, or return it unchanged (interpreted path).

    Parameters
    ----------
    fn
        A function in numba's nopython subset: floats, ints, bools, tuples of them,
        1-D float64 containers indexed by int, the ``math`` module; no exceptions,
        no Python objects, no allocation.

    Returns
    -------
    callable
        The compiled dispatcher, or ``fn`` itself.
    """
    if not ENABLED:
        return fn
    try:
        return _numba.njit(cache=True, _nrt=False)(fn)  # type: ignore[no-any-return, unused-ignore]
    except RuntimeError:  # no cache locator (source not in a file, or no writable place): compile per process
        return _numba.njit(cache=False, _nrt=False)(fn)  # type: ignore[no-any-return, unused-ignore]


def floats(values: Iterable[float] | np.ndarray) -> Any:
    """A state or parameter container holding ``values``: float64 array (compiled) or list (interpreted)."""
    if ENABLED:
        return np.array(list(values) if not isinstance(values, np.ndarray) else values, dtype=np.float64)
    return [float(v) for v in values]


def zeros(n: int) -> Any:
    """A container of ``n`` zeros (see :func:`floats`)."""
    if ENABLED:
        return np.zeros(int(n), dtype=np.float64)
    return [0.0] * int(n)


def describe() -> dict[str, object]:
    """The path in use, for run metadata and ``--json`` output."""
    return {"compiled": ENABLED, "numba": getattr(_numba, "__version__", None),
            "reason": REASON or None}
