"""The run configuration (``configs/*.toml``): what to do on a rig.

The model's defaults are the embedded default run: ARETDIC with the paper's gains on
the cosine force trajectory (``configs/paper-cosine.toml`` spells the same values out;
a test keeps the two equal).
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, SerializeAsAny, ValidationError, field_validator, model_validator

from puncture_rt.config._base import LocatedValueError, Model, config_error_from_validation, safe_path_string
from puncture_rt.config import laws as _laws
from puncture_rt.config.controller import ControllerName, Environment, Gains, Impedance
from puncture_rt.config.scenario import DURATION_MAX_S, Cosine, Phase, Scenario

#: Largest shared-memory ring, samples (2^22 × 132 B ≈ 550 MB of /dev/shm, 7 min at 10 kHz).
RING_CAPACITY_MAX: int = 1 << 22
#: Largest MCAP chunk, bytes (64 MiB): a chunk is built in memory before it is written.
CHUNK_SIZE_MAX: int = 1 << 26
#: zstd levels libzstd accepts (ZSTD_minCLevel() … ZSTD_maxCLevel(); 0 means zstd's default, 3).
ZSTD_LEVEL_MIN: int = -(1 << 17)
ZSTD_LEVEL_MAX: int = 22
#: Default zstd level of a recording (docs/recording.md "Compression level" has the measurements).
ZSTD_LEVEL_DEFAULT: int = -3
#: Longest injected late tick, ms.
LATE_TICK_MAX_MS: float = 1000.0


class OverrunPolicy(str, Enum):
    """What the fixed-rate loop does when a tick starts after its deadline."""

    SKIP = "skip"                     # keep phase: skip the missed periods and count them
    CATCH_UP = "catch_up"             # run the missed ticks back to back
    HARDWARE_PACED = "hardware_paced"  # the DAQ sample clock paces the loop


class LoopScheduler(str, Enum):
    """The loop process's scheduling policy (docs/realtime.md, "Wait strategy")."""

    FIFO = "fifo"    # SCHED_FIFO at loop.priority when permitted (else it stays SCHED_OTHER, reported)
    OTHER = "other"  # SCHED_OTHER: never ask for SCHED_FIFO; a busy-wait on the pinned CPU


class GapPolicy(str, Enum):
    """What the controller does on a tick that follows missed periods (see Controller.on_gap)."""

    HOLD = "hold"  # hold Ĥ, re-prime the derivative histories, u continuous
    OFF = "off"    # feed the samples as if Δt were constant (the paper's assumption)


class WatchdogPolicy(str, Enum):
    """How the deadline watchdogs treat missed periods (docs/realtime.md, "Watchdog policy")."""

    AUTO = "auto"          # the backend's: strict on hardware, tolerant on the simulated rig
    STRICT = "strict"      # the supervisor's limits as configured (missed_deadlines_max, success_min)
    TOLERANT = "tolerant"  # simulated rig only: trip only on a stall of a whole second; count every miss


class LoopSettings(Model):
    """Fixed-rate loop settings (the rate is 1/gains.dt_s)."""

    overrun: OverrunPolicy = Field(OverrunPolicy.SKIP, description="overrun policy")
    busy_wait_ns: int = Field(150_000, ge=0, le=10_000_000, description="final part of each wait spent spinning, ns")
    cpu: int | None = Field(None, ge=0, le=4095, description="CPU to pin the loop process to (None: last CPU)")
    priority: int = Field(80, ge=1, le=99, description="SCHED_FIFO priority if allowed")
    scheduler: LoopScheduler = Field(LoopScheduler.FIFO, description="fifo: ask for SCHED_FIFO at priority "
                                     "(best effort); other: stay SCHED_OTHER and busy-wait on the pinned CPU")
    ring_capacity: int = Field(65536, ge=1024, le=RING_CAPACITY_MAX,
                               description="shared-memory ring size, samples (1024 … 2^22)")
    gap_policy: GapPolicy = Field(GapPolicy.HOLD, description="controller reaction to missed periods")
    watchdog: WatchdogPolicy = Field(WatchdogPolicy.AUTO, description="deadline watchdog policy: auto (the "
                                     "backend's), strict, or tolerant (simulated rig only)")


class SupervisorLimits(Model):
    """Per-tick safety checks (issue 4). Voltage limits also come from the rig file."""

    force_max_uN: float = Field(1500.0, gt=0.0, le=1e9, description="|f| above this trips the run, µN")
    position_min_um: float = Field(-50.0, ge=-1e6, le=1e6, description="position envelope lower bound, µm")
    position_max_um: float = Field(200.0, ge=-1e6, le=1e6, description="position envelope upper bound, µm")
    slew_max_V_per_s: float = Field(2.0e6, gt=0.0, le=1e9, description="command slew limit, V/s")
    stuck_samples: int = Field(0, ge=0, le=1_000_000_000, description="trip when a sensor repeats exactly N times (0: off)")
    missed_deadlines_max: int = Field(20, ge=1, le=1_000_000_000, description="trip after N consecutive missed deadlines")
    success_window: int = Field(100, ge=10, le=1_000_000, description="ticks in the deadline success-rate window")
    success_min: float = Field(0.5, ge=0.0, le=1.0, description="minimum on-time fraction in the window")
    blackbox_samples: int = Field(2000, ge=0, le=RING_CAPACITY_MAX, description="samples kept before a fault, for the record")
    safe_voltage_V: float = Field(0.0, description="output in armed/stopping/fault, V; must lie in the rig's "
                                                   "commandable range (amplifier range ∩ ±ao_range_V·gain)")
    stop_slew_V_per_s: float = Field(500.0, ge=1.0, le=1e9,
                                     description="ramp rate to the safe voltage, V/s (≥ 1, so a stop ends)")
    # session checks (issue 19): the limits are argued in docs/session.md
    saturation_share_max: float = Field(0.5, gt=0.0, le=1.0, description="trip when more than this share of "
                                        "the ticks in the saturation window were limited (1.0: off)")
    saturation_window_s: float = Field(0.1, ge=1e-3, le=10.0, description="saturation window, s")
    chatter_max_V: float = Field(10.0, gt=0.0, le=1e9, description="trip when the rms of u above "
                                 "chatter_cutoff_hz, over chatter_window_s, exceeds this, V")
    chatter_cutoff_hz: float = Field(500.0, gt=0.0, le=1e6, description="chatter band's lower edge, Hz")
    chatter_window_s: float = Field(0.02, ge=1e-4, le=60.0, description="chatter's averaging time, s")
    force_error_max_uN: float = Field(200.0, gt=0.0, le=1e9, description="trip when the rms force error "
                                      "over force_error_window_s exceeds this (phases with k_f > 0), µN")
    force_error_window_s: float = Field(0.5, ge=1e-4, le=60.0, description="force-error envelope's averaging time, s")
    k_hat_max_um_s2: float = Field(1.0e6, gt=0.0, le=1e12, description="trip when k̂ exceeds this, µm/s² "
                                   "(M̃·k̂ is the switching term's amplitude, V)")

    @model_validator(mode="after")
    def _envelope(self) -> "SupervisorLimits":
        if self.position_min_um >= self.position_max_um:
            raise ValueError("position_min_um must be below position_max_um")
        return self

    def saturation_window_ticks(self, dt_s: float) -> int:
        """The saturation window in ticks of ``dt_s``."""
        return max(1, round(self.saturation_window_s / dt_s))


class Compression(str, Enum):
    """MCAP chunk compression."""

    ZSTD = "zstd"
    LZ4 = "lz4"
    NONE = "none"


class Recording(Model):
    """MCAP recording settings."""

    enabled: bool = Field(True, description="record every sample to MCAP")
    out_dir: str = Field("runs", min_length=1, description="folder for timestamped files when --out is not given")
    compression: Compression = Field(Compression.ZSTD, description="chunk compression")
    chunk_size_bytes: int = Field(1 << 20, ge=4096, le=CHUNK_SIZE_MAX, description="target chunk size, bytes (4 KiB … 64 MiB)")
    zstd_level: int = Field(ZSTD_LEVEL_DEFAULT, ge=ZSTD_LEVEL_MIN, le=ZSTD_LEVEL_MAX,
                            description="zstd level when compression is zstd (negative: faster, larger files)")

    @field_validator("out_dir")
    @classmethod
    def _out_dir(cls, v: str) -> str:
        return safe_path_string(v, what="out_dir")


class Telemetry(Model):
    """Zenoh telemetry settings (issue 5)."""

    enabled: bool = Field(True, description="publish live telemetry on Zenoh in `run`")
    rig_name: str | None = Field(None, pattern=r"^[A-Za-z0-9_\-]+$", description="overrides the rig file's name")
    batch_ms: float = Field(10.0, gt=0.0, le=1000.0, description="sample batch period, ms")
    status_hz: float = Field(10.0, gt=0.0, le=100.0, description="status publish rate, Hz")
    commands_enabled: bool = Field(False, description="accept remote cmd/* (needs access control)")


class FaultKind(str, Enum):
    """Faults the rig or loop can inject, for the fault-injection suite."""

    FORCE_NAN = "force_nan"
    POSITION_NAN = "position_nan"
    FORCE_STUCK = "force_stuck"
    POSITION_INVALID = "position_invalid"
    FORCE_OFFSET = "force_offset"
    LATE_TICK = "late_tick"
    READ_ERROR = "read_error"
    WRITE_ERROR = "write_error"


class FaultInjection(Model):
    """One injected fault: active from ``at_s`` for ``duration_s``."""

    kind: FaultKind = Field(..., description="what to inject")
    at_s: float = Field(..., ge=0.0, le=DURATION_MAX_S, description="start time from run start, s")
    duration_s: float = Field(0.01, gt=0.0, le=DURATION_MAX_S, description="how long it lasts, s")
    value: float = Field(0.0, ge=-1e9, le=1e9, description="magnitude: µN for force_offset, ms for late_tick")

    @model_validator(mode="after")
    def _late_tick(self) -> "FaultInjection":
        if self.kind is FaultKind.LATE_TICK and not 0.0 <= self.value <= LATE_TICK_MAX_MS:
            raise LocatedValueError("value", f"a late_tick lasts 0 … {LATE_TICK_MAX_MS:g} ms (got {self.value!r})")
        return self


#: ``--set`` overrides that switch the supervisor's watchdogs and limits off. For benchmarks
#: and tests of timing, recording and telemetry on hosts that stall; never for a real cell.
#: Pair with :func:`puncture_rt.config.rig.with_sensor_headroom`.
SUPERVISOR_OFF_OVERRIDES: tuple[str, ...] = (
    "supervisor.missed_deadlines_max=1000000000", "supervisor.success_min=0.0",
    # the widened sensor ranges of with_sensor_headroom: a limit must lie inside the sensor's range
    "supervisor.force_max_uN=50000", "supervisor.position_min_um=-1000", "supervisor.position_max_um=1000",
    # the session checks: on a loaded host the missed periods that the tolerant watchdog lets pass
    # make the law chatter, which is control's business, not the plumbing's these runs test
    "supervisor.saturation_share_max=1.0", "supervisor.chatter_max_V=1e9", "supervisor.force_error_max_uN=1e9",
    "supervisor.k_hat_max_um_s2=1e12",
)


def _controller_schema(schema: dict[str, Any]) -> None:
    """``controller``'s JSON schema: the registered laws' names, each with its summary."""
    schema["enum"] = _laws.names()
    schema["description"] = "controller name: " + "; ".join(f"{x.name}: {x.summary}" for x in _laws.laws())


def _tables_schema(schema: dict[str, Any]) -> None:
    """``controllers``' JSON schema: one table per law with a parameter model, that model's schema."""
    schema.pop("additionalProperties", None)
    schema["properties"] = {x.name: x.params.model_json_schema() for x in _laws.laws() if x.params is not None}
    schema["additionalProperties"] = False


class RunConfig(Model):
    """A whole run: controller, impedance, scenario, loop, supervisor, recording, faults."""

    schema_version: Literal[1] = Field(1, description="run-file format version")
    rig: str | None = Field(None, min_length=1, description="rig file, relative to this file; None: embedded sim rig")
    controller: str = Field(ControllerName.ARETDIC.value, description="controller name (a registered law)",
                            json_schema_extra=lambda schema: _controller_schema(schema))
    seed: int = Field(0, ge=0, le=2**63 - 1, description="random seed of the simulated rig")
    gains: Gains = Field(default_factory=Gains, description="control parameters (section IV-C)")
    controllers: dict[str, SerializeAsAny[Model]] = Field(
        default_factory=dict, description="per-law parameter tables, [controllers.<name>] (laws with their own model)",
        json_schema_extra=lambda schema: _tables_schema(schema))
    impedance: Impedance = Field(default_factory=Impedance, description="initial impedance (eq. 2)")
    environment: Environment | None = Field(
        default_factory=lambda: Environment(k_e=0.5, b_e=1e-4, n=1.5),
        description="assumed HC environment for `analyze steady-state` (eqs. 5–7)",
    )
    scenario: Scenario = Field(
        default_factory=lambda: Scenario(
            name="cosine",
            phases=[Phase(name="track", duration_s=6.0,
                          force=Cosine(offset=250.0, amplitude=250.0, period_s=2.0),
                          position=Cosine(offset=50.0, amplitude=50.0, period_s=2.0))],
        ),
        description="reference phases",
    )
    loop: LoopSettings = Field(default_factory=LoopSettings, description="fixed-rate loop settings")
    supervisor: SupervisorLimits = Field(default_factory=SupervisorLimits, description="safety limits")
    recording: Recording = Field(default_factory=Recording, description="MCAP recording")
    telemetry: Telemetry = Field(default_factory=Telemetry, description="Zenoh telemetry")
    faults: list[FaultInjection] = Field(default_factory=list, max_length=1000,
                                         description="injected faults (off by default)")

    @field_validator("controller", mode="before")
    @classmethod
    def _known_law(cls, v: Any) -> Any:
        v = getattr(v, "value", v)  # a ControllerName
        if isinstance(v, str):
            try:
                _laws.get(v)
            except _laws.LawError as exc:
                raise LocatedValueError("", exc.rule) from None
        return v

    @field_validator("controllers", mode="before")
    @classmethod
    def _law_tables(cls, v: Any) -> Any:
        """Each ``[controllers.<name>]`` table validated by that law's parameter model."""
        if not isinstance(v, dict):
            return v
        out: dict[str, Model] = {}
        for name, table in v.items():
            try:
                law = _laws.get(name)
            except _laws.LawError as exc:
                raise LocatedValueError(str(name), exc.rule) from None
            if law.params is None:
                raise LocatedValueError(str(name), "this law has no table of its own: it reads [gains]")
            if isinstance(table, law.params):
                out[name] = table
                continue
            try:
                out[name] = law.params.model_validate(table)
            except ValidationError as exc:
                err = config_error_from_validation(exc, source="")
                raise LocatedValueError(f"{name}.{err.field}".rstrip("."), err.rule) from None
        return out

    def law_params(self, name: str | None = None) -> Model | None:
        """The parameters of law ``name`` (default: this run's): its table, or its model's defaults."""
        key = str(getattr(name, "value", name)) if name is not None else self.controller
        law = _laws.get(key)
        return self.controllers.get(key) if key in self.controllers else law.default_params()

    @field_validator("rig")
    @classmethod
    def _rig_path(cls, v: str | None) -> str | None:
        return None if v is None else safe_path_string(v, what="rig")

    @model_validator(mode="after")
    def _merged_phases(self) -> "RunConfig":
        """Check each phase's impedance as it is in force, merged with the ones before it."""
        try:
            self.scenario.impedances(self.impedance)
        except LocatedValueError as exc:
            raise LocatedValueError(f"scenario.{exc.field}", exc.rule) from None
        return self

    @property
    def rate_hz(self) -> float:
        """Loop rate, Hz (1/Δt)."""
        return 1.0 / self.gains.dt_s

    def rig_path(self, run_file: Path | None) -> Path | None:
        """The rig file this run names, resolved against the run file's folder."""
        if self.rig is None:
            return None
        p = Path(self.rig)
        if not p.is_absolute() and run_file is not None:
            p = run_file.parent / p
        return p

