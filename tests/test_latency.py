"""``latency-test`` (service/latency.py): the verdict for its rate, from the measured timing."""

from __future__ import annotations

from puncture_rt.run.summary import TimingReport
from puncture_rt.service.latency import MAX_LATENESS_FRACTION, latency_test, verdict


def test_pass_needs_no_missed_period_and_half_the_period_left() -> None:
    ok = TimingReport(ticks=1000, lateness_max_us=30.0)
    v, why = verdict(ok, 100_000)
    assert v == "pass" and "no missed period" in why and "30.0 µs" in why
    v, why = verdict(TimingReport(ticks=1000, lateness_max_us=MAX_LATENESS_FRACTION * 100 + 1), 100_000)
    assert v == "fail" and "worst lateness" in why
    v, why = verdict(TimingReport(ticks=1000, missed_periods=3, max_consecutive_missed=2), 100_000)
    assert v == "fail" and "3 missed periods" in why and "longest run 2" in why and "docs/realtime.md" in why
    assert verdict(TimingReport(), 100_000)[0] == "fail"


def test_latency_test_reports_a_verdict_that_matches_its_timing() -> None:
    res = latency_test(20_000.0, 0.05, rt=False)
    assert res.verdict == verdict(res.timing, 50_000)[0]
    d = res.to_dict()
    assert d["verdict"] in ("pass", "fail") and d["why"] == res.why and "lateness_max_us" in d
