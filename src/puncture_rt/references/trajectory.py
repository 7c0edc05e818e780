"""Reference trajectories compiled from their config into fast evaluators.

Each evaluator returns (r, ṙ, r̈) at a time τ since its phase started, in µm or µN
(and per s, per s²). Shapes follow :mod:`puncture_rt.config.scenario`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

from puncture_rt.config.scenario import Compound, Constant, Cosine, Hold, Move, Quadratic, Step, Trajectory

_TWO_PI = 2.0 * math.pi


class Reference(ABC):
    """A trajectory r(τ); :meth:`start` latches the measured value when its phase begins."""

    __slots__ = ()

    def start(self, measured: float) -> None:  # noqa: B027 - optional hook
        """Called once when the phase starts, with the measured value of this signal."""

    @abstractmethod
    def at(self, tau: float) -> tuple[float, float, float]:
        """(r, ṙ, r̈) at τ seconds into the phase."""


class _Constant(Reference):
    __slots__ = ("_v",)

    def __init__(self, value: float) -> None:
        self._v = (value, 0.0, 0.0)

    def at(self, tau: float) -> tuple[float, float, float]:
        return self._v


class _Step(Reference):
    __slots__ = ("_a", "_b", "_t")

    def __init__(self, cfg: Step) -> None:
        self._a = (cfg.initial, 0.0, 0.0)
        self._b = (cfg.final, 0.0, 0.0)
        self._t = cfg.t_step_s

    def at(self, tau: float) -> tuple[float, float, float]:
        return self._b if tau >= self._t else self._a


class _Compound(Reference):
    __slots__ = ("_offset", "_parts")

    def __init__(self, offset: float, amplitudes: list[float], periods: list[float]) -> None:
        self._offset = offset
        self._parts = tuple((a, _TWO_PI / p) for a, p in zip(amplitudes, periods, strict=True))

    def at(self, tau: float) -> tuple[float, float, float]:
        r = self._offset
        rd = rdd = 0.0
        for a, w in self._parts:
            c = math.cos(w * tau)
            r -= a * c
            rd += a * w * math.sin(w * tau)
            rdd += a * w * w * c
        return r, rd, rdd


class _Quadratic(Reference):
    __slots__ = ("_s", "_d", "_T")

    def __init__(self, cfg: Quadratic) -> None:
        self._s = cfg.start
        self._d = cfg.end - cfg.start
        self._T = cfg.duration_s

    def at(self, tau: float) -> tuple[float, float, float]:
        if tau >= self._T:
            return self._s + self._d, 0.0, 0.0
        u = tau / self._T
        return self._s + self._d * u * u, 2.0 * self._d * u / self._T, 2.0 * self._d / (self._T * self._T)


class _Hold(Reference):
    __slots__ = ("_v",)

    def __init__(self) -> None:
        self._v = (0.0, 0.0, 0.0)

    def start(self, measured: float) -> None:
        self._v = (measured, 0.0, 0.0)

    def at(self, tau: float) -> tuple[float, float, float]:
        return self._v


class _Move(Reference):
    """Minimum-jerk move r = r0 + (r1 − r0)·(10u³ − 15u⁴ + 6u⁵), u = τ/T."""

    __slots__ = ("_r0", "_r1", "_T")

    def __init__(self, cfg: Move) -> None:
        self._r0 = 0.0
        self._r1 = cfg.target
        self._T = cfg.duration_s

    def start(self, measured: float) -> None:
        self._r0 = measured

    def at(self, tau: float) -> tuple[float, float, float]:
        d = self._r1 - self._r0
        if tau >= self._T:
            return self._r1, 0.0, 0.0
        T = self._T
        u = tau / T
        u2 = u * u
        r = self._r0 + d * u2 * u * (10.0 - 15.0 * u + 6.0 * u2)
        rd = d * u2 * (30.0 - 60.0 * u + 30.0 * u2) / T
        rdd = d * u * (60.0 - 180.0 * u + 120.0 * u2) / (T * T)
        return r, rd, rdd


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
