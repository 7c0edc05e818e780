"""The deadline watchdog policy of ``run``: a property of the backend (docs/realtime.md, "Watchdog policy").

A hardware rig can be hurt by a late tick (the needle keeps the last voltage while the
loop is away); a simulated rig cannot: its plant also advances with the held voltage,
but nothing real is driven, and what the gap does to the simulated embryo the
supervisor's force, position and sensor checks still catch. So:

* ``strict`` (every hardware backend, and ``loop.watchdog = "strict"``): the supervisor's
  limits as configured: ``supervisor.missed_deadlines_max`` consecutive missed periods
  (default 20, 2 ms at 10 kHz) and the on-time fraction ``supervisor.success_min``;
* ``tolerant`` (the simulated rig under ``loop.watchdog = "auto"``): the gap policy carries
  the controller over missed periods; the run trips only when the host held the loop
  off for :data:`TOLERANT_STALL_S` in a row, and the on-time window is off. Every missed
  period is still counted (``timing.missed_periods``, the longest run in
  ``timing.max_consecutive_missed``), printed, and stored in the recording's summary; the
  samples' ``t_ns`` and ``lateness_ns`` show each gap.

A limit the run file or ``--set`` moves off its default is kept under either policy
(``loop.watchdog = "strict"`` keeps the defaults too).
"""

from __future__ import annotations

from dataclasses import dataclass

from puncture_rt.config.loading import LoadedConfig
from puncture_rt.config.run import SupervisorLimits, WatchdogPolicy
from puncture_rt.core.errors import UsageError
from puncture_rt.hal.base import DaqBackend

#: The tolerant policy trips on a stall this long (consecutive missed periods × Δt), s.
TOLERANT_STALL_S = 1.0
_DEFAULT_MISSED_MAX = SupervisorLimits.model_fields["missed_deadlines_max"].default
_DEFAULT_SUCCESS_MIN = SupervisorLimits.model_fields["success_min"].default


@dataclass(frozen=True)
class Watchdog:
    """The policy a run uses and the limits it leads to.

    Attributes
    ----------
    policy
        ``strict`` or ``tolerant`` (never ``auto``).
    missed_deadlines_max
        Consecutive missed periods that trip the run.
    success_min
        Least on-time fraction in the supervisor's window (0: off).
    """

    policy: WatchdogPolicy
    missed_deadlines_max: int
    success_min: float


def resolve_watchdog(cfg: LoadedConfig, backend: DaqBackend) -> tuple[LoadedConfig, Watchdog]:
    """The configuration with the watchdog limits of the policy, and the policy.

    Parameters
    ----------
    cfg
        The run + rig configuration (``loop.watchdog``, ``supervisor.*``).
    backend
        The opened rig's backend (:attr:`~puncture_rt.hal.base.DaqBackend.late_ticks_harmless`).

    Raises
    ------
    UsageError
        ``loop.watchdog = "tolerant"`` on a backend a late tick can hurt (hardware).
    """
    run = cfg.run
    asked = run.loop.watchdog
    harmless = bool(backend.late_ticks_harmless)
    if asked is WatchdogPolicy.TOLERANT and not harmless:
        raise UsageError(option="loop.watchdog", value=asked.value,
                         rule="tolerant is for the simulated rig only: a late tick can hurt a hardware rig")
    policy = asked if asked is not WatchdogPolicy.AUTO else (
        WatchdogPolicy.TOLERANT if harmless else WatchdogPolicy.STRICT)
    sup = run.supervisor
    if policy is WatchdogPolicy.STRICT:
        return cfg, Watchdog(policy, sup.missed_deadlines_max, sup.success_min)
    # a limit moved off its default (run file or --set) is the user's: kept as written. (Whether a
    # key was written cannot be told: --set fills a table the file leaves out from the defaults.)
    update: dict[str, int | float] = {}
    if sup.missed_deadlines_max == _DEFAULT_MISSED_MAX:
        update["missed_deadlines_max"] = max(sup.missed_deadlines_max, round(TOLERANT_STALL_S / run.gains.dt_s))
    if sup.success_min == _DEFAULT_SUCCESS_MIN:
        update["success_min"] = 0.0
    if update:
        sup = sup.model_copy(update=update)
        cfg = LoadedConfig(run=run.model_copy(update={"supervisor": sup}), rig=cfg.rig,
                           run_source=cfg.run_source, rig_source=cfg.rig_source)
    return cfg, Watchdog(policy, sup.missed_deadlines_max, sup.success_min)


#: the session checks a starved loop can trip: the law, run with gaps, really does chatter
_SESSION_CHECKS = ("saturation", "chatter", "force_error_envelope")
#: share of the RUNNING periods missed above which a session check's fault names the host
STARVED_SHARE = 0.05


def watchdog_advice(check: str, *, policy: str, limit: float, rate_hz: float,
                    missed_share: float = 0.0, max_in_row: int = 0) -> str | None:
    """What to do after a watchdog fault, or a session check's on a starved loop (else None).

    Parameters
    ----------
    check
        The fault's check (``watchdog_missed_deadlines``, ``watchdog_success_rate``, ...).
    policy
        The run's watchdog policy.
    limit
        The limit that tripped.
    rate_hz
        The loop rate, Hz.
    missed_share
        Share of the RUNNING periods that were missed before the fault (0–1).
    max_in_row
        The longest run of missed periods.
    """
    host = ("this host cannot hold {rate:.0f} Hz: set it up as a real-time host (docs/realtime.md, "
            "\"Real-time host recipe\") and check it with `puncture-rt latency-test --rate {rate:.0f}`").format(
        rate=rate_hz)
    if check in _SESSION_CHECKS and missed_share >= STARVED_SHARE:
        # the tolerant watchdog let the gaps pass, and the plant moved under a held voltage in each:
        # the check is right that the law chattered, but the cause is the host
        return (f"{100 * missed_share:.0f} % of the periods before it were missed (up to {max_in_row} in a row): "
                f"the loop did not get its CPU, and a law run with such gaps does chatter; run without --no-rt "
                f"(SCHED_FIFO) or on a quieter host; {host}")
    if check == "watchdog_missed_deadlines":
        knob = (f"or, on the simulated rig only, use --set loop.watchdog=tolerant "
                f"or raise --set supervisor.missed_deadlines_max (now {limit:.0f})"
                if policy == WatchdogPolicy.STRICT.value else
                f"or raise --set supervisor.missed_deadlines_max (now {limit:.0f})")
        return f"{host}; {knob}, or lower the rate (--rate)"
    if check == "watchdog_success_rate":
        return f"{host}; or lower --set supervisor.success_min (now {limit:g}), or lower the rate (--rate)"
    return None
