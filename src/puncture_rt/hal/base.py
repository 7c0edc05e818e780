"""The HAL contract, written once.

Two layers, as in ros2_control's hardware interfaces:

* :class:`DaqBackend` speaks volts: two analog inputs (force, position), one analog
  output (amplifier command) and a sample clock. ``sim`` and ``nidaq`` implement it.
* :class:`puncture_rt.hal.rig.Rig` wraps a backend with the device drivers (AE081,
  LK-H022, amplifier) and speaks µN, µm and piezo volts. The loop talks only to a Rig.

``read`` and ``write`` are called every cycle and return a :class:`Status`; they never
raise. ``open`` (setup) raises :class:`~puncture_rt.core.errors.HardwareError`. The lifecycle
hooks ``activate`` / ``deactivate`` (as ros2_control's hardware components have) bracket
a run between ``open`` and ``close`` and return a Status. The loop, not
the backend, decides how to react to an ERROR.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

from puncture_rt.core.compile.jit import FloatBuf


class Status(IntEnum):
    """Result of a per-cycle HAL call."""

    OK = 0
    ERROR = 1


@dataclass(slots=True)
class AnalogIn:
    """Raw analog-input sample, volts; mutated in place by :meth:`DaqBackend.read`."""

    force_V: float = math.nan
    position_V: float = math.nan
    position_alarm: bool = False  # LK-H022 alarm line, where wired
    t_ns: int = 0                 # sample time on the backend's clock


# The same sample as a flat float container (jit.zeros(AIN_SIZE)), for the kernels.
AIN_FORCE_V = 0
AIN_POSITION_V = 1
AIN_ALARM = 2   # 0.0 / 1.0
AIN_T_NS = 3    # whole ns, as a float
AIN_SIZE = 4


@dataclass(slots=True)
class Measurement:
    """Converted sample in physical units; mutated in place by ``Rig.read``."""

    f_uN: float = math.nan
    x_um: float = math.nan
    x_valid: bool = False   # False: LK-H022 invalid / out of range
    f_valid: bool = False   # False: outside the AE081 range or NaN
    t_ns: int = 0


# The same measurement as a flat float container (jit.zeros(M_SIZE)), for the kernels.
M_F_UN = 0
M_X_UM = 1
M_F_VALID = 2   # 0.0 / 1.0
M_X_VALID = 3   # 0.0 / 1.0
M_T_NS = 4      # whole ns, as a float
M_SIZE = 5


class NoiseBlocks(Protocol):
    """The simulated DAQ's pre-drawn noise, as the compiled tick sees it (:class:`puncture_rt.hal.sim.noise.NoiseScheduler`).

    The tick reads the current block (``current``: force, position) from its offsets
    table; when the kernel finds it used up, :meth:`refill` makes the next one current,
    and the pairs change places, so the tick points at the new pair.
    """

    @property
    def current(self) -> tuple[FloatBuf, FloatBuf]:
        """The block in use: (force normals × rms, µN; position normals × rms, µm)."""
        ...

    @property
    def pairs(self) -> tuple[FloatBuf, FloatBuf, FloatBuf, FloatBuf]:
        """Both pairs: the current (force, position), then the spare pair."""
        ...

    @property
    def next_block_ready(self) -> bool:
        """The current block is used up and the next is drawn: :meth:`refill` is only a swap."""
        ...

    def refill(self) -> None:
        """Make the next block current (drawing what is missing of it)."""
        ...


class CompiledIO(Protocol):
    """A backend whose read and write the tick runs in compiled code: the simulated DAQ's kernels
    (:func:`puncture_rt.hal.sim.daq.daq_read`, :func:`~puncture_rt.hal.sim.daq.daq_write`) over these containers."""

    @property
    def containers(self) -> tuple[FloatBuf, FloatBuf, FloatBuf, FloatBuf]:
        """The DAQ's state and parameters, then the plant's (``D_*``, ``DP_*``, ``S_*``, plant parameters)."""
        ...

    @property
    def noise(self) -> NoiseBlocks:
        """The pre-drawn noise the read adds."""
        ...


class DaqBackend(ABC):
    """A DAQ in volts. One instance per run; not thread-safe.

    Attributes
    ----------
    hardware_paced
        True when :meth:`wait_sample` blocks on a hardware sample clock.
    missed_clocks
        Sample clocks that passed unserved before the edge the last :meth:`wait_sample`
        returned on (0 when on time); the clock turns them into missed periods.
    late_ticks_harmless
        A late tick cannot hurt what the backend drives: nothing real is driven (the
        simulated plant advances with the held voltage, which only degrades the simulated
        result, and the supervisor's other checks still see it). ``run``'s automatic
        watchdog policy is then tolerant, not strict (docs/realtime.md, "Watchdog
        policy"). False for every hardware backend.
    fault_check
        A hard fault the backend detected (e.g. ``watchdog_expired``), "" when none: its
        ``write`` then returns ERROR and the loop trips this check instead of
        ``hal_write_error``.
    """

    hardware_paced: bool = False
    missed_clocks: int = 0
    late_ticks_harmless: bool = False
    fault_check: str = ""
    _ain_sample: AnalogIn | None = None

    def notes(self) -> list[str]:
        """Lines for the run summary's ``notes`` (what the operator should know; none by default)."""
        return []

    @abstractmethod
    def open(self) -> None:
        """Acquire the device and configure channels. Raises HardwareError."""

    @abstractmethod
    def close(self) -> None:
        """Release the device; safe to call twice."""

    @abstractmethod
    def read(self, t_ns: int, out: AnalogIn) -> Status:
        """Sample both analog inputs at time ``t_ns`` (ns since the run's t0) into ``out``.

        A simulated backend first advances its physics to ``t_ns`` holding the last
        written output; a hardware backend reads the latest converted sample.
        """

    @abstractmethod
    def write(self, volts: float) -> Status:
        """Write the analog output, volts (DAQ side, before the amplifier)."""

    def compiled_io(self) -> CompiledIO | None:
        """The containers of compiled I/O, for a backend whose read and write the tick can run itself.

        None (the default, NI-DAQmx): the tick calls :meth:`read` and :meth:`write` from
        Python around the same compiled kernel.
        """
        return None

    def read_buf(self, t_ns: int, ain: FloatBuf) -> Status:
        """:meth:`read` into the flat container ``ain`` (``AIN_*``), for the rig's conversion kernel.

        The default reads an :class:`AnalogIn` and copies it; a backend with compiled I/O
        fills ``ain`` in one kernel call. ``ain`` is written only when OK.
        """
        a = self._ain_sample
        if a is None:  # made on first use: a subclass need not call a base __init__
            a = self._ain_sample = AnalogIn()
        st = self.read(t_ns, a)
        if st is Status.OK:
            ain[AIN_FORCE_V] = a.force_V
            ain[AIN_POSITION_V] = a.position_V
            ain[AIN_ALARM] = 1.0 if a.position_alarm else 0.0
            ain[AIN_T_NS] = float(a.t_ns)
        return st

    def wait_sample(self) -> Status:
        """Block until the next hardware sample-clock tick (hardware-paced mode only).

        Sets :attr:`missed_clocks`; returns ERROR when no clock came (timeout, driver
        error, closed backend), never raises.
        """
        return Status.OK

    def begin_cycle(self) -> None:
        """A new cycle of a session starts (``run --wait-for-start``): its clock restarts at ``t_ns = 0``.

        Called between cycles, with no clock running. The default has nothing to do (a
        hardware backend reads a new embryo as it is); the simulated DAQ starts a fresh
        embryo at rest on its own clock's t = 0.
        """

    def idle(self, until_ns: int) -> None:
        """Background work in the loop's slack: called after a tick's work, before the wait for the next deadline.

        The fixed-rate loop calls it once per tick when time is left before the next
        deadline; lockstep clocks never do, so nothing may depend on it being called: work
        done here must be work the per-cycle calls would otherwise do themselves (the
        simulated DAQ draws its next noise block ahead). It runs on the loop thread, under
        its rules: no I/O, no logging, no allocation, and it returns by ``until_ns`` (in
        bounded pieces, so a late return is at most one piece late). Never raises. The
        default has nothing to do (a hardware backend such as NI-DAQmx).

        Parameters
        ----------
        until_ns
            Return by this ``time.monotonic_ns()`` time, ns (the loop's next deadline).
        """
        return None

    def activate(self) -> Status:
        """Lifecycle hook (ros2_control's on_activate): start streaming; called after :meth:`open`.

        The default has nothing to start (a backend whose tasks run from ``open``).
        The rig writes the safe output right after this. Never raises.
        """
        return Status.OK

    def deactivate(self) -> Status:
        """Lifecycle hook (on_deactivate): stop streaming; called after the safe output is written.

        The default has nothing to stop. Safe to call twice; never raises.
        """
        return Status.OK
