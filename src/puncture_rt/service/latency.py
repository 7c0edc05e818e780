"""``latency-test``: what timing this machine can hold (LinuxCNC latency-test style).

Runs the fixed-rate clock with an empty body, with the same real-time setup as ``run``,
and reports lateness percentiles, the maximum, the missed periods and a verdict for the
rate (:func:`verdict`): ``pass`` when no period was missed and the worst lateness left at
least half of the period for the tick's work (:data:`MAX_LATENESS_FRACTION`).
"""

from __future__ import annotations

import signal
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict

from puncture_rt.config.controller import rate_problem
from puncture_rt.config.run import OverrunPolicy, SupervisorLimits
from puncture_rt.core.errors import UsageError
from puncture_rt.run.driver import stop_signals
from puncture_rt.run.clocks.fixed_rate import FixedRateClock, realtime_section
from puncture_rt.run.clocks.rt_setup import RealtimeSetup
from puncture_rt.run.summary import RtStep, TimingReport

#: A pass needs the worst tick start at most this fraction of the period after its deadline:
#: the other half is the tick's own work (read, control, write: tens of µs at 10 kHz).
MAX_LATENESS_FRACTION = 0.5
_STRICT_MAX = SupervisorLimits.model_fields["missed_deadlines_max"].default


class LatencyReport(BaseModel):
    """The result of :func:`latency_test`; :meth:`to_dict` is its ``--json`` form (timing keys at the top)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rate_hz: float
    period_us: float
    duration_s: float
    policy: str
    busy_wait_us: float
    interrupted: bool
    timing: TimingReport
    rt_setup: list[RtStep]
    verdict: Literal["pass", "fail"]
    why: str

    def to_dict(self) -> dict[str, Any]:
        """Flat JSON: the timing figures beside rate, verdict and why."""
        d = self.model_dump(mode="python", exclude={"timing"})
        d.update(self.timing.model_dump(mode="python", exclude_none=True))
        return d


def verdict(timing: TimingReport, period_ns: int) -> tuple[Literal["pass", "fail"], str]:
    """Pass or fail for the rate, and why, from the measured timing.

    Pass: no missed period and a worst lateness of at most :data:`MAX_LATENESS_FRACTION`
    of the period. Either failure means a ``run`` on hardware (strict watchdog) is at risk.
    """
    period_us = period_ns / 1e3
    budget_us = MAX_LATENESS_FRACTION * period_us
    if timing.ticks == 0:
        return "fail", "no tick ran"
    if timing.missed_periods:
        return "fail", (f"{timing.missed_periods} missed periods in {timing.ticks} ticks (longest run "
                        f"{timing.max_consecutive_missed}; the strict watchdog trips at {_STRICT_MAX} in a row by default); "
                        "set the host up as docs/realtime.md (\"Real-time host recipe\") says, or lower the rate")
    if timing.lateness_max_us > budget_us:
        return "fail", (f"worst lateness {timing.lateness_max_us:.1f} µs exceeds half the {period_us:.1f} µs period "
                        f"({budget_us:.1f} µs), leaving too little for the tick's work")
    return "pass", (f"no missed period in {timing.ticks} ticks; worst lateness {timing.lateness_max_us:.1f} µs "
                    f"≤ {budget_us:.1f} µs (half the {period_us:.1f} µs period)")


def latency_test(rate_hz: float = 10_000.0, duration_s: float = 10.0, *, busy_wait_ns: int = 150_000,
                 policy: OverrunPolicy = OverrunPolicy.SKIP, rt: bool = True, require_rt: bool = False,
                 cpu: int | None = None, priority: int = 80) -> LatencyReport:
    """Run an empty body at ``rate_hz`` for ``duration_s`` and report the timing.

    Parameters
    ----------
    rate_hz
        Loop rate, Hz.
    duration_s
        Length, s (SIGINT ends it early).
    busy_wait_ns
        Spin before each deadline, ns.
    policy
        ``skip`` or ``catch_up``.
    rt, require_rt, cpu, priority
        Real-time setup as in ``run``.

    Returns
    -------
    LatencyReport
        Rate, period (µs), duration (s), the timing (ticks, missed periods, lateness
        p50/p99/p99.9/max/mean, µs), the real-time steps and the verdict with its reason.

    Raises
    ------
    UsageError
        Bad rate or duration.
    RealtimeSetupError
        ``require_rt`` and a step was refused.
    """
    why = rate_problem(rate_hz)
    if why is not None:
        raise UsageError(option="rate_hz", value=rate_hz, rule=why)
    if not duration_s > 0:
        raise UsageError(option="duration_s", value=duration_s, rule="must be > 0 s")
    if policy is OverrunPolicy.HARDWARE_PACED:
        raise UsageError(option="policy", value=policy.value, rule="latency-test has no hardware clock")
    period_ns = round(1e9 / rate_hz)
    n = max(1, round(duration_s * 1e9 / period_ns))
    clock = FixedRateClock(period_ns, policy=policy, busy_wait_ns=busy_wait_ns, stats_capacity=min(n, 1 << 23))
    stop = [False]

    def tick(_seq: int, k: int, _t: int, _late: int, _missed: int) -> bool:
        return k + 1 < n and not stop[0]

    def on_signal(_name: str) -> None:
        stop[0] = True

    setup = RealtimeSetup(cpu=cpu, priority=priority, require=require_rt) if rt else None
    with stop_signals(on_signal, (signal.SIGINT,)), realtime_section(clock, setup):
        clock.run(tick)
    stats = clock.stats
    timing = TimingReport.model_validate({**stats.summary(), "period_ns": period_ns, "busy_wait_ns": clock.busy_wait_ns,
                                          "max_consecutive_missed": max((m for _k, m in stats.skips), default=0)})
    v, why = verdict(timing, period_ns)
    return LatencyReport(rate_hz=1e9 / period_ns, period_us=period_ns / 1e3,
                         duration_s=(clock.ticks + stats.missed) * period_ns / 1e9, policy=policy.value,
                         busy_wait_us=clock.busy_wait_ns / 1e3, interrupted=stop[0], timing=timing,
                         rt_setup=[RtStep.model_validate(r) for r in setup.report] if setup is not None else [],
                         verdict=v, why=why)
