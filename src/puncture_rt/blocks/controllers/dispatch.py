"""The package's laws' kernels behind one call: what the compiled tick calls for an in-package law.

The tick (:mod:`puncture_rt.tick.kernel`) calls :func:`law_step` and :func:`law_applied`, which
branch on the law code at ``params[0]`` to the law's own kernel. Inlined into the tick, the
branch is one compare per tick; and because the set of kernels is fixed here, the tick is
compiled once per source change, kept in numba's cache, and exported ahead of time with every
in-package law in it. An in-package law adds its branch here (one line each); a plugin's law
needs none: its tick is linked against its own kernels (:func:`puncture_rt.tick.compose.tick_kernels`).

numba cannot cache a tick specialised on a function object (the cache key holds the object's
identity), and a function passed from Python per call costs ~20 µs to unbox; hence a branch on
a code here rather than a kernel argument.
"""

from __future__ import annotations

from puncture_rt.blocks.controllers.kernel import controller_applied, controller_step
from puncture_rt.blocks.controllers.pid import LAW_PID, pid_applied, pid_step
from puncture_rt.core.compile.jit import FloatBuf, njit


@njit(inline=True)
def law_step(st: FloatBuf, pr: FloatBuf, x_um: float, f_uN: float, xd_um: float, xd_dot: float,
             xd_ddot: float, fd_uN: float) -> float:
    """One step of the in-package law whose code is ``pr[0]``: return u (V), outputs to ``st[OUT_*]``."""
    if pr[0] == LAW_PID:
        return pid_step(st, pr, x_um, f_uN, xd_um, xd_dot, xd_ddot, fd_uN)
    return controller_step(st, pr, x_um, f_uN, xd_um, xd_dot, xd_ddot, fd_uN)


@njit(inline=True)
def law_applied(st: FloatBuf, pr: FloatBuf, u_V: float) -> None:
    """Feed back the applied voltage (V) to the in-package law whose code is ``pr[0]``."""
    if pr[0] == LAW_PID:
        pid_applied(st, pr, u_V)
    else:
        controller_applied(st, pr, u_V)
