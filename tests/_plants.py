"""Test plants whose H is known exactly."""

from __future__ import annotations

import math

from puncture_rt.blocks.controllers import Controller


def linear_plant_run(ctl: Controller, *, T_s: float, f_d: float, x_d: float, k_e: float,
                     sub: int = 10, u_lim: tuple[float, float] = (-20.0, 150.0)) -> tuple[float, float, list[float]]:
    """Close the loop on m·ẍ + b·ẋ + k·x = T_em·u − f_e, f_e = k_e·x (x > 0), with m/T_em = M̃.

    Because M = M̃ exactly and the environment is linear (n = 1), eqs. 5–6 are exact at
    steady state. Returns (x, f, u history of the last 0.2 s).
    """
    m, k, b = 0.1, 1e5, 10.0
    T_em = m / ctl.gains.M_tilde
    dt = ctl.gains.dt_s
    h = dt / sub
    x = v = 0.0
    n = round(T_s / dt)
    tail: list[float] = []
    for i in range(n):
        f = k_e * x if x > 0 else 0.0
        out = ctl.step(x, f, x_d, 0.0, 0.0, f_d)
        u = min(max(out.u_V, u_lim[0]), u_lim[1])
        ctl.applied(u)
        if i >= n - round(0.2 / dt):
            tail.append(u)
        for _ in range(sub):
            f = k_e * x if x > 0 else 0.0
            a = (T_em * u - b * v - k * x - f) / m
            v += a * h
            x += v * h
        if not math.isfinite(x):
            raise AssertionError(f"{ctl.name.value} diverged at step {i}")
    return x, (k_e * x if x > 0 else 0.0), tail
