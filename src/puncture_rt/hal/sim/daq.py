"""The virtual DAQ: a :class:`~puncture_rt.hal.base.DaqBackend` wired to the simulated plant.

``read(t_ns)`` advances the plant from its own clock to ``t_ns`` in whole substeps
(``dt = period / substeps``) holding the last written output, whatever the gap: one
period in lockstep, the wall-clock time that actually passed in real-time mode. It then
produces the sensor voltages:

1. first-order sensor bandwidth, discretized exactly over the elapsed time (the true
   value is held over the interval);
2. transport delay of ``delay_samples`` reads (a ring of past filtered values);
3. Gaussian white noise (numpy ``Generator`` seeded from ``seed``, drawn in blocks);
   every read draws fresh noise, even at an unchanged time, as a converter would;
4. conversion to volts by the same drivers the rig uses, the LK-H022 alarm
   (beyond ``range_um`` the head drives ``invalid_V`` and raises its alarm);
5. clipping at the ``±ai_range_V`` rails and, with ``quantize``, 16-bit (``adc_bits``)
   quantization (an LK-H022 ``invalid_V`` beyond the rail reads as the rail, which is
   still beyond ``range_um``, so the driver flags it invalid either way).

``write(volts)`` quantizes the output over ``±ao_range_V`` and hands it to the amplifier
model (which multiplies by its gain). The run is deterministic for a seed.

Faults for the fault-injection suite can be switched on with :meth:`SimDaq.inject`.
"""

from __future__ import annotations

import math

import numpy as np

from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import FaultKind
from puncture_rt.errors import HardwareError
from puncture_rt.hal.base import AnalogIn, DaqBackend, Status
from puncture_rt.hal.drivers import ForceSensorDriver, PositionSensorDriver
from puncture_rt.hal.sim.physics import Plant

#: Standard normals drawn per block and channel.
NOISE_BLOCK: int = 4096


class _Quantizer:
    """Uniform ``bits``-bit converter over ±``range_V`` (round to nearest, clip at the rails)."""

    __slots__ = ("lsb_V", "inv_lsb", "lo_V", "hi_V")

    def __init__(self, range_V: float, bits: int) -> None:
        self.lsb_V = 2.0 * range_V / (1 << bits)
        self.inv_lsb = 1.0 / self.lsb_V
        self.lo_V = -range_V
        self.hi_V = range_V - self.lsb_V


class SimDaq(DaqBackend):
    """Simulated DAQ in volts.

    Parameters
    ----------
    rig
        Rig description; ``rig.sim`` must be set.
    period_ns
        Control period, ns (10 kHz: 100 000).
    seed
        Seed of the noise generator.

    Attributes
    ----------
    physics
        The :class:`~puncture_rt.hal.sim.physics.Plant` (ground truth for tests).
    last_write_V
        Last (quantized) output written, DAQ V.
    """

    hardware_paced = False

    def __init__(self, rig: RigConfig, period_ns: int = 100_000, seed: int = 0) -> None:
        if rig.sim is None:
            raise HardwareError(backend="sim", reason="rig has no [sim] table")
        if period_ns <= 0:
            raise HardwareError(backend="sim", reason=f"period_ns must be positive (got {period_ns})")
        phys = rig.sim
        self.rig = rig
        self.seed = int(seed)
        self.period_ns = int(period_ns)
        self.substeps = phys.substeps
        self._sub_ns = self.period_ns / self.substeps  # float: exact for 100 µs / 1..100 mostly
        dt_s = self._sub_ns * 1e-9
        self.physics = Plant(phys, out_min_V=rig.amplifier.out_min_V, out_max_V=rig.amplifier.out_max_V,
                             gain=rig.amplifier.gain, dt_s=dt_s)
        self._fdrv = ForceSensorDriver(rig.force_sensor)
        self._xdrv = PositionSensorDriver(rig.position_sensor)
        ch = rig.channels
        self._ai = _Quantizer(ch.ai_range_V, ch.adc_bits)
        self._ao = _Quantizer(ch.ao_range_V, ch.adc_bits)
        self._quantize = phys.quantize
        self._wf = 2.0 * math.pi * phys.force_sensor.bandwidth_hz
        self._wx = 2.0 * math.pi * phys.position_sensor.bandwidth_hz
        self._af_nom = 1.0 - math.exp(-self._wf * self.substeps * dt_s)
        self._ax_nom = 1.0 - math.exp(-self._wx * self.substeps * dt_s)
        self._dt_s = dt_s
        self._nf = float(phys.force_sensor.noise_rms)
        self._nx = float(phys.position_sensor.noise_rms)
        self._bf = float(phys.force_sensor.bias)
        self._bx = float(phys.position_sensor.bias)
        self._df = phys.force_sensor.delay_samples
        self._dx = phys.position_sensor.delay_samples
        self._x_range = float(rig.position_sensor.range_um)
        self._x_inv_V = float(rig.position_sensor.invalid_V)
        self._opened = False
        self.reset()

    # ------------------------------------------------------------------ lifecycle
    def reset(self) -> None:
        """Back to t = 0 with the plant at rest, the noise stream restarted from the seed."""
        self.physics.reset()
        self._t_ns = 0.0  # plant clock, ns (advances in whole substeps)
        self._rng = np.random.default_rng(self.seed)
        self._noise_f: list[float] = []
        self._noise_x: list[float] = []
        self._ni = NOISE_BLOCK
        self._refill()
        self._ff = self.physics.f_contact_uN
        self._xf = self.physics.x_um
        self._ring_f = [self._ff] * (self._df + 1)
        self._ring_x = [self._xf] * (self._dx + 1)
        self._ri_f = 0
        self._ri_x = 0
        self.last_write_V = 0.0
        self.physics.set_amp_input(0.0)
        self._fault: FaultKind | None = None
        self._fault_value = 0.0
        self._stuck_V = math.nan

    def open(self) -> None:
        """Nothing to acquire; marks the device open."""
        self._opened = True

    def close(self) -> None:
        """Marks the device closed; safe to call twice."""
        self._opened = False

    # ------------------------------------------------------------------ faults
    def inject(self, kind: FaultKind | None, value: float = 0.0) -> None:
        """Switch a fault on (``None``: off). ``late_tick`` is the loop's business and ignored.

        Parameters
        ----------
        kind
            Fault to inject.
        value
            Magnitude: µN for ``force_offset``.
        """
        if kind is FaultKind.LATE_TICK:
            kind = None
        self._fault = kind
        self._fault_value = float(value)
        self._stuck_V = math.nan

    # ------------------------------------------------------------------ helpers
    def _refill(self) -> None:
        self._noise_f = (self._rng.standard_normal(NOISE_BLOCK) * self._nf).tolist()
        self._noise_x = (self._rng.standard_normal(NOISE_BLOCK) * self._nx).tolist()
        self._ni = 0

    @property
    def t_ns(self) -> int:
        """Plant time, ns (a whole number of substeps)."""
        return int(round(self._t_ns))

    # ------------------------------------------------------------------ per cycle
    def read(self, t_ns: int, out: AnalogIn) -> Status:
        """Advance the plant to ``t_ns`` and sample both sensors into ``out`` (volts)."""
        n = int((t_ns - self._t_ns) / self._sub_ns + 1e-9)
        ph = self.physics
        if n > 0:
            ph.step(n)
            self._t_ns += n * self._sub_ns
            if n == self.substeps:
                af = self._af_nom
                ax = self._ax_nom
            else:
                el = n * self._dt_s
                af = 1.0 - math.exp(-self._wf * el)
                ax = 1.0 - math.exp(-self._wx * el)
            ff = self._ff + af * (ph.f_contact_uN - self._ff)
            xf = self._xf + ax * (ph.x_um - self._xf)
            self._ff = ff
            self._xf = xf
            rf = self._ring_f
            i = self._ri_f + 1
            if i == len(rf):
                i = 0
            rf[i] = ff
            self._ri_f = i
            rx = self._ring_x
            j = self._ri_x + 1
            if j == len(rx):
                j = 0
            rx[j] = xf
            self._ri_x = j
        # oldest entry of the ring = value delay_samples reads ago
        rf = self._ring_f
        i = self._ri_f + 1
        f_meas = rf[i if i < len(rf) else 0]
        rx = self._ring_x
        j = self._ri_x + 1
        x_meas = rx[j if j < len(rx) else 0]
        k = self._ni
        if k >= NOISE_BLOCK:
            self._refill()
            k = 0
        f_meas += self._noise_f[k] + self._bf
        x_meas += self._noise_x[k] + self._bx
        self._ni = k + 1
        fv = self._fdrv.to_V(f_meas)
        if -self._x_range <= x_meas <= self._x_range:
            xv = self._xdrv.to_V(x_meas)
            alarm = False
        else:
            xv = self._x_inv_V
            alarm = True
        q = self._ai
        if fv < q.lo_V:
            fv = q.lo_V
        elif fv > q.hi_V:
            fv = q.hi_V
        elif self._quantize and fv == fv:
            fv = math.floor(fv * q.inv_lsb + 0.5) * q.lsb_V
        if xv < q.lo_V:
            xv = q.lo_V
        elif xv > q.hi_V:
            xv = q.hi_V
        elif self._quantize and xv == xv:
            xv = math.floor(xv * q.inv_lsb + 0.5) * q.lsb_V
        status = Status.OK
        if self._fault is not None:
            status, fv, xv, alarm = self._apply_fault(fv, xv, alarm)
        out.force_V = fv
        out.position_V = xv
        out.position_alarm = alarm
        out.t_ns = int(round(self._t_ns))
        return status

    def _apply_fault(self, fv: float, xv: float, alarm: bool) -> tuple[Status, float, float, bool]:
        kind = self._fault
        if kind is FaultKind.READ_ERROR:
            return Status.ERROR, math.nan, math.nan, alarm
        if kind is FaultKind.FORCE_NAN:
            fv = math.nan
        elif kind is FaultKind.POSITION_NAN:
            xv = math.nan
        elif kind is FaultKind.FORCE_STUCK:
            if self._stuck_V != self._stuck_V:
                self._stuck_V = fv
            fv = self._stuck_V
        elif kind is FaultKind.POSITION_INVALID:
            xv = self._x_inv_V
            alarm = True
        elif kind is FaultKind.FORCE_OFFSET:
            fv += self._fault_value / self._fdrv._k
        return Status.OK, fv, xv, alarm

    def write(self, volts: float) -> Status:
        """Quantize the output (DAQ V) and set the amplifier input; NaN is refused."""
        if self._fault is FaultKind.WRITE_ERROR or volts != volts:
            return Status.ERROR
        q = self._ao
        if volts < q.lo_V:
            volts = q.lo_V
        elif volts > q.hi_V:
            volts = q.hi_V
        elif self._quantize:
            volts = math.floor(volts * q.inv_lsb + 0.5) * q.lsb_V
        self.last_write_V = volts
        self.physics.set_amp_input(volts)
        return Status.OK
