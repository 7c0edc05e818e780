"""Exact zero-order-hold discretization of the piezo stage ``m·ẍ + b·ẋ + k·x = F``.

:func:`zoh_into` is the kernel the plant calls (:mod:`puncture_rt.core.compile.jit`): the
scaling-and-squaring Taylor series of :func:`expm`, written out in scalars for the 2×2
stage (the augmented matrix's last row is zero, so only its top two rows are carried).
It agrees with the numpy :func:`expm` to about one ulp, not bit for bit: numpy's matrix
products may sum (or fuse) in another order. :func:`expm` stays as the general reference
the tests check the kernel against; :func:`zoh` is the Python-facing wrapper.
"""

from __future__ import annotations

import math

import numpy as np

from puncture_rt.core.compile import jit
from puncture_rt.core.compile.jit import FloatBuf, njit


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (general n×n, numpy).

    Not on the hot path: the plant uses :func:`zoh_into`, the same series written out
    for the 2×2 stage; the tests check one against the other.

    Parameters
    ----------
    a
        Square matrix (small: 2×2 to 4×4 here).

    Returns
    -------
    numpy.ndarray
        ``exp(a)``, accurate to a few ulps for the well-scaled matrices used here.
    """
    a = np.asarray(a, dtype=float)
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    s = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    a_s = a / (2.0 ** s)
    n = a.shape[0]
    result = np.eye(n)
    term = np.eye(n)
    for k in range(1, 30):
        term = term @ a_s / k
        result = result + term
        if float(np.max(np.abs(term))) < 1e-18 * float(np.max(np.abs(result))):
            break
    for _ in range(s):
        result = result @ result
    return result


@njit
def zoh_into(buf: FloatBuf, o: int, mass_kg: float, b: float, k: float, dt_s: float) -> None:
    """Exact ZOH of ``m·ẍ + b·ẋ + k·x = F`` into ``buf[o:o+6]`` = Φ00, Φ01, Φ10, Φ11, Γ0, Γ1.

    ``exp([[0, 1, 0], [−k/m, −b/m, 1/m], [0, 0, 0]]·dt)`` by scaling and squaring of its
    Taylor series (the algorithm of :func:`expm`); since the last row is zero, only the
    top two rows are carried. Units as in :func:`zoh`.
    """
    d = dt_s                      # a_01
    p = (-k / mass_kg) * dt_s     # a_10
    q = (-b / mass_kg) * dt_s     # a_11
    r = (1.0 / mass_kg) * dt_s    # a_12
    norm = abs(p) + abs(q) + abs(r)
    if abs(d) > norm:
        norm = abs(d)
    s = 0
    if norm > 0.25:
        s = int(math.ceil(math.log2(norm / 0.25)))
        if s < 0:
            s = 0
    sc = 2.0 ** s
    d = d / sc
    p = p / sc
    q = q / sc
    r = r / sc
    # result R and term T: rows 0 and 1 of the 3×3 (row 2 of T is zero after k = 1, R22 = 1)
    r00, r01, r02, r10, r11, r12 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0
    t00, t01, t02, t10, t11, t12 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0
    for kk in range(1, 30):
        fk = float(kk)
        n00 = t01 * p / fk
        n01 = (t00 * d + t01 * q) / fk
        n02 = t01 * r / fk
        n10 = t11 * p / fk
        n11 = (t10 * d + t11 * q) / fk
        n12 = t11 * r / fk
        t00, t01, t02, t10, t11, t12 = n00, n01, n02, n10, n11, n12
        r00 += t00
        r01 += t01
        r02 += t02
        r10 += t10
        r11 += t11
        r12 += t12
        tmax = max(abs(t00), abs(t01), abs(t02), abs(t10), abs(t11), abs(t12))
        rmax = max(abs(r00), abs(r01), abs(r02), abs(r10), abs(r11), abs(r12), 1.0)
        if tmax < 1e-18 * rmax:
            break
    for _ in range(s):  # [[Φ, Γ], [0, 1]]² = [[Φ², Φ·Γ + Γ], [0, 1]]
        a00 = r00 * r00 + r01 * r10
        a01 = r00 * r01 + r01 * r11
        a02 = r00 * r02 + r01 * r12 + r02
        a10 = r10 * r00 + r11 * r10
        a11 = r10 * r01 + r11 * r11
        a12 = r10 * r02 + r11 * r12 + r12
        r00, r01, r02, r10, r11, r12 = a00, a01, a02, a10, a11, a12
    buf[o] = r00
    buf[o + 1] = r01
    buf[o + 2] = r10
    buf[o + 3] = r11
    buf[o + 4] = r02
    buf[o + 5] = r12


def zoh(mass_kg: float, b: float, k: float, dt_s: float) -> tuple[float, float, float, float, float, float]:
    """Exact ZOH discretization of ``m·ẍ + b·ẋ + k·x = F`` (a wrapper of :func:`zoh_into`).

    Parameters
    ----------
    mass_kg
        Moving mass, kg.
    b
        Damping, µN·s/µm.
    k
        Stiffness, µN/µm.
    dt_s
        Step, s.

    Returns
    -------
    tuple of float
        ``(Φ00, Φ01, Φ10, Φ11, Γ0, Γ1)`` with ``x⁺ = Φ00·x + Φ01·v + Γ0·F`` and
        ``v⁺ = Φ10·x + Φ11·v + Γ1·F`` (x µm, v µm/s, F µN).
    """
    buf = jit.zeros(6)
    zoh_into(buf, 0, float(mass_kg), float(b), float(k), float(dt_s))
    return (float(buf[0]), float(buf[1]), float(buf[2]), float(buf[3]), float(buf[4]), float(buf[5]))
