"""``latency-test``: what timing this machine can hold (LinuxCNC latency-test style).

Runs the fixed-rate clock with an empty body, with the same real-time setup as ``run``,
and reports lateness percentiles, the maximum and the missed periods.
"""

from __future__ import annotations

import signal
from typing import Any

from puncture_rt.config.controller import rate_problem
from puncture_rt.config.run import OverrunPolicy
from puncture_rt.core.errors import UsageError
from puncture_rt.run.driver import stop_signals
from puncture_rt.run.clocks.fixed_rate import FixedRateClock, realtime_section
from puncture_rt.run.clocks.rt_setup import RealtimeSetup


def latency_test(rate_hz: float = 10_000.0, duration_s: float = 10.0, *, busy_wait_ns: int = 150_000,
                 policy: OverrunPolicy = OverrunPolicy.SKIP, rt: bool = True, require_rt: bool = False,
                 cpu: int | None = None, priority: int = 80) -> dict[str, Any]:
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
    dict
        rate_hz, period_us, duration_s, ticks, missed_periods, late_ticks, lateness
        p50/p99/p99.9/max/mean (µs), rt_setup.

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
    out: dict[str, Any] = {"rate_hz": 1e9 / period_ns, "period_us": period_ns / 1e3,
                           "duration_s": (clock.ticks + clock.stats.missed) * period_ns / 1e9, "policy": policy.value,
                           "busy_wait_us": clock.busy_wait_ns / 1e3, "interrupted": stop[0]}
    out.update(clock.stats.summary())
    out["rt_setup"] = setup.report if setup is not None else []
    return out
