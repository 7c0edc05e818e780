"""The rig description (``hal/*.toml``): which hardware is attached and how it is calibrated.

The model's defaults describe the embedded simulated rig; ``hal/sim.toml`` spells the same
values out with their sources, and a test keeps the two equal.
"""

from __future__ import annotations

from enum import Enum
from typing import Literal

from pydantic import Field, model_validator

from puncture_rt.config._base import Model
from puncture_rt.config.sim import SimPhysics


class Backend(str, Enum):
    """HAL backend."""

    SIM = "sim"
    NIDAQ = "nidaq"


class TerminalConfig(str, Enum):
    """Analog-input terminal configuration (NI-DAQmx ``TerminalConfiguration``)."""

    DEFAULT = "default"          # the device's own default (differential on many NI boards)
    RSE = "rse"                  # referenced single-ended
    NRSE = "nrse"                # non-referenced single-ended
    DIFFERENTIAL = "differential"
    PSEUDO_DIFFERENTIAL = "pseudo_differential"


class Channels(Model):
    """Physical DAQ channel names (NI-DAQmx style for ``nidaq``; labels only for ``sim``)."""

    device: str = Field("Dev1", description="DAQ device name")
    force_ai: str = Field("ai0", description="analog input wired to the AE081 conditioner")
    position_ai: str = Field("ai1", description="analog input wired to the LK-H022 analog out")
    command_ao: str = Field("ao0", description="analog output wired to the amplifier input")
    position_invalid_di: str | None = Field(None, description="digital input for the LK-H022 alarm (None: voltage test)")
    ai_range_V: float = Field(10.0, gt=0.0, le=100.0, description="analog input range ±, V")
    ai_terminal: TerminalConfig = Field(TerminalConfig.DEFAULT,
                                        description="AI terminal configuration; must match the wiring")
    ao_range_V: float = Field(10.0, gt=0.0, le=100.0, description="analog output range ±, V")
    adc_bits: int = Field(16, ge=8, le=24, description="converter resolution, bits")


class WaitMode(str, Enum):
    """How DAQmx waits for the next sample clock (``DAQmx_RealTime_WaitForNextSampClkWaitMode``).

    The attribute takes NI's enum ``WaitMode3`` only (WAIT_FOR_INTERRUPT 12523, POLL 12524,
    from nidaqmx-python's codegen metadata); ``yield``/``sleep`` belong to other DAQmx wait
    attributes and are refused by the driver here (-200077), so they are not offered.
    """

    WAIT_FOR_INTERRUPT = "wait_for_interrupt"  # sleeps until the clock's interrupt: least CPU, more latency
    POLL = "poll"                              # spins on the device: lowest latency, one core busy


class Failsafe(Model):
    """Digital fail-safe line into the amplifier's enable/inhibit input, held by a DAQmx watchdog.

    While the loop runs, the line sits at ``enable_level``. The device's watchdog timer is
    reset every tick; if the process hangs or the host stalls, the timer expires after
    ``watchdog_timeout_s`` and the device drives the line to the other level (amplifier
    inhibited), and the run faults ``watchdog_expired``. This layer depends on the driver:
    if the driver clears a killed process's tasks, the watchdog goes with them (see
    :class:`Heartbeat` for the layer that does not). X-series watchdogs cover DIO/PFI lines
    only, not AO.

    ``enable_level = "low"`` is refused unless ``external_pullup`` says a pull-up resistor
    holds the line high (inhibit) while nothing drives it: X-series lines power up
    high-impedance with weak pull-downs, so an undriven active-low line reads "enabled".
    """

    line: str = Field(description="digital output line wired to the amplifier's enable input, e.g. 'port0/line1'")
    enable_level: Literal["high", "low"] = Field("high", description="level that enables the amplifier")
    external_pullup: bool = Field(False, description="an external pull-up holds the line high when undriven "
                                                     "(required for enable_level = 'low')")
    watchdog_timeout_s: float = Field(0.05, gt=0.0, le=10.0,
                                      description="watchdog expiration time, s (the loop resets it every tick)")

    @model_validator(mode="after")
    def _undriven_is_inhibit(self) -> "Failsafe":
        if self.enable_level == "low" and not self.external_pullup:
            raise ValueError("enable_level = 'low' enables the amplifier on an undriven line (X-series lines "
                             "power up with weak pull-downs); wire an external pull-up and set "
                             "external_pullup = true, or use an active-high enable input")
        return self


class Heartbeat(Model):
    """A DO line the loop toggles every tick, into an external retriggerable monostable or watchdog.

    The external circuit (docs/realtime.md, "Hardware heartbeat") inhibits the amplifier
    when the toggling stops for ``timeout_s``: after a kill, a host hang, a driver that
    cleared the tasks, a cable pulled or the DAQ losing power. It depends on no software.
    """

    line: str = Field(description="digital output line into the monostable's trigger input, e.g. 'port0/line2'")
    timeout_s: float = Field(0.001, gt=0.0, le=1.0,
                             description="the monostable's period (its RC), s: documents the wiring, "
                                         "checked against the loop period at open")


class NidaqOptions(Model):
    """NI-DAQmx settings (``[nidaq]``; ignored by the sim backend)."""

    wait_mode: WaitMode = Field(WaitMode.WAIT_FOR_INTERRUPT, description="DAQmx wait-for-next-sample-clock mode")
    timeout_s: float = Field(0.01, gt=0.0, le=10.0, description="timeout of each per-cycle wait/read/write, s")
    warmup_iters: int = Field(0, ge=0, le=100_000,
                              description="DAQmx NumOfWarmupIters: waits whose lateness DAQmx hides (its own "
                                          "default is 100); the loop counts missed clocks from its host "
                                          "clock either way")
    failsafe: Failsafe | None = Field(None, description="watchdog-held enable line (off unless configured)")
    heartbeat: Heartbeat | None = Field(None, description="DO line toggled every tick into an external "
                                                          "monostable (off unless configured)")


class ForceSensor(Model):
    """AE081 (AE801) silicon micro-force sensor with its signal conditioner."""

    uN_per_V: float = Field(200.0, gt=0.0, description="calibration, µN/V")
    offset_V: float = Field(0.0, description="conditioner output at zero force, V")
    range_uN: float = Field(2000.0, gt=0.0, description="measurement range ±, µN")


class PositionSensor(Model):
    """Keyence LK-H022 laser displacement sensor, analog output."""

    um_per_V: float = Field(25.0, gt=0.0, description="analog scale, µm/V")
    offset_V: float = Field(0.0, description="analog output at the zero position, V")
    range_um: float = Field(240.0, gt=0.0, description="usable range ±, µm (beyond it: invalid)")
    invalid_V: float = Field(10.8, description="analog output the head drives when the reading is invalid, V")


class Amplifier(Model):
    """Piezo voltage amplifier: DAQ volts in, piezo volts out."""

    gain: float = Field(15.0, gt=0.0, le=10_000.0, description="voltage gain, V/V")
    out_min_V: float = Field(-20.0, ge=-10_000.0, le=10_000.0, description="lowest output, V")
    out_max_V: float = Field(150.0, ge=-10_000.0, le=10_000.0, description="highest output, V")

    @model_validator(mode="after")
    def _range(self) -> "Amplifier":
        if self.out_min_V >= self.out_max_V:
            raise ValueError("out_min_V must be below out_max_V")
        return self

    def commandable_V(self, ao_range_V: float) -> tuple[float, float]:
        """The piezo voltages the rig can command, V: [out_min_V, out_max_V] ∩ ±ao_range_V·gain."""
        return (max(self.out_min_V, -ao_range_V * self.gain), min(self.out_max_V, ao_range_V * self.gain))


class RigConfig(Model):
    """A rig: backend, channels, driver calibrations and, for ``sim``, the physics."""

    schema_version: int = Field(1, ge=1, le=1, description="rig-file format version")
    name: str = Field("sim", pattern=r"^[A-Za-z0-9_\-]+$", description="rig name, used in telemetry keys")
    backend: Backend = Field(Backend.SIM, description="HAL backend")
    channels: Channels = Field(default_factory=Channels, description="DAQ channels")
    force_sensor: ForceSensor = Field(default_factory=ForceSensor, description="AE081 calibration")
    position_sensor: PositionSensor = Field(default_factory=PositionSensor, description="LK-H022 calibration")
    amplifier: Amplifier = Field(default_factory=Amplifier, description="voltage amplifier")
    nidaq: NidaqOptions = Field(default_factory=NidaqOptions, description="NI-DAQmx settings (backend 'nidaq')")
    sim: SimPhysics | None = Field(default_factory=SimPhysics, description="physics of the simulated rig")

    @property
    def output_range_V(self) -> tuple[float, float]:
        """The piezo voltages this rig can command, V (see :meth:`Amplifier.commandable_V`)."""
        return self.amplifier.commandable_V(self.channels.ao_range_V)

    @model_validator(mode="after")
    def _sim_needs_physics(self) -> "RigConfig":
        if self.backend is Backend.SIM and self.sim is None:
            raise ValueError("backend 'sim' needs a [sim] table")
        lines = [(k, v.strip().lower()) for k, v in (
            ("channels.position_invalid_di", self.channels.position_invalid_di),
            ("nidaq.failsafe.line", self.nidaq.failsafe.line if self.nidaq.failsafe else None),
            ("nidaq.heartbeat.line", self.nidaq.heartbeat.line if self.nidaq.heartbeat else None)) if v]
        for i, (k, v) in enumerate(lines):
            for k2, v2 in lines[i + 1:]:
                if v == v2:
                    raise ValueError(f"{k} and {k2} are the same line {v!r}: each needs its own")
        lo, hi = self.output_range_V
        if lo >= hi:
            raise ValueError(f"no voltage is commandable: amplifier range ∩ ±ao_range_V·gain is "
                             f"[{lo:g}, {hi:g}] V")
        return self


def with_sensor_headroom(rig: RigConfig) -> RigConfig:
    """The rig with wide sensor ranges, for timing benchmarks and tests on hosts that stall.

    A stall of a few ms lets the plant run on under a held voltage and can spike the force
    or position past the AE081/LK-H022 range or the converter rail, which flags the reading
    invalid and ends the run. Benchmarks of timing, recording and signals are not about
    that, so this widens both sensors: LK-H022 100 µm/V and ±1000 µm, AE081 5000 µN/V and
    ±50 mN. Not for control studies: the coarser scales change quantization.
    """
    return rig.model_copy(update={
        "position_sensor": rig.position_sensor.model_copy(update={"um_per_V": 100.0, "range_um": 1000.0}),
        "force_sensor": rig.force_sensor.model_copy(update={"uN_per_V": 5000.0, "range_uN": 50000.0}),
    })
