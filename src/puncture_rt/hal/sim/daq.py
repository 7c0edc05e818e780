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
model (which multiplies by its gain). The run is deterministic for a seed. Injected faults
are the tick's (:mod:`puncture_rt.blocks.faults`), not the DAQ's.

Compiled path
-------------
The per-read and per-write arithmetic are the kernels :func:`daq_read` and
:func:`daq_write` (:mod:`puncture_rt.core.compile.jit`) over :attr:`SimDaq.state` (indices ``D_*``,
the two delay rings at their end, the noise index at ``NOISE_I``), :attr:`SimDaq.params`
(``DP_*``, with the drivers' calibration blocks) and the plant's containers, and its noise
(:class:`~puncture_rt.hal.sim.noise.NoiseScheduler`: blocks drawn ahead in the loop's
slack). :meth:`SimDaq.compiled_io` hands these containers to the tick, which calls the
two kernels itself (:func:`puncture_rt.tick.kernel.sim_tick`).
"""

from __future__ import annotations

import math

from puncture_rt.core.compile import jit
from puncture_rt.config.rig import RigConfig
from puncture_rt.core.errors import HardwareError
from puncture_rt.hal.base import (
    AIN_ALARM, AIN_FORCE_V, AIN_POSITION_V, AIN_SIZE, AIN_T_NS, AnalogIn, CompiledIO, DaqBackend, Status,
)
from puncture_rt.hal.drivers import (
    FD_SIZE, PD_INV, PD_RANGE, PD_SIZE, ForceSensorDriver, PositionSensorDriver, force_to_V, position_to_V,
)
from puncture_rt.hal.sim.noise import NOISE_BLOCK, NOISE_I, NOISE_PIECE, NoiseScheduler
from puncture_rt.hal.sim.physics import Plant, plant_run, plant_set_input
from puncture_rt.hal.sim.slots import S_F, S_X
from puncture_rt.core.compile.jit import FloatBuf, njit

__all__ = ["AIN_ALARM", "AIN_FORCE_V", "AIN_POSITION_V", "AIN_SIZE", "AIN_T_NS", "NOISE_BLOCK", "NOISE_I", "NOISE_PIECE",
           "SimDaq", "daq_read", "daq_write"]

# SimDaq.state indices (the delay rings follow at D_RING)
D_T_NS = 0         # plant clock, ns (whole substeps, float)
D_FF = 1           # bandwidth-filtered force, µN
D_XF = 2           # bandwidth-filtered position, µm
D_RI_F = 3         # ring index of the newest force entry
D_RI_X = 4         # ring index of the newest position entry
# 5: NOISE_I (hal.sim.noise), the next unused entry of the current noise block
D_LAST_WRITE = 6   # last (quantized) output written, DAQ V
D_RING = 7

# converter block: Q_LO, Q_HI rails (V), LSB (V) and its inverse
Q_LO = 0
Q_HI = 1
Q_LSB = 2
Q_INV_LSB = 3
Q_SIZE = 4

# SimDaq.params indices
DP_SUB_NS = 0      # substep, ns (float)
DP_SUBSTEPS = 1
DP_DT_S = 2        # substep, s
DP_WF = 3          # force-sensor bandwidth, rad/s
DP_WX = 4
DP_AF_NOM = 5      # filter coefficient over one period
DP_AX_NOM = 6
DP_BF = 7          # force bias, µN
DP_BX = 8          # position bias, µm
DP_QUANTIZE = 9    # 0/1
DP_RF_O = 10       # force ring: offset into the state, length
DP_RF_N = 11
DP_RX_O = 12       # position ring
DP_RX_N = 13
DP_AI = 14                 # input converter (Q_SIZE)
DP_AO = DP_AI + Q_SIZE     # output converter (Q_SIZE)
DP_FDRV = DP_AO + Q_SIZE   # force-sensor calibration (drivers.FD_*)
DP_XDRV = DP_FDRV + FD_SIZE  # position-sensor calibration (drivers.PD_*)
DP_SIZE = DP_XDRV + PD_SIZE

_STATUS = (Status.OK, Status.ERROR)


def _set_converter(pr: FloatBuf, o: int, range_V: float, bits: int) -> None:
    """Uniform ``bits``-bit converter over ±``range_V`` (round to nearest, clip at the rails)."""
    lsb = 2.0 * range_V / (1 << bits)
    pr[o + Q_LSB] = lsb
    pr[o + Q_INV_LSB] = 1.0 / lsb
    pr[o + Q_LO] = -range_V
    pr[o + Q_HI] = range_V - lsb


@njit
def _convert(pr: FloatBuf, o: int, v: float, quantize: bool) -> float:
    """Clip ``v`` (V) at the converter's rails and, with ``quantize``, round it to the LSB (NaN stays)."""
    if v < pr[o + Q_LO]:
        return pr[o + Q_LO]
    if v > pr[o + Q_HI]:
        return pr[o + Q_HI]
    if quantize and v == v:
        return math.floor(v * pr[o + Q_INV_LSB] + 0.5) * pr[o + Q_LSB]
    return v


@njit
def _round_half_even(x: float) -> float:
    """Python's ``round(x)`` (ties to even), as a float."""
    r = math.floor(x)
    diff = x - r
    if diff > 0.5 or (diff == 0.5 and r % 2 != 0):
        r += 1
    return float(r)


@njit(inline=True)
def daq_read(dst: FloatBuf, dpr: FloatBuf, pst: FloatBuf, ppr: FloatBuf, noise_f: FloatBuf, noise_x: FloatBuf,
             t_ns: float, ain: FloatBuf) -> int:
    """:meth:`SimDaq.read` without the injected faults: advance the plant to ``t_ns``, sample into ``ain``.

    Precondition: ``dst[NOISE_I] < NOISE_BLOCK`` (the caller refills first). Writes
    ``ain[AIN_FORCE_V]``, ``ain[AIN_POSITION_V]`` (V), ``ain[AIN_ALARM]`` (0/1) and
    ``ain[AIN_T_NS]`` (the plant clock, whole ns). Returns 0 (OK), or 1 with nothing done
    when the precondition is broken (compiled code does not check bounds: this keeps a
    forgotten refill from reading past the block).
    """
    if dst[NOISE_I] >= NOISE_BLOCK:
        return 1
    sub_ns = dpr[DP_SUB_NS]
    n = int((t_ns - dst[D_T_NS]) / sub_ns + 1e-9)
    rfo = int(dpr[DP_RF_O])
    rfn = int(dpr[DP_RF_N])
    rxo = int(dpr[DP_RX_O])
    rxn = int(dpr[DP_RX_N])
    if n > 0:
        plant_run(pst, ppr, n)
        dst[D_T_NS] += n * sub_ns
        if n == int(dpr[DP_SUBSTEPS]):
            af = dpr[DP_AF_NOM]
            ax = dpr[DP_AX_NOM]
        else:
            el = n * dpr[DP_DT_S]
            af = 1.0 - math.exp(-dpr[DP_WF] * el)
            ax = 1.0 - math.exp(-dpr[DP_WX] * el)
        ff = dst[D_FF] + af * (pst[S_F] - dst[D_FF])
        xf = dst[D_XF] + ax * (pst[S_X] - dst[D_XF])
        dst[D_FF] = ff
        dst[D_XF] = xf
        i = int(dst[D_RI_F]) + 1
        if i == rfn:
            i = 0
        dst[rfo + i] = ff
        dst[D_RI_F] = float(i)
        j = int(dst[D_RI_X]) + 1
        if j == rxn:
            j = 0
        dst[rxo + j] = xf
        dst[D_RI_X] = float(j)
    # oldest entry of the ring = value delay_samples reads ago
    i = int(dst[D_RI_F]) + 1
    f_meas = dst[rfo + (i if i < rfn else 0)]
    j = int(dst[D_RI_X]) + 1
    x_meas = dst[rxo + (j if j < rxn else 0)]
    k = int(dst[NOISE_I])
    f_meas += noise_f[k] + dpr[DP_BF]
    x_meas += noise_x[k] + dpr[DP_BX]
    dst[NOISE_I] = float(k + 1)
    fv = force_to_V(dpr, DP_FDRV, f_meas)
    x_range = dpr[DP_XDRV + PD_RANGE]
    if -x_range <= x_meas <= x_range:
        xv = position_to_V(dpr, DP_XDRV, x_meas)
        alarm = 0.0
    else:
        xv = dpr[DP_XDRV + PD_INV]
        alarm = 1.0
    quantize = dpr[DP_QUANTIZE] != 0.0
    ain[AIN_FORCE_V] = _convert(dpr, DP_AI, fv, quantize)
    ain[AIN_POSITION_V] = _convert(dpr, DP_AI, xv, quantize)
    ain[AIN_ALARM] = alarm
    ain[AIN_T_NS] = _round_half_even(dst[D_T_NS])
    return 0


@njit
def daq_write(dst: FloatBuf, dpr: FloatBuf, pst: FloatBuf, ppr: FloatBuf, volts: float) -> int:
    """:meth:`SimDaq.write` without the injected fault: quantize (DAQ V), set the amplifier input.

    Returns 1 (ERROR, nothing written) for a NaN, else 0.
    """
    if volts != volts:
        return 1
    v = _convert(dpr, DP_AO, volts, dpr[DP_QUANTIZE] != 0.0)
    dst[D_LAST_WRITE] = v
    plant_set_input(pst, ppr, v)
    return 0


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
    state, params
        The DAQ's flat containers (``D_*``, ``DP_*``); never replaced.
    noise
        The sensor noise (:class:`~puncture_rt.hal.sim.noise.NoiseScheduler`).
    last_write_V
        Last (quantized) output written, DAQ V.
    """

    hardware_paced = False
    late_ticks_harmless = True  # nothing real is driven: a late tick only degrades the simulated result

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
        sub_ns = self.period_ns / self.substeps  # float: exact for 100 µs / 1..100 mostly
        dt_s = sub_ns * 1e-9
        self.physics = Plant(phys, out_min_V=rig.amplifier.out_min_V, out_max_V=rig.amplifier.out_max_V,
                             gain=rig.amplifier.gain, dt_s=dt_s, seed=self.seed)
        wf = 2.0 * math.pi * phys.force_sensor.bandwidth_hz
        wx = 2.0 * math.pi * phys.position_sensor.bandwidth_hz
        nrf = phys.force_sensor.delay_samples + 1
        nrx = phys.position_sensor.delay_samples + 1
        pr = jit.zeros(DP_SIZE)
        pr[DP_SUB_NS] = sub_ns
        pr[DP_SUBSTEPS] = float(self.substeps)
        pr[DP_DT_S] = dt_s
        pr[DP_WF] = wf
        pr[DP_WX] = wx
        pr[DP_AF_NOM] = 1.0 - math.exp(-wf * self.substeps * dt_s)
        pr[DP_AX_NOM] = 1.0 - math.exp(-wx * self.substeps * dt_s)
        pr[DP_BF] = float(phys.force_sensor.bias)
        pr[DP_BX] = float(phys.position_sensor.bias)
        pr[DP_QUANTIZE] = 1.0 if phys.quantize else 0.0
        pr[DP_RF_O] = float(D_RING)
        pr[DP_RF_N] = float(nrf)
        pr[DP_RX_O] = float(D_RING + nrf)
        pr[DP_RX_N] = float(nrx)
        ch = rig.channels
        _set_converter(pr, DP_AI, ch.ai_range_V, ch.adc_bits)
        _set_converter(pr, DP_AO, ch.ao_range_V, ch.adc_bits)
        ForceSensorDriver(rig.force_sensor, pr, DP_FDRV)     # the calibrations, written into pr
        PositionSensorDriver(rig.position_sensor, pr, DP_XDRV)
        self.params: FloatBuf = pr
        self.state: FloatBuf = jit.zeros(D_RING + nrf + nrx)
        self.noise = NoiseScheduler(self.seed, phys.force_sensor.noise_rms, phys.position_sensor.noise_rms,
                                    self.state)
        self._ain = jit.zeros(AIN_SIZE)
        self._opened = False
        self.reset()

    # ------------------------------------------------------------------ lifecycle
    def reset(self) -> None:
        """Back to t = 0 with the plant at rest, the noise stream restarted from the seed."""
        ph = self.physics
        ph.reset()
        st = self.state
        pr = self.params
        st[D_T_NS] = 0.0
        self.noise.reset()
        ff = ph.f_contact_uN
        xf = ph.x_um
        st[D_FF] = ff
        st[D_XF] = xf
        for i in range(int(pr[DP_RF_N])):
            st[int(pr[DP_RF_O]) + i] = ff
        for i in range(int(pr[DP_RX_N])):
            st[int(pr[DP_RX_O]) + i] = xf
        st[D_RI_F] = 0.0
        st[D_RI_X] = 0.0
        st[D_LAST_WRITE] = 0.0
        ph.set_amp_input(0.0)

    def begin_cycle(self) -> None:
        """A new cycle's clock starts at t = 0: a fresh embryo at rest (:meth:`reset`); else the
        plant would wait, frozen, until the new clock passed the old one's time."""
        self.reset()

    def open(self) -> None:
        """Nothing to acquire; marks the device open."""
        self._opened = True

    def close(self) -> None:
        """Marks the device closed; safe to call twice."""
        self._opened = False

    def compiled_io(self) -> CompiledIO:
        """This DAQ: its containers and its noise, for the tick's compiled read and write."""
        return self

    @property
    def containers(self) -> tuple[FloatBuf, FloatBuf, FloatBuf, FloatBuf]:
        """The DAQ's state and parameters, then the plant's (the arguments of :func:`daq_read`)."""
        return self.state, self.params, self.physics.state, self.physics.params

    def idle(self, until_ns: int) -> None:
        """The loop's slack: the noise draws its next block ahead (:meth:`NoiseScheduler.idle
        <puncture_rt.hal.sim.noise.NoiseScheduler.idle>`)."""
        self.noise.idle(until_ns)

    @property
    def t_ns(self) -> int:
        """Plant time, ns (a whole number of substeps)."""
        return int(round(self.state[D_T_NS]))

    @property
    def last_write_V(self) -> float:
        """Last (quantized) output written, DAQ V."""
        return float(self.state[D_LAST_WRITE])

    # ------------------------------------------------------------------ per cycle
    def read_buf(self, t_ns: int, ain: FloatBuf) -> Status:
        """:meth:`read` into a flat container ``ain`` (``AIN_*``): one kernel call."""
        noise = self.noise
        if noise.used_up:
            noise.refill()
        daq_read(self.state, self.params, self.physics.state, self.physics.params, noise.noise_f, noise.noise_x,
                 t_ns, ain)
        return Status.OK

    def read(self, t_ns: int, out: AnalogIn) -> Status:
        """Advance the plant to ``t_ns`` and sample both sensors into ``out`` (volts)."""
        ain = self._ain
        status = self.read_buf(t_ns, ain)
        out.force_V = float(ain[AIN_FORCE_V])
        out.position_V = float(ain[AIN_POSITION_V])
        out.position_alarm = bool(ain[AIN_ALARM] != 0.0)
        out.t_ns = int(ain[AIN_T_NS])
        return status

    def write(self, volts: float) -> Status:
        """Quantize the output (DAQ V) and set the amplifier input; NaN is refused."""
        return _STATUS[daq_write(self.state, self.params, self.physics.state, self.physics.params, volts)]
