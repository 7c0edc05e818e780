"""The rig: a :class:`~puncture_rt.hal.base.DaqBackend` plus the device drivers, in physical units.

The loop talks only to a :class:`Rig`. It reads µN and µm and writes piezo volts; the
drivers convert, the backend moves volts. ``read``/``write`` never raise and allocate
nothing; ``open`` raises :class:`~puncture_rt.core.errors.HardwareError`.

Backends are built by :func:`make_rig` / :func:`open_rig` from ``rig.backend``:

* ``sim``: :class:`puncture_rt.hal.sim.SimDaq`;
* ``nidaq``: imported lazily from ``puncture_rt.hal.nidaq``, which must provide a
  ``NidaqBackend(rig: RigConfig, *, period_ns: int)`` :class:`DaqBackend` (the name
  ``NiDaq`` is accepted too). A missing module or driver raises HardwareError.

Compiled path: the drivers' calibrations (tare included), the rail and the commandable
interval live in one flat container, :attr:`Rig.params` (blocks at ``R_*``); the
conversions of a read are the kernel :func:`rig_convert` (``AIN_*`` container → ``M_*``
container), the command path :func:`rig_command` (the amplifier clamp) and
:func:`rig_to_daq` (:mod:`puncture_rt.hal.convert`). The backend fills the ``AIN_*``
container (:meth:`DaqBackend.read_buf <puncture_rt.hal.base.DaqBackend.read_buf>`). The
tick on the simulated DAQ calls the same three kernels inside its one compiled call.
"""

from __future__ import annotations

import importlib
import math
from types import TracebackType

from puncture_rt.config.rig import Backend, RigConfig
from puncture_rt.core.compile import jit
from puncture_rt.core.compile.jit import FloatBuf
from puncture_rt.core.errors import HardwareError
from puncture_rt.hal.base import (
    AIN_SIZE,
    M_F_UN,
    M_F_VALID,
    M_SIZE,
    M_T_NS,
    M_X_UM,
    M_X_VALID,
    DaqBackend,
    Measurement,
    Status,
)
from puncture_rt.hal.convert import (
    R_AMP,
    R_FORCE,
    R_POSITION,
    R_RAIL,
    R_SIZE,
    rig_command,
    rig_convert,
    rig_to_daq,
)
from puncture_rt.hal.drivers import (
    AmplifierDriver,
    ForceSensorDriver,
    PositionSensorDriver,
)

__all__ = ["M_F_UN", "M_F_VALID", "M_SIZE", "M_T_NS", "M_X_UM", "M_X_VALID", "R_AMP", "R_FORCE", "R_POSITION",
           "R_RAIL", "R_SIZE", "Rig", "make_rig", "open_rig", "rig_command", "rig_convert", "rig_to_daq"]

_NAN = math.nan


class Rig:
    """A DAQ backend with the AE081, LK-H022 and amplifier drivers.

    Parameters
    ----------
    backend
        The DAQ in volts.
    cfg
        The rig description (calibrations).

    Attributes
    ----------
    backend
        The DAQ backend.
    force, position, amplifier
        The drivers.
    applied_u_V
        Piezo voltage actually commanded by the last successful :meth:`write`, V
        (after the clamp; the DAQ's quantization is not included).
    last_t_ns
        Time of the last :meth:`read`, ns.
    params
        The drivers' calibrations, the rail and the commandable interval (``R_*``), the
        container the kernels read; never replaced (a tare updates it in place).
    """

    __slots__ = ("backend", "cfg", "force", "position", "amplifier", "applied_u_V", "last_t_ns", "params",
                 "_ainb", "_mb")

    def __init__(self, backend: DaqBackend, cfg: RigConfig) -> None:
        self.backend = backend
        self.cfg = cfg
        self.params: FloatBuf = jit.zeros(R_SIZE)
        self.force = ForceSensorDriver(cfg.force_sensor, self.params, R_FORCE)
        self.position = PositionSensorDriver(cfg.position_sensor, self.params, R_POSITION)
        self.amplifier = AmplifierDriver(cfg.amplifier, cfg.channels.ao_range_V, self.params, R_AMP)
        self.applied_u_V = 0.0
        self.last_t_ns = 0
        self._ainb: FloatBuf = jit.zeros(AIN_SIZE)
        self._mb: FloatBuf = jit.zeros(M_SIZE)
        # An input within 1.5 LSB of the converter's rail is saturated: the true value is unknown.
        ch = cfg.channels
        self.params[R_RAIL] = ch.ai_range_V - 1.5 * (2.0 * ch.ai_range_V / 2.0**ch.adc_bits)

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open the backend. Raises HardwareError."""
        self.backend.open()

    def close(self) -> None:
        """Close the backend; safe to call twice."""
        self.backend.close()

    def activate(self, safe_u_V: float) -> Status:
        """Lifecycle hook (on_activate): start the backend, then write the safe output ``safe_u_V``, V.

        Returns ERROR when either step failed (the loop decides; the supervisor trips on
        the write status every tick).
        """
        st = self.backend.activate()
        wst = self.write(safe_u_V)
        return Status.OK if st is Status.OK and wst is Status.OK else Status.ERROR

    def deactivate(self, safe_u_V: float) -> Status:
        """Lifecycle hook (on_deactivate): write the safe output ``safe_u_V`` (V), then stop the backend.

        What holds the output afterwards is the backend's (the simulated rig keeps it).
        """
        wst = self.write(safe_u_V)
        st = self.backend.deactivate()
        return Status.OK if st is Status.OK and wst is Status.OK else Status.ERROR

    def __enter__(self) -> "Rig":
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def hardware_paced(self) -> bool:
        """True when :meth:`wait_sample` blocks on a hardware sample clock."""
        return bool(self.backend.hardware_paced)

    def wait_sample(self) -> Status:
        """Block until the next hardware sample (hardware-paced backends only)."""
        return self.backend.wait_sample()

    @property
    def inner(self) -> "Rig":
        """The rig itself (a timing proxy in front of it answers with the rig it wraps)."""
        return self

    # ------------------------------------------------------------------ per cycle
    def read(self, t_ns: int, m: Measurement) -> Status:
        """Sample at ``t_ns`` (ns since t0) and fill ``m`` in µN and µm.

        Returns ERROR (with NaN values and both valid flags False) when the backend
        read failed. ``m.t_ns`` is the sample's time on the backend's clock (the sim
        advances in whole substeps, so it may trail ``t_ns`` by less than one substep).
        """
        ainb = self._ainb
        mb = self._mb
        st = self.backend.read_buf(t_ns, ainb)
        if st is Status.OK:
            rig_convert(self.params, ainb, mb)
        self.last_t_ns = t_ns
        if st is not Status.OK:
            m.f_uN = _NAN
            m.x_um = _NAN
            m.f_valid = False
            m.x_valid = False
            m.t_ns = t_ns
            return Status.ERROR
        m.f_uN = float(mb[M_F_UN])
        m.x_um = float(mb[M_X_UM])
        m.f_valid = bool(mb[M_F_VALID] != 0.0)
        m.x_valid = bool(mb[M_X_VALID] != 0.0)
        m.t_ns = int(mb[M_T_NS])
        return Status.OK

    def write(self, u_V: float) -> Status:
        """Command the piezo voltage ``u_V`` (clamped to the commandable interval), V."""
        rpr = self.params
        u = rig_command(rpr, u_V)
        st = self.backend.write(rig_to_daq(rpr, u))
        if st is Status.OK:
            self.applied_u_V = u
        return st

    # ------------------------------------------------------------------ setup helpers
    def tare(self, n_samples: int = 100) -> Status:
        """Zero the force on the mean of ``n_samples`` reads at the last read time.

        Returns ERROR (tare unchanged) when every read failed or gave a non-finite force.
        """
        m = Measurement()
        total = 0.0
        count = 0
        for _ in range(max(1, int(n_samples))):
            if self.read(self.last_t_ns, m) is Status.OK and math.isfinite(m.f_uN):
                total += m.f_uN
                count += 1
        if count == 0:
            return Status.ERROR
        self.force.tare(total / count)
        return Status.OK


def _nidaq_backend(rig: RigConfig, period_ns: int) -> DaqBackend:
    try:
        mod = importlib.import_module("puncture_rt.hal.nidaq")
    except ImportError as exc:
        raise HardwareError(
            backend="nidaq",
            reason=f"cannot import puncture_rt.hal.nidaq ({exc}); install the 'nidaq' extra "
                   "(pip install 'puncture-rt[nidaq]') and NI-DAQmx",
        ) from None
    cls = getattr(mod, "NidaqBackend", None) or getattr(mod, "NiDaq", None)
    if cls is None:
        raise HardwareError(backend="nidaq", reason="puncture_rt.hal.nidaq defines no NidaqBackend class")
    backend = cls(rig, period_ns=period_ns)
    if not isinstance(backend, DaqBackend):
        raise HardwareError(backend="nidaq", reason="NidaqBackend is not a DaqBackend")
    return backend


def make_rig(rig: RigConfig, *, seed: int = 0, period_ns: int = 100_000) -> Rig:
    """Build (but do not open) the rig for ``rig.backend``.

    Parameters
    ----------
    rig
        Rig description.
    seed
        Seed of the simulated rig's noise (ignored by hardware).
    period_ns
        Control period, ns.

    Raises
    ------
    HardwareError
        The backend cannot be built.
    """
    if rig.backend is Backend.SIM:
        from puncture_rt.hal.sim import SimDaq

        backend: DaqBackend = SimDaq(rig, period_ns=period_ns, seed=seed)
    elif rig.backend is Backend.NIDAQ:
        backend = _nidaq_backend(rig, period_ns)
    else:  # pragma: no cover - the enum is closed
        raise HardwareError(backend=str(rig.backend), reason="unknown backend")
    return Rig(backend, rig)


def open_rig(rig: RigConfig, *, seed: int = 0, period_ns: int = 100_000) -> Rig:
    """Build the rig for ``rig.backend`` and open it. Raises HardwareError."""
    r = make_rig(rig, seed=seed, period_ns=period_ns)
    r.open()
    return r
