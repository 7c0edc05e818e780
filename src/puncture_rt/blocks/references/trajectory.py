"""Reference trajectories: one compiled kernel evaluates every shape.

Each reference returns (r, ṙ, r̈) at a time τ since its phase started, in µm or µN
(and per s, per s²). Shapes follow :mod:`puncture_rt.config.scenario`.

A :class:`Reference` is a thin wrapper over a shape code (:attr:`Reference.kind`, one of
the ``KIND_*`` constants) and a flat float parameter container (:attr:`Reference.params`).
:func:`trajectory_at` is the one place each shape's equation lives; the wrapper's
:meth:`Reference.at` and the loop's compiled block both call it. Parameter layouts, by
kind (``pr[i]``):

========== ==================================================================
constant   0: value
step       0: initial, 1: final, 2: t_step (s)
compound   0: offset, 1: n parts, then (a_i, ω_i = 2π/period_i) at 2 + 2i, 3 + 2i
           (a cosine is a compound of one part)
quadratic  0: start, 1: end − start, 2: duration T (s)
hold       0: the value latched at phase start
move       0: r0 (latched at phase start), 1: target r1, 2: duration T (s)
========== ==================================================================
"""

from __future__ import annotations

import math

from puncture_rt.core.compile import jit
from puncture_rt.config.scenario import Compound, Constant, Cosine, Hold, Move, Quadratic, Step, Trajectory
from puncture_rt.core.compile.jit import FloatBuf

_TWO_PI = 2.0 * math.pi

#: Shape codes (:attr:`Reference.kind`).
KIND_CONSTANT = 0
KIND_STEP = 1
KIND_COMPOUND = 2
KIND_QUADRATIC = 3
KIND_HOLD = 4
KIND_MOVE = 5
#: Shape names by code.
KIND_NAMES: tuple[str, ...] = ("constant", "step", "compound", "quadratic", "hold", "move")

#: Smallest parameter container (every shape but a compound fits in it).
PARAMS_MIN = 3


@jit.njit
def trajectory_at(kind: int, pr: FloatBuf, tau: float) -> tuple[float, float, float]:
    """(r, ṙ, r̈) of the shape ``kind`` with parameters ``pr`` at τ s into the phase.

    Parameters
    ----------
    kind
        A ``KIND_*`` code.
    pr
        The shape's parameters (layout in the module docstring).
    tau
        Time since the phase started, s.

    Returns
    -------
    tuple of float
        r (µm or µN), ṙ (per s), r̈ (per s²).
    """
    if kind == KIND_COMPOUND:
        # r = offset − Σ a·cos(ωτ), ṙ = Σ a·ω·sin(ωτ), r̈ = Σ a·ω²·cos(ωτ)
        r = pr[0]
        rd = 0.0
        rdd = 0.0
        i = 2
        end = 2 + 2 * int(pr[1])
        while i < end:
            a = pr[i]
            w = pr[i + 1]
            c = math.cos(w * tau)
            r -= a * c
            rd += a * w * math.sin(w * tau)
            rdd += a * w * w * c
            i += 2
        return r, rd, rdd
    if kind == KIND_CONSTANT or kind == KIND_HOLD:
        return pr[0], 0.0, 0.0
    if kind == KIND_STEP:
        if tau >= pr[2]:
            return pr[1], 0.0, 0.0
        return pr[0], 0.0, 0.0
    if kind == KIND_QUADRATIC:
        # r = start + (end − start)·(τ/T)², then end
        s = pr[0]
        d = pr[1]
        T = pr[2]
        if tau >= T:
            return s + d, 0.0, 0.0
        u = tau / T
        return s + d * u * u, 2.0 * d * u / T, 2.0 * d / (T * T)
    # KIND_MOVE: minimum jerk r = r0 + (r1 − r0)·(10u³ − 15u⁴ + 6u⁵), u = τ/T
    r0 = pr[0]
    r1 = pr[1]
    T = pr[2]
    d = r1 - r0
    if tau >= T:
        return r1, 0.0, 0.0
    u = tau / T
    u2 = u * u
    r = r0 + d * u2 * u * (10.0 - 15.0 * u + 6.0 * u2)
    rd = d * u2 * (30.0 - 60.0 * u + 30.0 * u2) / T
    rdd = d * u * (60.0 - 180.0 * u + 120.0 * u2) / (T * T)
    return r, rd, rdd


@jit.njit
def trajectory_start(kind: int, pr: FloatBuf, measured: float) -> None:
    """Latch the measured value at phase start (hold and move; other shapes ignore it)."""
    if kind == KIND_HOLD or kind == KIND_MOVE:
        pr[0] = measured


def reference_end(kind: int, pr: FloatBuf) -> tuple[float, float]:
    """(value, τ in s) from which a constant, hold or move reference stays at its end value.

    Called after :func:`trajectory_start` (a hold's and a move's start are latched). The
    on-target end of a phase (``Phase.end_on_target_um``) tests the position against it;
    the config allows that end only on these three shapes.
    """
    if kind == KIND_MOVE:
        return float(pr[1]), float(pr[2])
    if kind == KIND_CONSTANT or kind == KIND_HOLD:
        return float(pr[0]), 0.0
    raise ValueError(f"a {KIND_NAMES[kind]} reference has no end value")


class Reference:
    """A trajectory r(τ): a shape code and its parameter container.

    Attributes
    ----------
    kind
        The shape's ``KIND_*`` code.
    params
        Its parameters (float container; rewritten in place by :meth:`start`, never replaced).
    """

    __slots__ = ("kind", "params")

    def __init__(self, kind: int, values: list[float]) -> None:
        self.kind: int = kind
        self.params: FloatBuf = jit.floats(values + [0.0] * (PARAMS_MIN - len(values)))

    def start(self, measured: float) -> None:
        """Called once when the phase starts, with the measured value of this signal."""
        trajectory_start(self.kind, self.params, measured)

    def at(self, tau: float) -> tuple[float, float, float]:
        """(r, ṙ, r̈) at τ seconds into the phase."""
        return trajectory_at(self.kind, self.params, tau)

    def __repr__(self) -> str:
        return f"Reference({KIND_NAMES[self.kind]}, {[float(v) for v in self.params]})"


class _Constant(Reference):
    __slots__ = ()

    def __init__(self, value: float) -> None:
        super().__init__(KIND_CONSTANT, [value])


class _Step(Reference):
    __slots__ = ()

    def __init__(self, cfg: Step) -> None:
        super().__init__(KIND_STEP, [cfg.initial, cfg.final, cfg.t_step_s])


class _Compound(Reference):
    __slots__ = ()

    def __init__(self, offset: float, amplitudes: list[float], periods: list[float]) -> None:
        values = [offset, float(len(amplitudes))]
        for a, p in zip(amplitudes, periods, strict=True):
            values += [a, _TWO_PI / p]
        super().__init__(KIND_COMPOUND, values)


class _Quadratic(Reference):
    __slots__ = ()

    def __init__(self, cfg: Quadratic) -> None:
        super().__init__(KIND_QUADRATIC, [cfg.start, cfg.end - cfg.start, cfg.duration_s])


class _Hold(Reference):
    __slots__ = ()

    def __init__(self) -> None:
        super().__init__(KIND_HOLD, [0.0])


class _Move(Reference):
    """Minimum-jerk move r = r0 + (r1 − r0)·(10u³ − 15u⁴ + 6u⁵), u = τ/T."""

    __slots__ = ()

    def __init__(self, cfg: Move) -> None:
        super().__init__(KIND_MOVE, [0.0, cfg.target, cfg.duration_s])


def compile_trajectory(cfg: Trajectory) -> Reference:
    """Build the evaluator for one trajectory config."""
    if isinstance(cfg, Constant):
        return _Constant(cfg.value)
    if isinstance(cfg, Step):
        return _Step(cfg)
    if isinstance(cfg, Cosine):
        return _Compound(cfg.offset, [cfg.amplitude], [cfg.period_s])
    if isinstance(cfg, Compound):
        return _Compound(cfg.offset, cfg.amplitudes, cfg.periods_s)
    if isinstance(cfg, Quadratic):
        return _Quadratic(cfg)
    if isinstance(cfg, Hold):
        return _Hold()
    if isinstance(cfg, Move):
        return _Move(cfg)
    raise TypeError(f"unknown trajectory {type(cfg).__name__}")  # unreachable with validated configs
