"""The rig's conversions, compiled: backend volts → µN and µm, and a piezo command → DAQ volts.

The drivers' calibrations (tare included), the input rail and the commandable interval
live in one flat container, :attr:`puncture_rt.hal.rig.Rig.params` (blocks at ``R_*``). A
read is :func:`rig_convert` (``AIN_*`` → ``M_*``), a write :func:`rig_command` (the
amplifier clamp) then :func:`rig_to_daq`. The simulated backend's fused kernels and the
tick call the same three, so each conversion is written once, below every backend.
"""

from __future__ import annotations

from puncture_rt.core.compile.jit import FloatBuf, njit
from puncture_rt.hal.base import (
    AIN_ALARM,
    AIN_FORCE_V,
    AIN_POSITION_V,
    AIN_T_NS,
    M_F_UN,
    M_F_VALID,
    M_T_NS,
    M_X_UM,
    M_X_VALID,
)
from puncture_rt.hal.drivers import (
    AD_SIZE,
    FD_SIZE,
    PD_SIZE,
    amp_clamp,
    amp_to_daq_V,
    force_in_range,
    force_to_uN,
    position_to_um,
    position_valid,
)

# Rig.params: the drivers' blocks (drivers.FD_*, PD_*, AD_*) and the input rail
R_FORCE = 0
R_POSITION = R_FORCE + FD_SIZE
R_AMP = R_POSITION + PD_SIZE
R_RAIL = R_AMP + AD_SIZE   # |V| from which an input counts as saturated
R_SIZE = R_RAIL + 1


@njit
def rig_convert(rpr: FloatBuf, ain: FloatBuf, m: FloatBuf) -> None:
    """An OK backend sample ``ain`` (``AIN_*``, V) → measurement ``m`` (``M_*``: µN, µm, 0/1 flags, ns).

    Force valid: within the AE081 range and strictly inside the rail; position valid: the
    LK-H022 checks and strictly inside the rail.
    """
    fv = ain[AIN_FORCE_V]
    f = force_to_uN(rpr, R_FORCE, fv)
    m[M_F_UN] = f
    rail = rpr[R_RAIL]
    m[M_F_VALID] = 1.0 if force_in_range(rpr, R_FORCE, f) and -rail < fv < rail else 0.0
    pv = ain[AIN_POSITION_V]
    m[M_X_UM] = position_to_um(rpr, R_POSITION, pv)
    ok = position_valid(rpr, R_POSITION, pv, ain[AIN_ALARM] != 0.0) and -rail < pv < rail
    m[M_X_VALID] = 1.0 if ok else 0.0
    m[M_T_NS] = ain[AIN_T_NS]


@njit
def rig_command(rpr: FloatBuf, u_V: float) -> float:
    """Piezo command → what :meth:`Rig.write` sends: the amplifier clamp, V."""
    return amp_clamp(rpr, R_AMP, u_V)


@njit
def rig_to_daq(rpr: FloatBuf, u_V: float) -> float:
    """Piezo V → DAQ output V."""
    return amp_to_daq_V(rpr, R_AMP, u_V)
